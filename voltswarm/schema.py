"""Declarative checking of TOML tables: every key declares its type, unit, range and meaning once.

A leaf module (it imports nothing of the project), like voltswarm.errors: every core may use it.

Case files and scenario files are data. A table is checked against a list of `Field`s: unknown keys,
missing required keys, wrong types and out-of-range values are all collected as `Problem`s with their
dotted key path, so a user sees every mistake at once. Nothing is silently replaced: a key with no
declared default is required. The reference pages in docs/ are generated from the same declarations.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input: where (dotted key path), what to do about it, and, when the value
    came from the command line rather than the file, that origin (e.g. "--set controller.law=magic")."""

    key: str
    message: str
    origin: str = ""

    def __str__(self) -> str:
        where = f"{self.origin} ({self.key})" if self.origin and self.key else (self.origin or self.key)
        return f"{where}: {self.message}" if where else self.message


class _Required:
    def __repr__(self) -> str:
        return "required"


REQUIRED: Any = _Required()

_TYPE_NAMES: dict[type, str] = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}


@dataclass(frozen=True)
class Field:
    """One key of a table.

    `kind` is float, int, bool, str, or "list[float]", "list[str]", "table"; `lo`/`hi` bound numbers
    (inclusive unless `lo_open`/`hi_open`), `choices` restricts strings.
    """

    name: str
    kind: Any
    unit: str
    doc: str
    default: Any = REQUIRED
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    check: Callable[[Any], str | None] | None = field(default=None, compare=False)

    def range_text(self) -> str:
        if self.choices:
            return ", ".join(repr(c) for c in self.choices)
        lo = "" if self.lo is None else f"{'>' if self.lo_open else '≥'} {self.lo:g}"
        hi = "" if self.hi is None else f"{'<' if self.hi_open else '≤'} {self.hi:g}"
        return " and ".join(p for p in (lo, hi) if p)


def _type_ok(kind: Any, value: Any) -> bool:
    if kind is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is bool:
        return isinstance(value, bool)
    if kind is str:
        return isinstance(value, str)
    if kind == "list[float]":
        return isinstance(value, list) and all(_type_ok(float, v) for v in value)
    if kind == "list[str]":
        return isinstance(value, list) and all(isinstance(v, str) for v in value)
    if kind == "table":
        return isinstance(value, dict)
    if kind == "list":
        return isinstance(value, list)
    raise TypeError(f"unknown field kind {kind!r}")


def _kind_name(kind: Any) -> str:
    if isinstance(kind, type):
        return _TYPE_NAMES[kind]
    return {"list[float]": "a list of numbers", "list[str]": "a list of strings", "table": "a table",
            "list": "a list"}[kind]


def _range_problem(f: Field, value: float) -> str | None:
    if not math.isfinite(value):
        return f"must be a finite number, got {value!r}"
    unit = f" {f.unit}" if f.unit and f.unit != "%" else f.unit
    if f.lo is not None and (value < f.lo or (f.lo_open and value == f.lo)):
        return f"must be {f.range_text()}{unit}, got {value:g}"
    if f.hi is not None and (value > f.hi or (f.hi_open and value == f.hi)):
        return f"must be {f.range_text()}{unit}, got {value:g}"
    return None


def _value(f: Field, value: Any) -> tuple[Any, str | None]:
    """(the checked value, None) or (None, what is wrong with it)."""
    if not _type_ok(f.kind, value):
        return None, f"must be {_kind_name(f.kind)}, got {value!r}"
    if f.kind is float:
        value = float(value)
    if f.kind in (float, int):
        msg = _range_problem(f, value)
        if msg:
            return None, msg
    if f.kind == "list[float]":
        value = [float(v) for v in value]
        bad = [m for m in (_range_problem(f, v) for v in value) if m]
        if bad:
            return None, "every element " + bad[0]
    if f.choices and value not in f.choices:
        return None, f"must be one of {f.range_text()}, got {value!r}"
    msg = f.check(value) if f.check is not None else None
    return (None, msg) if msg else (value, None)


KINDS = (float, int, bool, str, "list[float]", "list[str]", "table", "list")


def declaration_problems(fields: Any) -> list[str]:
    """What is wrong with a declaration of fields (a plugin's PARAMS): not a tuple of Field, an unknown kind, a name
    twice, or a default that its own declaration refuses; empty if nothing."""
    if not isinstance(fields, tuple) or not all(isinstance(f, Field) for f in fields):
        return [f"must be a tuple of voltswarm.schema.Field, got {fields!r}"]
    out, seen = [], set()
    for f in fields:
        if f.kind not in KINDS:
            out.append(f"{f.name}: kind {f.kind!r} is none of float, int, bool, str, 'list[float]', 'list[str]', "
                       "'table', 'list'")
            continue
        if not f.name.isidentifier() or f.name in seen:
            out.append(f"{f.name!r}: " + ("declared twice" if f.name in seen else "is no Python identifier"))
        seen.add(f.name)
        if f.default is not REQUIRED and f.default is not None and (why := _value(f, f.default)[1]) is not None:
            out.append(f"{f.name}: its default does not fit its own declaration: {why}")
    return out


def check_table(
    table: Mapping[str, Any], fields: Sequence[Field], path: str, problems: list[Problem]
) -> dict[str, Any]:
    """Check `table` against `fields`; append problems; return the values with defaults filled in.

    A key that is missing or wrong is absent from the result, so callers must raise when problems
    were added.
    """
    known = {f.name: f for f in fields}
    out: dict[str, Any] = {}
    for key in table:
        if key not in known:
            hint = _closest(key, known)
            problems.append(
                Problem(join(path, key), "unknown key" + (f" (did you mean {hint!r}?)" if hint else ""))
            )
    for f in fields:
        where = join(path, f.name)
        if f.name not in table:
            if f.default is REQUIRED:
                unit = f" [{f.unit}]" if f.unit else ""
                problems.append(Problem(where, f"missing required key ({f.doc}{unit})"))
            else:
                out[f.name] = f.default
            continue
        value, problem = _value(f, table[f.name])
        if problem:
            problems.append(Problem(where, problem))
        else:
            out[f.name] = value
    return out


def join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _closest(key: str, known: Iterable[str]) -> str | None:
    import difflib

    hits = difflib.get_close_matches(key, list(known), n=1, cutoff=0.75)
    return hits[0] if hits else None


def table_list(value: Any, path: str, problems: list[Problem]) -> list[dict[str, Any]]:
    """An array of tables (`[[x]]`), or a problem if it is something else."""
    if value is None:
        return []
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        problems.append(Problem(path, "must be an array of tables ([[...]] in TOML)"))
        return []
    return value


def reference_markdown(title: str, fields: Sequence[Field]) -> str:
    """A markdown table documenting `fields` (generated docs come from the declarations)."""
    rows = [f"### {title}", "", "| key | type | unit | range | default | meaning |", "|---|---|---|---|---|---|"]
    for f in fields:
        default = "required" if f.default is REQUIRED else f"`{f.default!r}`"
        kind = f.kind.__name__ if isinstance(f.kind, type) else f.kind
        doc = f.doc.replace("|", "\\|")
        rows.append(f"| `{f.name}` | {kind} | {f.unit or '–'} | {f.range_text() or '–'} | {default} | {doc} |")
    return "\n".join(rows) + "\n"
