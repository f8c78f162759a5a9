"""Every page the README and the docs point to exists: markdown links relative to their page, and the
`docs/...`, `examples/...` and `scenarios/...` paths named in the text relative to the repository."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_what_a_page_points_to_exists(page: Path):
    text = page.read_text(encoding="utf-8")
    missing = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if target.startswith(("http://", "https://", "#", "mailto:")):
            continue
        if not (page.parent / target.split("#")[0]).exists():
            missing.append(target)
    for target in re.findall(r"(?<![\w/.])((?:docs|examples|scenarios)/[\w./<>*\[\]-]*[\w>*\]])", text):
        if not any(c in target for c in "<*[") and not (ROOT / target).exists():  # not a pattern
            missing.append(target)
    assert missing == [], f"{page.relative_to(ROOT)} points to what is not there: {sorted(set(missing))}"
