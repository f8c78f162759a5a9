"""Laws found by name: the entry points of group `voltswarm.laws` (the built-in laws are registered so too), or a
class named `package.module:Class` (importable, or a module in the scenario's folder). A leaf module: it imports
nothing of the project (the laws it finds are imported by name), so the scenario layer, the engines and every swarm
agent process find a law the same way, by the same name.

A law class implements the protocol of docs/concepts/your-own-law.md (`voltswarm.agents.laws.LawBase` gives all but its
step): `PARAMS`, a tuple of `voltswarm.schema.Field` (its parameters, declared once: the scenario's
`[controller.params]` is checked against them, `voltswarm laws` and the docs list them), `from_params`, and the
methods of `REQUIRED`. A name that finds nothing, a module that does not import and a class that lacks part of
the protocol are a `PluginError` that says which and what to do.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.metadata
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

GROUP = "voltswarm.laws"
REQUIRED = ("from_params", "init_state", "init_agent", "step_all", "step", "step_one", "check", "substeps")


class PluginError(Exception):
    """A law that cannot be used, with what to do about it (the message names the law and, where it is one, the
    method)."""


@dataclass(frozen=True)
class Found:
    """A law class and where it came from: `origin` is 'entry point NAME of DIST VERSION' or the module's file."""

    name: str
    cls: Any  # a class checked against the protocol at run time (`check_protocol`): no static type to give it
    origin: str


@functools.cache
def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    """Every law entry point by name; PluginError when two distributions register one name."""
    out: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in importlib.metadata.entry_points(group=GROUP):
        if ep.name in out and out[ep.name].value != ep.value:
            raise PluginError(f"law {ep.name!r} is registered twice (entry points {out[ep.name].value} and "
                              f"{ep.value}, group {GROUP}): uninstall one of the packages or rename its law")
        out[ep.name] = ep
    return out


def names() -> list[str]:
    """The names of every law registered by an entry point, sorted."""
    return sorted(_entry_points())


def is_class_spec(name: str) -> bool:
    """Whether `name` is of the form package.module:Class."""
    module, sep, attr = name.partition(":")
    return bool(sep) and bool(module) and bool(attr)


@functools.cache
def find(name: str, folder: str = "") -> Found:
    """The law of this name: an entry point's, or the class of `module:Class`, imported as it is or, if the module is
    not importable, from `folder` (the scenario's); PluginError if none or if it lacks part of the protocol."""
    if is_class_spec(name):
        module, _, attr = name.partition(":")
        cls = _import(name, module, attr, folder)
        origin = str(inspect.getsourcefile(cls) or module)
    else:
        eps = _entry_points()
        if name not in eps:
            known = ", ".join(names())
            raise PluginError(f"no law {name!r}{_hint(name)}; the laws are {known}, or a class as "
                              "package.module:Class (docs/concepts/your-own-law.md); `voltswarm laws` lists them")
        ep = eps[name]
        try:
            cls = ep.load()
        except Exception as exc:  # any error of the plugin's import: shown, never hidden
            raise PluginError(f"law {name!r}: its entry point {ep.value} does not load: {type(exc).__name__}: {exc}"
                              ) from None
        dist = ep.dist
        origin = f"entry point {name} of {dist.name} {dist.version}" if dist is not None else f"entry point {name}"
    check_protocol(name, cls)
    return Found(name, cls, origin)


def _hint(name: str) -> str:
    import difflib

    hits = difflib.get_close_matches(name, names(), n=1, cutoff=0.6)
    return f" (did you mean {hits[0]!r}?)" if hits else ""


def _import(name: str, module: str, attr: str, folder: str) -> type:
    top = module.split(".")[0]
    try:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != top or not folder:
                raise
            if folder not in sys.path:
                sys.path.append(folder)  # the scenario's folder, after everything installed: it shadows nothing
            mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and module.startswith(exc.name):  # the module itself (or its package) is nowhere
            raise PluginError(f"law {name!r}: module {module!r} does not import ({exc}); install its package, or "
                              "put the module in the scenario's folder") from None
        raise PluginError(f"law {name!r}: importing module {module!r} failed: ModuleNotFoundError: {exc}") from None
    except Exception as exc:  # any error of the plugin's import: shown, never hidden
        raise PluginError(f"law {name!r}: importing module {module!r} failed: {type(exc).__name__}: {exc}") from None
    cls = getattr(mod, attr, None)
    if not isinstance(cls, type):
        raise PluginError(f"law {name!r}: module {module!r} has no class {attr!r}"
                          + (f" ({attr!r} is a {type(cls).__name__})" if cls is not None else ""))
    return cls


def check_protocol(name: str, cls: Any) -> None:
    """PluginError naming the first part of the protocol `cls` lacks (docs/concepts/your-own-law.md)."""
    missing = [m for m in REQUIRED if not callable(getattr(cls, m, None))]
    if missing:
        raise PluginError(f"law {name!r} ({cls.__module__}.{cls.__qualname__}) has no method {missing[0]}"
                          f"{' (nor ' + ', '.join(missing[1:]) + ')' if missing[1:] else ''}: derive it from "
                          "voltswarm.agents.laws.LawBase, which has all of them but step_one")
    if (getattr(cls.step_one, "__qualname__", "") == "LawBase.step_one"
            and getattr(getattr(cls, "_update1", None), "__qualname__", "") == "LawBase._update1"):
        raise PluginError(f"law {name!r} ({cls.__module__}.{cls.__qualname__}) has no method step_one: write it "
                          "(docs/concepts/your-own-law.md)")
    if not dataclasses.is_dataclass(cls):
        raise PluginError(f"law {name!r}: make {cls.__qualname__} a dataclass (@dataclass(frozen=True)) whose fields "
                          "are its parameters: each swarm agent rebuilds it from them")
    params = getattr(cls, "PARAMS", None)
    if not isinstance(params, tuple) or not all(type(f).__name__ == "Field" for f in params):
        raise PluginError(f"law {name!r}: PARAMS must be a tuple of voltswarm.schema.Field (its parameters), got "
                          f"{type(params).__name__}")
    if getattr(getattr(cls, "from_params", None), "__qualname__", "").startswith("LawBase."):  # from its fields
        fields = {f.name for f in dataclasses.fields(cls) if f.init}
        if (extra := [f.name for f in params if f.name not in fields]) or (
                missing := sorted(fields - {f.name for f in params})):
            raise PluginError(f"law {name!r}: PARAMS and the dataclass fields of {name} must name the same "
                              f"parameters: " + (f"no field {extra[0]!r}" if extra else f"no PARAMS entry for field "
                                                 f"{missing[0]!r}"))
    if not isinstance(getattr(cls, "secondary", None), bool):
        raise PluginError(f"law {name!r}: its class attribute `secondary` must be true or false (whether it is a "
                          "secondary control at all)")


def name_of(cls: type) -> str:
    """The name a scenario gives the law of class `cls`: its entry point's, else module:Class."""
    for ep_name, ep in _entry_points().items():
        module, _, attr = ep.value.partition(":")
        if module.strip() == cls.__module__ and attr.strip() == cls.__qualname__:
            return ep_name
    return f"{cls.__module__}:{cls.__qualname__}"


def folder_of(cls: type) -> str:
    """The folder from which the module of `cls` imports (for a module found in a scenario's folder: that folder), or
    '' if it has no file."""
    file = inspect.getsourcefile(cls)
    if file is None:
        return ""
    path = Path(file).resolve()
    depth = cls.__module__.count(".") + (1 if path.name == "__init__.py" else 0)
    return str(path.parents[depth])
