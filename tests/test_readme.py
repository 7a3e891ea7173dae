"""The README is a user's guide: short, with the results table, and the user pages carry no development
traces (paths outside the repository, issue numbers) and no dead links.

User pages, checked here: README.md, every docs/*.md (docs/commands.md, docs/world.md, docs/deploy.md,
...) and docs/results/README.md, the index of the result pages. Not user pages, not checked: lab/ (the
dated research journal names sessions, issues and machines on purpose), the READMEs of run and result
folders under docs/results/*/ (written from a run's own records or beside its data) and the other
docs/results/*.md result pages (each records how and where it was measured).

Plain text reading only (no dualcl import), so it runs in well under a second.
"""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_LINES = 250
SCENARIOS = ("2-Curve Search", "3-Central Tower", "4-Curve Search", "5-Central Tower", "1-Central Tower", "Empty")
FORBIDDEN = [(re.compile(r"\.\./shared"), "a path outside the repository (../shared)"),
             (re.compile(r"/work/"), "a path outside the repository (/work/)"),
             (re.compile(r"\bissues?\s*#?\s*\d+", re.I), "an issue number")]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def user_pages() -> list[Path]:
    return [README, *sorted((ROOT / "docs").glob("*.md")), ROOT / "docs" / "results" / "README.md"]


def lines_of(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines()


def cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def test_readme_is_at_most_250_lines():
    n = len(lines_of(README))
    assert n <= MAX_LINES, f"README.md has {n} lines, more than {MAX_LINES}; line {MAX_LINES + 1}: " \
                           f"{lines_of(README)[MAX_LINES]!r}"


def test_readme_has_the_results_table():
    """A markdown table whose header names the six test scenarios, with a row of the paper's numbers and a
    row of ours for `--policy dualcl`, each with six numbers."""
    lines = lines_of(README)
    headers = [i for i, line in enumerate(lines)
               if line.lstrip().startswith("|") and all(name in line for name in SCENARIOS)]
    assert headers, f"README.md: no table header names all six scenarios {SCENARIOS}"
    start = headers[0]
    assert re.fullmatch(r"\|?(\s*:?-{3,}:?\s*\|)+\s*:?-*:?\s*\|?", lines[start + 1].strip()), \
        f"README.md line {start + 2}: the table's header is not followed by a separator row: {lines[start + 1]!r}"
    rows = []
    for number, line in enumerate(lines[start + 2:], start + 3):
        if not line.lstrip().startswith("|"):
            break
        rows.append((number, line))
    number_cell = re.compile(r"\d\.\d{3}")

    def has_numbers(line):
        return sum(bool(number_cell.search(c)) for c in cells(line)[1:]) >= 5

    paper = [(n, line) for n, line in rows if cells(line)[0].lower().startswith("paper")]
    ours = [(n, line) for n, line in rows if cells(line)[0].lower().startswith("ours") and "--policy dualcl`" in line]
    assert paper, f"README.md line {start + 1}: the results table has no row labelled as the paper's"
    assert ours, f"README.md line {start + 1}: the results table has no row labelled as ours for `--policy dualcl`"
    for n, line in paper + ours:
        assert len(cells(line)) == 1 + len(SCENARIOS), f"README.md line {n}: not one cell per scenario: {line!r}"
    for n, line in ours:
        assert has_numbers(line), f"README.md line {n}: the `--policy dualcl` row lacks its numbers: {line!r}"
    assert any(has_numbers(line) for _, line in paper), "README.md: no paper row with its numbers"


def test_user_pages_have_no_development_traces():
    problems = []
    for page in user_pages():
        for number, line in enumerate(lines_of(page), 1):
            for pattern, what in FORBIDDEN:
                if pattern.search(line):
                    problems.append(f"{page.relative_to(ROOT)}:{number}: {what}: {line.strip()!r}")
    assert not problems, "\n".join(problems)


def test_readme_links_point_into_the_repository():
    problems = []
    for number, line in enumerate(lines_of(README), 1):
        for target in LINK.findall(line):
            if re.match(r"[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
                continue  # a web address or an anchor on this page
            path = target.split("#", 1)[0]
            if path.startswith("/") or not (ROOT / path).exists():
                problems.append(f"README.md:{number}: link to {target!r}, which is not in the repository: "
                                f"{line.strip()!r}")
    assert not problems, "\n".join(problems)
