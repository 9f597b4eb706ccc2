"""docs/method.md is the method the code cites: every "§N" in the package is a section of it, and
nothing cites the document outside the repository (SPEC) any more."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).parents[1]
PACKAGE = ROOT / "dreaming_cli"
METHOD = ROOT / "docs" / "method.md"


def sections() -> set[str]:
    """"3", "3.7", ... from the headings, and "8.N" from the numbered decisions of section 8."""
    found, in_decisions = set(), False
    for line in METHOD.read_text().splitlines():
        heading = re.match(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", line)
        if heading:
            found.add(heading.group(1))
            in_decisions = heading.group(1) == "8"
        elif in_decisions and (item := re.match(r"^(\d+)\. \*\*", line)):
            found.add(f"8.{item.group(1)}")
    return found


def cited() -> dict[str, list[str]]:
    """Every section the package's code cites (ranges like "§3.5–3.6" count both ends), and where."""
    where: dict[str, list[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            for first, last in re.findall(r"§(\d+(?:\.\d+)?)(?:[–-](\d+(?:\.\d+)?))?", line):
                for section in filter(None, (first, last)):
                    where.setdefault(section, []).append(f"{path.relative_to(ROOT)}:{number}")
    return where


def test_every_section_the_code_cites_exists():
    known, citations = sections(), cited()
    assert {"1", "2", "3.1", "3.7", "3.9", "4", "5", "6", "7", "8.1", "8.14"} <= known
    assert len(citations) >= 15  # the code does cite it
    missing = {section: places for section, places in citations.items() if section not in known}
    assert not missing


def test_no_code_cites_the_document_outside_the_repository():
    hits = [f"{p.relative_to(ROOT)}:{n}" for p in sorted(PACKAGE.rglob("*.py"))
            for n, line in enumerate(p.read_text().splitlines(), 1) if re.search(r"\bSPEC\b", line)]
    assert hits == []
