"""docs/results.md shows what `dreaming report` prints over the committed runs: a run added under
results/cpu/ or results/connector/ without its table in the docs (or a table edited by hand)
fails here."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def report_rows(folder: str, *options: str) -> list[str]:
    result = subprocess.run(
        [sys.executable, "-m", "dreaming_cli", "report", str(REPO / "results" / folder),
         "--format", "md", "--paper", *options],
        capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    return [line.strip() for line in result.stdout.splitlines() if line.startswith("| ")]


def missing_from_docs(rows: list[str]) -> list[str]:
    docs = {line.strip() for line in (REPO / "docs" / "results.md").read_text().splitlines()}
    return [row for row in rows if row not in docs]


def test_the_study_tables_in_the_docs_are_what_report_prints_over_results_cpu():
    rows = report_rows("cpu", "--compare")
    assert len(rows) >= 8  # two headers, a row per task and its paper row, the comparisons
    assert any(row.startswith("| cup-catch | 100K") for row in rows)
    missing = missing_from_docs(rows)
    assert not missing, "docs/results.md lacks these rows of the report:\n" + "\n".join(missing)


def test_the_connector_table_in_the_docs_is_what_report_prints_over_results_connector():
    rows = report_rows("connector", "--decimals", "1")
    assert any(row.startswith("| connector-insert | 40K") for row in rows)
    missing = missing_from_docs(rows)
    assert not missing, "docs/results.md lacks these rows of the report:\n" + "\n".join(missing)
