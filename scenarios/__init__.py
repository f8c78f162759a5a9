"""The shipped scenarios, installed with the package: `voltswarm run paper-s2` finds one by name, `voltswarm
scenarios` lists them, `voltswarm scenarios show NAME` prints one to copy and edit.

Imports: nothing beyond the leaves (it holds the scenario files and finds them).
"""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path

DIR = Path(__file__).resolve().parent


def names() -> list[str]:
    """Every shipped scenario's name: its file's stem, `scale/<stem>` for the scale family."""
    return sorted([p.stem for p in DIR.glob("*.toml")] + [f"scale/{p.stem}" for p in DIR.glob("scale/*.toml")])


def path_of(name: str) -> Path | None:
    """The file of the shipped scenario `name` (with or without .toml), or None."""
    stem = name.removesuffix(".toml")
    return DIR / f"{stem}.toml" if stem in names() else None


def resolve(arg: str | Path) -> Path | None:
    """A scenario argument as a file: the path if it exists, else the shipped scenario of that name, else None."""
    p = Path(arg)
    return p if p.exists() else path_of(str(arg))


def closest(name: str) -> str | None:
    hits = difflib.get_close_matches(name.removesuffix(".toml"), names(), n=1, cutoff=0.6)
    return hits[0] if hits else None


def description(name: str) -> str:
    """The first sentence of a shipped scenario's `[scenario] description`."""
    path = path_of(name)
    assert path is not None, name
    text = str(tomllib.loads(path.read_text(encoding="utf-8")).get("scenario", {}).get("description", ""))
    first = text.split(". ")[0].strip().rstrip(".")
    return first if len(first) <= 100 else first[:99].rsplit(" ", 1)[0] + " …"
