"""Every table in the README and docs/results.md is what a command prints over the committed runs.

Above each table stands the command that prints it, as `<!-- table: COMMAND -->`: `dreaming
report results/...` or `python docs/seed_table.py results/...`. The tables after a marker, up to
the next marker or heading, must be the command's output tables, row for row. A table without a
marker, a run added under results/ without its table updated, or a cell edited by hand fails here.
"""
from __future__ import annotations

import functools
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", REPO / "docs" / "results.md"]
MARKER = re.compile(r"^<!-- table: (.+?) -->\s*$")
HEADING = re.compile(r"^#{1,6} ")
FENCE = re.compile(r"^\s*(```|~~~)")


def tables_in(lines: list[str]) -> list[list[str]]:
    """Runs of consecutive lines that start with `|`, outside fenced code."""
    tables, current, inside = [], [], False
    for line in lines:
        if FENCE.match(line):
            inside = not inside
        row = line.strip()
        if not inside and row.startswith("|"):
            current.append(row)
            continue
        if current:
            tables.append(current)
            current = []
    if current:
        tables.append(current)
    return tables


def marked_sections(text: str) -> list[tuple[str | None, list[list[str]]]]:
    """(command, its tables) for each stretch of the page; command None before the first marker
    and after a heading, where a table has no command."""
    sections: list[tuple[str | None, list[str]]] = [(None, [])]
    for line in text.splitlines():
        if match := MARKER.match(line.strip()):
            sections.append((match.group(1), []))
        elif HEADING.match(line):
            sections.append((None, []))
        else:
            sections[-1][1].append(line)
    return [(command, tables_in(lines)) for command, lines in sections]


@functools.cache
def output_tables(command: str) -> tuple[tuple[str, ...], ...]:
    words = shlex.split(command)
    if words[0] == "dreaming":
        argv = [sys.executable, "-m", "dreaming_cli", *words[1:]]
    elif words[0] == "python":
        argv = [sys.executable, *words[1:]]
    else:
        raise AssertionError(f"a table's command runs `dreaming` or `python`: {command}")
    result = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, f"{command}: {result.stderr}"
    return tuple(tuple(table) for table in tables_in(result.stdout.splitlines()))


def differences(text: str) -> list[str]:
    """Each table of the page that is not its command's output, or has no command."""
    found = []
    for command, tables in marked_sections(text):
        if command is None:
            found += [f"a table without a `<!-- table: COMMAND -->` above it: {table[0][:70]}"
                      for table in tables]
            continue
        expected = output_tables(command)
        if len(tables) != len(expected):
            found.append(f"{command}: prints {len(expected)} tables, the page shows {len(tables)}")
        for shown, printed in zip(tables, expected):
            found += [f"{command}:\n  page:    {row}\n  printed: {want}"
                      for row, want in zip(shown, printed) if row != want]
            if len(shown) != len(printed):
                found.append(f"{command}: prints {len(printed)} rows, the page shows {len(shown)}")
    return found


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_table_is_what_its_command_prints_over_the_committed_runs(page):
    problems = differences(page.read_text())
    assert not problems, f"{page.relative_to(REPO)}:\n" + "\n".join(problems)


def test_the_pages_show_the_study_and_the_connector_tables():
    commands = [command for page in PAGES for command, _ in marked_sections(page.read_text()) if command]
    assert "dreaming report results/cpu --format md --compare --paper" in commands
    assert any(command.startswith("dreaming report results/connector") for command in commands)
    study = output_tables("dreaming report results/cpu --format md --compare --paper")
    assert any(row.startswith("| cup-catch | 100K") for row in study[0])
    assert len(study) == 2 and len(study[1]) >= 4  # the table, then the comparisons


def test_an_edited_cell_a_missing_row_and_an_unmarked_table_are_found():
    page = (REPO / "docs" / "results.md").read_text()
    assert differences(page) == []
    row = next(line for line in page.splitlines() if line.startswith("| cup-catch | 100K |"))
    edited = row.replace("793", "795", 1)
    assert edited != row
    assert any("795" in problem for problem in differences(page.replace(row, edited)))
    unmarked = page + "\n## More\n\n| a | b |\n|--|--|\n| 1 | 2 |\n"
    assert any("without" in problem for problem in differences(unmarked))
    fewer = page.replace(row + "\n", "", 1)
    assert any("rows" in problem for problem in differences(fewer))
