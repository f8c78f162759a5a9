"""Build shim: stop at once, with a clear message, on a Python older than voltswarm needs (pip would
otherwise report an unrelated dependency it cannot find). Everything else is in pyproject.toml."""

import sys

if sys.version_info < (3, 11):  # noqa: UP036 (this file exists to say so on older Pythons)
    sys.exit(f"voltswarm needs Python >= 3.11; this is Python {sys.version.split()[0]}. "
             "Create the virtual environment with Python 3.11 or newer, e.g. python3.11 -m venv .venv")

from setuptools import setup

setup()
