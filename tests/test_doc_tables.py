"""Every Markdown table in the README and docs/ has as many cells in each row as in its header.

The docs' numbers are edited by scripts when a run lands; one such edit once put the study's
seven-column row into a four-column table, which GitHub renders by silently dropping cells."""
from __future__ import annotations

import re

import pytest

from test_doc_links import PAGES, _prose

UNESCAPED_PIPE = re.compile(r"(?<!\\)\|")
DELIMITER = re.compile(r"^\|?\s*:?-+:?\s*(\|\s*:?-+:?\s*)*\|?$")


def _cells(row: str) -> int:
    return len(UNESCAPED_PIPE.split(row.strip().strip("|")))


def _tables(lines: list[str]):
    """(header line, its cell count, rows) for each table: a header row, a delimiter row, rows."""
    i = 0
    while i < len(lines) - 1:
        header, delimiter = lines[i].strip(), lines[i + 1].strip()
        if header.startswith("|") and DELIMITER.match(delimiter):
            rows, j = [], i + 2
            while j < len(lines) and lines[j].strip().startswith("|"):
                rows.append(lines[j])
                j += 1
            yield header, _cells(header), _cells(delimiter), rows
            i = j
        else:
            i += 1


def test_the_pages_have_tables_to_check():
    assert sum(len(list(_tables(_prose(page)))) for page in PAGES) > 20


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_row_has_the_headers_cell_count(page):
    bad = []
    for header, width, delimiter_width, rows in _tables(_prose(page)):
        if delimiter_width != width:
            bad.append(f"{header[:60]}: delimiter has {delimiter_width} cells, header {width}")
        bad += [f"{header[:60]}: {_cells(row)} cells, header {width}: {row[:80]}"
                for row in rows if _cells(row) != width]
    assert not bad, "\n".join(bad)
