"""Every figure in docs/results/ (a table, a picture, a block of a command's output) names its date, commit and
machine and the command that reproduces it: the stamp line `voltswarm.provenance.stamp` prints, `Measured <date>
at <commit> on <machine> · reproduce: `<command>``, in its section or a section above it. The commit must be one
of this repository's, and the command one that today's command line accepts (or a script of the repository,
such as .ci/run, which measures the wheel's install)."""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from voltswarm import provenance
from voltswarm.commands.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
RESULTS = sorted((ROOT / "docs" / "results").rglob("*.md"))
STAMP = re.compile(r"^Measured (\d{4}-\d{2}-\d{2})(?: [\d:–-]+ UTC)? at ([0-9a-f]{7,40})(?:\+changes)? on (.+?) "
                   r"· reproduce: `([^`]+)`(?: and `([^`]+)`)*")
HEADING = re.compile(r"^(#+) ")


def figures(text: str) -> list[tuple[int, str, re.Match[str] | None]]:
    """(line number, first line, the stamp that covers it or None) of every table, picture and indented or
    fenced block. A stamp covers what follows it up to the next heading of its own level or above."""
    out: list[tuple[int, str, re.Match[str] | None]] = []
    level, stamp, prev, fenced = 0, None, "", False
    stamp_level = 0
    for n, line in enumerate(text.splitlines(), 1):
        if line.startswith("```"):
            if not fenced:
                out.append((n, line, stamp))
            fenced = not fenced
            prev = line
            continue
        if fenced:
            continue
        h = HEADING.match(line)
        if h:
            level = len(h.group(1))
            if stamp is not None and level <= stamp_level:
                stamp = None
        elif (m := STAMP.match(line)) is not None:
            stamp, stamp_level = m, level
        elif ((line.startswith("|") and not prev.startswith("|")) or line.lstrip().startswith("![")
              or (line.startswith("    ") and not prev.strip() and not prev.startswith("    "))):
            out.append((n, line, stamp))  # a table, a picture, a block of output
        prev = line
    return out


def _commit_exists(sha: str) -> bool | None:
    """Whether the repository has this commit; None where it cannot tell (no git, not a clone, or a shallow
    clone, which lacks the older commits)."""
    try:
        shallow = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--is-shallow-repository"],
                                 capture_output=True, text=True, timeout=30)
        if shallow.returncode != 0 or shallow.stdout.strip() != "false":
            return None
        r = subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{sha}^{{commit}}"], capture_output=True,
                           timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.returncode == 0


def test_the_rule_sees_an_unstamped_figure_and_a_stamp_that_ends_with_its_section():
    text = ("# Page\n\n## A\n\n" + provenance.stamp("voltswarm bench plant") + "\n\n| a |\n|---|\n\n### A.1\n\n| b |\n"
            "\n## B\n\n| c |\n\n![x](x.png)\n")
    got = [(line, m is not None) for _, line, m in figures(text)]
    assert got == [("| a |", True), ("| b |", True), ("| c |", False), ("![x](x.png)", False)]


@pytest.mark.parametrize("page", RESULTS, ids=[str(p.relative_to(ROOT)) for p in RESULTS])
def test_every_figure_names_its_date_commit_machine_and_command(page: Path):
    text = page.read_text(encoding="utf-8")
    found = figures(text)
    assert found, f"{page.relative_to(ROOT)}: no figure found (a results page holds measurements)"
    unstamped = [f"line {n}: {line[:60]}" for n, line, m in found if m is None]
    assert unstamped == [], (f"{page.relative_to(ROOT)}: figures without a stamp line above them in their section "
                             f"(`Measured <date> at <commit> on <machine> · reproduce: `<command>``, as every bench "
                             f"prints first): {unstamped}")


@pytest.mark.parametrize("page", RESULTS, ids=[str(p.relative_to(ROOT)) for p in RESULTS])
def test_each_stamp_names_a_commit_of_ours_and_a_command_that_runs(page: Path):
    parser = build_parser()
    bad = []
    for line in page.read_text(encoding="utf-8").splitlines():
        m = STAMP.match(line)
        if m is None:
            if line.startswith("Measured "):
                bad.append(f"not a stamp line: {line[:80]}")
            continue
        if _commit_exists(m.group(2)) is False:
            bad.append(f"{m.group(2)}: no such commit")
        for cmd in re.findall(r"`([^`]+)`", line[line.index("· reproduce:"):]):
            words = shlex.split(cmd)
            while words and re.fullmatch(r"[A-Z_]+=\S*", words[0]):  # CI=true voltswarm demo
                words.pop(0)
            if words[:1] != ["voltswarm"]:
                if not words or not (ROOT / words[0]).is_file():  # .ci/run
                    bad.append(f"{cmd}: neither a voltswarm command nor a script of the repository")
                continue
            with contextlib.redirect_stderr(io.StringIO()) as err:
                try:
                    parser.parse_args(words[1:])
                except SystemExit:
                    bad.append(f"{cmd}: {err.getvalue().strip().splitlines()[-1]}")
    assert bad == [], f"{page.relative_to(ROOT)}: {bad}"


REFERENCE = [ROOT / "README.md", *sorted((ROOT / "docs" / "reference").glob("*.md"))]
HASH = re.compile(r"(?<![\w/.-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}(?![\w/.-])")


@pytest.mark.parametrize("page", REFERENCE, ids=[str(p.relative_to(ROOT)) for p in REFERENCE])
def test_the_readme_and_the_reference_name_no_commit(page: Path):
    """The README and the reference pages say what is, not when or at which commit it was measured: that is
    for docs/results/ and docs/notes/."""
    found = HASH.findall(page.read_text(encoding="utf-8"))
    assert found == [], f"{page.relative_to(ROOT)} names commits {found}: move the figure to docs/results/"


def test_the_commit_rule_sees_a_hash_and_not_a_number():
    assert HASH.findall("at 6b1660e, 2147483647 steps, sha 0x1f, f6664e5") == ["6b1660e", "f6664e5"]
