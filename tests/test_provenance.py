"""provenance.jsonl: appended whole, read back line by line, and `dreaming report` says in one
line when a table mixes code commits or precisions. (That `dreaming train` writes it at start
and resume is checked on real smoke runs in test_train_cli.py.)"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from click.testing import CliRunner

from dreaming_cli import provenance
from dreaming_cli.cli import main

COMMITTED = Path(__file__).resolve().parent.parent / "results" / "cpu" / "cup-catch"


def entry(commit: str | None, precision: str = "float32", **code) -> dict:
    return {"event": "start", "code": {"commit": commit, "dirty": False, "version": "0.1.0", **code},
            "precision": precision}


def copy_run(method: str, seed: int, dest: Path) -> Path:
    run = dest / method / f"seed{seed}"
    shutil.copytree(COMMITTED / method / f"seed{seed}", run)
    (run / provenance.PROVENANCE_FILE).unlink(missing_ok=True)
    return run


def notes(*paths: Path) -> list[str]:
    done = CliRunner().invoke(main, ["report", *map(str, paths), "--format", "md"])
    assert done.exit_code == 0, done.output
    return [line[2:] for line in done.output.splitlines() if line.startswith("- ")]


def test_append_keeps_every_entry_and_read_skips_a_torn_line(tmp_path):
    provenance.append(tmp_path, entry("a" * 40))
    with open(tmp_path / provenance.PROVENANCE_FILE, "ab") as f:
        f.write(b'{"event": "res')  # a line cut short by hand: never written so by `append`
    provenance.append(tmp_path, entry("b" * 40))
    assert [e["code"]["commit"][0] for e in provenance.read(tmp_path)] == ["a", "b"]
    assert provenance.read(tmp_path / "nowhere") == []


def test_short_commit_names_the_commit_the_version_or_nothing():
    assert provenance.short_commit(entry("0123456789" * 4)) == "0123456"
    assert provenance.short_commit(entry("0123456789" * 4, dirty=True)) == "0123456+dirty"
    assert provenance.short_commit(entry(None)) == "version 0.1.0"
    assert provenance.short_commit({}) == provenance.UNRECORDED


def test_this_checkout_reports_its_own_commit():
    code = provenance.code_version()
    assert code["version"] == "0.1.0"
    if (provenance.package_root() / ".git").exists():
        assert len(code["commit"]) == 40 and isinstance(code["dirty"], bool)


def test_report_says_when_a_table_mixes_commits(tmp_path):
    a, b = copy_run("dreaming", 0, tmp_path), copy_run("dreaming", 1, tmp_path)
    provenance.append(a, entry("1" * 40))
    provenance.append(b, entry("1" * 40))
    assert not [n for n in notes(tmp_path) if "mixes" in n]
    provenance.append(b, {**entry("2" * 40), "event": "resume"})  # b resumed at another commit
    assert "this table mixes 2 code commits (1111111: 2 runs; 2222222: 1 run)" in notes(tmp_path)
    c = copy_run("dreamer", 0, tmp_path)  # a committed run from before provenance
    assert any(n.startswith("this table mixes 3 code commits") and "unrecorded: 1 run" in n
               for n in notes(tmp_path))
    assert not [n for n in notes(c) if "mixes" in n]


def test_report_says_when_a_table_mixes_precisions(tmp_path):
    a, b = copy_run("dreaming", 0, tmp_path), copy_run("dreaming", 1, tmp_path)
    provenance.append(a, entry("1" * 40))
    provenance.append(b, entry("1" * 40, precision="bfloat16-autocast"))
    assert ("this table mixes 2 precisions (bfloat16-autocast: 1 run; float32: 1 run)"
            in notes(tmp_path))


def test_a_run_without_provenance_reads_its_precision_from_its_config(tmp_path):
    a, b = copy_run("dreaming", 0, tmp_path), copy_run("dreaming", 1, tmp_path)
    config = json.loads((b / "config.json").read_text())
    config["train"]["amp"] = True
    (b / "config.json").write_text(json.dumps(config))
    assert any(n.startswith("this table mixes 2 precisions") for n in notes(a, b))
