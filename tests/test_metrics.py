import json
import math
import signal
import subprocess
import sys
import time

import pytest

from dreaming_cli.training.metrics import MetricsLogger, read_metrics


def test_rows_are_written_and_read_back(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as logger:
        logger.log(0, {"train/return": 1.5, "loss/nce_k1": 0.25})
        logger.log(0, {"eval/return": 3.0})
        logger.log(1000, {"train/return": float("nan"), "loss/nce_k1": float("inf")})
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line) for line in lines] == read_metrics(tmp_path / "metrics.jsonl")
    assert read_metrics(tmp_path / "metrics.jsonl") == [
        {"step": 0, "train/return": 1.5, "loss/nce_k1": 0.25},
        {"step": 0, "eval/return": 3.0},
        {"step": 1000, "train/return": None, "loss/nce_k1": None},  # strict JSON: no NaN
    ]


def test_rows_are_on_disk_after_each_log(tmp_path):
    logger = MetricsLogger(tmp_path, tensorboard=False)
    logger.log(3, {"a": 1})
    assert read_metrics(tmp_path / "metrics.jsonl") == [{"step": 3, "a": 1.0}]  # before close
    logger.close()


def test_steps_never_go_back(tmp_path):
    logger = MetricsLogger(tmp_path, tensorboard=False)
    logger.log(10, {"a": 1})
    with pytest.raises(ValueError, match="before the last logged step 10"):
        logger.log(9, {"a": 1})
    with pytest.raises(ValueError, match="'step'"):
        logger.log(11, {"step": 1})
    logger.close()
    reopened = MetricsLogger(tmp_path, tensorboard=False)
    with pytest.raises(ValueError, match="before the last logged step 10"):
        reopened.log(5, {"a": 1})
    reopened.close()


def test_torn_last_line_is_tolerated_and_not_appended_to(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"step": 1, "a": 1.0}\n{"step": 2, "a": 2.0}\n{"step": 3, "a"')
    assert read_metrics(path) == [{"step": 1, "a": 1.0}, {"step": 2, "a": 2.0}]
    with MetricsLogger(tmp_path, tensorboard=False) as logger:
        logger.log(3, {"a": 3.5})
    assert read_metrics(path) == [{"step": 1, "a": 1.0}, {"step": 2, "a": 2.0}, {"step": 3, "a": 3.5}]
    assert path.read_text().endswith('{"step": 3, "a": 3.5}\n')


def test_bad_line_in_the_middle_is_skipped_with_a_warning(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_bytes(b'{"step": 1}\n\xff\xfe garbage\n{"step": 2}\n')
    with pytest.warns(UserWarning, match="metrics.jsonl:2"):
        assert read_metrics(path) == [{"step": 1}, {"step": 2}]


def test_truncate_after_resume(tmp_path):
    path = tmp_path / "metrics.jsonl"
    with MetricsLogger(tmp_path, tensorboard=False) as logger:
        for step in range(0, 100, 10):
            logger.log(step, {"train/return": step / 10})
            logger.log(step, {"eval/return": -step})
    with open(path, "a") as f:
        f.write('{"step": 100, "train/ret')  # the kill -9
    resumed = MetricsLogger(tmp_path, tensorboard=False)
    resumed.truncate_after(50)  # the checkpoint was at step 50
    rows = read_metrics(path)
    assert [row["step"] for row in rows] == [s for s in range(0, 60, 10) for _ in range(2)]
    assert rows[-1] == {"step": 50, "eval/return": -50.0}
    for step in range(60, 80, 10):
        resumed.log(step, {"train/return": step / 10})
    resumed.close()
    steps = [row["step"] for row in read_metrics(path)]
    assert steps == sorted(steps) and steps[-2:] == [60, 70]
    assert len([s for s in steps if s == 60]) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.jsonl"]  # no temp file left
    dropped_all = MetricsLogger(tmp_path, tensorboard=False)
    dropped_all.truncate_after(-1)
    dropped_all.log(0, {"a": 0})
    dropped_all.close()
    assert read_metrics(path) == [{"step": 0, "a": 0.0}]


def test_survives_kill_9(tmp_path):
    script = (
        "import sys, itertools\n"
        "from dreaming_cli.training.metrics import MetricsLogger\n"
        "logger = MetricsLogger(sys.argv[1], tensorboard=False)\n"
        "for step in itertools.count():\n"
        "    logger.log(step, {'loss/' + str(i): float(i) for i in range(200)})\n"
        "    if step == 20: print('ready', flush=True)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"ready"
    time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    rows = read_metrics(tmp_path / "metrics.jsonl")
    assert len(rows) > 20 and [row["step"] for row in rows] == list(range(len(rows)))
    with MetricsLogger(tmp_path, tensorboard=False) as logger:
        logger.truncate_after(10)
        logger.log(11, {"loss/0": 0.0})
    assert [row["step"] for row in read_metrics(tmp_path / "metrics.jsonl")] == [*range(11), 11]


def test_tensorboard_scalars_and_resume_purge(tmp_path):
    event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    with MetricsLogger(tmp_path) as logger:
        for step in range(0, 10):
            logger.log(step, {"train/return": float(step), "loss/nce_k1": 1.0 / (step + 1)})
    with MetricsLogger(tmp_path) as logger:
        logger.truncate_after(4)
        for step in range(5, 8):
            logger.log(step, {"train/return": 100.0 + step, "loss/nce_k1": 0.5})
    acc = event_accumulator.EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    assert {"train/return", "loss/nce_k1"} <= set(acc.Tags()["scalars"])
    events = acc.Scalars("train/return")
    assert [e.step for e in events] == list(range(8))
    assert [e.value for e in events] == [0, 1, 2, 3, 4, 105, 106, 107]
    assert math.isclose(acc.Scalars("loss/nce_k1")[0].value, 1.0)


def test_lists_go_to_jsonl_and_other_values_are_refused(tmp_path):
    with MetricsLogger(tmp_path) as logger:
        logger.log(5, {"eval/return": 2.0, "eval/returns": [1.0, 3.0, float("nan")]})
        with pytest.raises(TypeError, match="'bad' must be a number or a list of numbers, got dict"):
            logger.log(6, {"bad": {"a": 1}})
    assert read_metrics(tmp_path / "metrics.jsonl") == [
        {"step": 5, "eval/return": 2.0, "eval/returns": [1.0, 3.0, None]}
    ]
