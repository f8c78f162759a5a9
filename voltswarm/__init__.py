"""voltswarm: a runtime and testbed for distributed secondary voltage control of inverter-based microgrids."""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
import tomllib
from pathlib import Path
from types import ModuleType

__version__ = "0.1.0"


class _SourceFolders(importlib.abc.MetaPathFinder):
    """Finds `voltswarm.<name>` in the folder pyproject.toml maps it to (`package-dir`), e.g. plant/."""

    def __init__(self, folders: dict[str, Path]) -> None:
        self.folders = folders

    def find_spec(self, fullname: str, path: object = None, target: ModuleType | None = None
                  ) -> importlib.machinery.ModuleSpec | None:
        folder = self.folders.get(fullname)
        if folder is None:
            return None
        return importlib.util.spec_from_file_location(fullname, folder / "__init__.py",
                                                      submodule_search_locations=[str(folder)])


def _map_source_folders() -> None:
    """In a clone of the repository the subpackages are folders beside this one (agents/, plant/, ...)
    that only an install maps under `voltswarm.`. When this package is the clone's own folder (a Python
    started in the clone's root imports it before any installed copy), map them from the clone too, so
    that it sees one consistent voltswarm whatever kind of install (editable or not) is active."""
    here = Path(__file__).absolute().parent  # not resolved: a tree of links with the installed layout counts as installed
    project = here.parent / "pyproject.toml"
    if (here / "plant").is_dir() or not project.is_file():
        return  # an installed copy: the subpackages are inside it
    try:
        mapping = tomllib.loads(project.read_text(encoding="utf-8"))["tool"]["setuptools"]["package-dir"]
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return
    folders = {name: here.parent / d for name, d in mapping.items()
               if name.startswith("voltswarm.") and (here.parent / d / "__init__.py").is_file()}
    if folders and not any(isinstance(f, _SourceFolders) for f in sys.meta_path):
        sys.meta_path.insert(0, _SourceFolders(folders))


_map_source_folders()
