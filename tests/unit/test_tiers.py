"""The test tiers select what they say: the default run and a user's own -m never run a soak, a slow or a
real-time test, and each tier's option brings its tests in (collection only, in a pytest of its own)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SOAK_FILE = "tests/integration/test_soak.py"  # holds a fast test, slow ones and the 10-minute soak


def _collected(*args: str) -> set[str]:
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", SOAK_FILE,
                          *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    return {ln.split("::")[1].split("[")[0] for ln in out.stdout.splitlines() if "::" in ln}


SOAK = "test_a_10_minute_soak_holds_flat_memory_every_window_and_every_rejoin"
SLOW = "test_a_short_soak_kills_restarts_judges_and_samples_what_happened"
FAST = "test_bad_options_exit_2_naming_the_option"


@pytest.mark.parametrize("args", [(), ("-m", "not slow")], ids=["default", "-m not slow"])
def test_the_quick_run_selects_no_soak_and_no_slow_test(args: tuple[str, ...]):
    got = _collected(*args)
    assert FAST in got and SOAK not in got and SLOW not in got, got


def test_each_tier_is_brought_in_by_its_option():
    assert SLOW in _collected("--run-slow") and SOAK not in _collected("--run-slow")
    got = _collected("--run-soak", "-m", "soak")
    assert got == {SOAK}, got
