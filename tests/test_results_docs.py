"""docs/results.md shows what `dreaming report` prints over the committed study runs: a study run
added under results/cpu/ without its table in the docs (or a table edited by hand) fails here."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_study_tables_in_the_docs_are_what_report_prints_over_results_cpu():
    result = subprocess.run(
        [sys.executable, "-m", "dreaming_cli", "report", str(REPO / "results" / "cpu"),
         "--format", "md", "--compare", "--paper"],
        capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    rows = [line.strip() for line in result.stdout.splitlines() if line.startswith("| ")]
    assert len(rows) >= 8  # two headers, a row per task and its paper row, the comparisons
    assert any(row.startswith("| cup-catch | 100K") for row in rows)
    docs = {line.strip() for line in (REPO / "docs" / "results.md").read_text().splitlines()}
    missing = [row for row in rows if row not in docs]
    assert not missing, "docs/results.md lacks these rows of the report:\n" + "\n".join(missing)
