"""Every page the README, the docs and the code point to exists: markdown links relative to their page, the
`docs/...`, `examples/...` and `scenarios/...` paths named in a page's text, and the `docs/...` paths the code
names (docstrings, comments, messages) relative to the repository."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
PATH = re.compile(r"(?<![\w/.])((?:docs|examples|scenarios)/[\w./<>*\[\]-]*[\w>*\]])")


def _code() -> list[Path]:
    """The project's tracked source files (a clean clone has no others); without git, every .py under the root."""
    try:
        names = subprocess.run(["git", "-C", str(ROOT), "ls-files"], capture_output=True, text=True, check=True,
                               timeout=30).stdout.split()
        files = [ROOT / n for n in names]
    except (OSError, subprocess.SubprocessError):
        files = [p for p in ROOT.rglob("*.py") if ".venv" not in p.parts]
    return sorted(p for p in files if p.suffix in (".py", ".toml") or p.name == "run")


def _anchors(page: Path) -> set[str]:
    """The anchors GitHub gives a page's headings: lower case, punctuation but '-' and '_' dropped, spaces to
    '-', a repeated one numbered."""
    seen: dict[str, int] = {}
    out = set()
    fenced = False
    for line in page.read_text(encoding="utf-8").splitlines():
        fenced ^= line.startswith("```")
        m = None if fenced else re.match(r"#{1,6} (.+)", line)
        if m:
            slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
            n = seen.get(slug, 0)
            seen[slug] = n + 1
            out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _missing_paths(text: str, only: str = "") -> list[str]:
    return [t for t in PATH.findall(text) if t.startswith(only) and not any(c in t for c in "<*[")
            and not (ROOT / t).exists()]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_what_a_page_points_to_exists(page: Path):
    text = page.read_text(encoding="utf-8")
    missing = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if target.startswith(("http://", "https://", "#", "mailto:")):
            continue
        path, _, anchor = target.partition("#")
        dest = page.parent / path if path else page
        if not dest.exists():
            missing.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            missing.append(target)  # a section that is not (or no longer) there
    missing += _missing_paths(text)
    assert missing == [], f"{page.relative_to(ROOT)} points to what is not there: {sorted(set(missing))}"


def test_the_docs_pages_the_code_names_exist():
    files = _code()
    assert any(p.name == "laws.py" for p in files)  # the walk found the code
    missing = {f"{p.relative_to(ROOT)}: {t}" for p in files
               for t in _missing_paths(p.read_text(encoding="utf-8"), only="docs/")}
    assert missing == set(), f"the code names pages that are not there: {sorted(missing)}"


def test_anchors_follow_githubs_rule(tmp_path: Path):
    page = tmp_path / "p.md"
    page.write_text("# A page\n\n## What `--secure` does\n\n```sh\n# not a heading\n```\n\n## What `--secure` does\n"
                    "### The channel (`topology.channel`)\n", encoding="utf-8")
    assert _anchors(page) == {"a-page", "what---secure-does", "what---secure-does-1", "the-channel-topologychannel"}
