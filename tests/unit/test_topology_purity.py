"""The topology core is pure: importing it pulls in no zenoh, rerun or asyncio."""

from __future__ import annotations

import subprocess
import sys


def test_core_imports_no_io_frameworks() -> None:
    code = (
        "import sys\n"
        "import voltswarm.topology.graphs, voltswarm.topology.links, voltswarm.topology.schedule\n"
        "import voltswarm.topology.channel, voltswarm.topology.draws, voltswarm.topology.steps\n"
        "bad = sorted(m for m in ('zenoh', 'rerun', 'asyncio') if m in sys.modules)\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == ""
