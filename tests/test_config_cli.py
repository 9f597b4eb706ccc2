"""`dreaming config show`: every config key, its value under a preset and --set, its doc line."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from dreaming_cli.cli import main
from dreaming_cli.config import Config, all_keys, build_config, flatten, set_value, to_dict


def _invoke(*args: str):
    return CliRunner().invoke(main, list(args))


def test_every_key_is_one_line_with_its_value_and_doc():
    result = _invoke("config", "show")
    assert result.exit_code == 0, result.output
    header, *lines = result.stdout.splitlines()
    assert header == "# preset paper"
    assert [line.split(" = ")[0] for line in lines] == all_keys()
    docs = {line.split(" = ")[0]: line.split("  # ", 1)[1] for line in lines}
    assert all(docs.values()), [key for key, doc in docs.items() if not doc]  # every field documented
    assert docs["train.actor_warmup"].startswith("Updates at the start of a run that train the world model")
    assert docs["objective.free_nats"] == "KL below this many nats is not penalised (per KL term)."
    warmup = next(line for line in lines if line.startswith("train.actor_warmup = "))
    assert warmup.split("  #")[0].rstrip() == "train.actor_warmup = 0"


def test_a_preset_and_overrides_show_their_values_beside_the_defaults():
    result = _invoke("config", "show", "--preset", "cpu", "--set", "train.batch_size=8",
                     "--set", "objective.free_nats=1.5")
    assert result.exit_code == 0, result.output
    lines = {line.split(" = ")[0]: line for line in result.stdout.splitlines()[1:]}
    assert result.stdout.startswith("# preset cpu --set train.batch_size=8 --set objective.free_nats=1.5\n")
    assert lines["train.batch_size"].startswith("train.batch_size = 8 ")
    assert lines["train.batch_size"].endswith(" [default 50]")
    assert lines["env.action_repeat"].endswith(" [default 2]")  # the cpu preset's repeat 8
    assert lines["objective.free_nats"].endswith(" [default 3.0]")
    assert not lines["train.prefill"].endswith("]")  # the same as the default: no note


def test_json_is_the_config_train_would_run_with():
    args = ("--preset", "smoke", "--set", "train.steps=1000", "--set", "env.fast_render=false")
    records = json.loads(_invoke("config", "show", *args, "--json").stdout)
    assert [r["key"] for r in records] == all_keys()
    rebuilt = Config()
    for record in records:
        set_value(rebuilt, record["key"], record["value"])
    expected = build_config("smoke", {"train.steps": "1000", "env.fast_render": "false"})
    assert to_dict(rebuilt) == to_dict(expected)
    assert {r["key"]: r["default"] for r in records} == flatten(to_dict(Config()))


def test_a_bad_override_is_one_line_and_exit_code_2():
    result = _invoke("config", "show", "--set", "train.batchsize=8")
    assert result.exit_code == 2
    assert result.stderr.startswith("Error: Unknown config key 'train.batchsize'. Did you mean: train.batch_size?")
    assert result.stderr.count("\n") == 1


def test_train_help_points_to_config_show():
    result = _invoke("train", "--help")
    assert result.exit_code == 0
    assert "dreaming config show" in " ".join(result.stdout.split())


def test_every_preset_builds_and_changes_only_the_keys_it_names():
    from dreaming_cli.presets import PRESETS

    defaults = flatten(to_dict(Config()))
    for name, values in PRESETS.items():
        built = flatten(to_dict(build_config(name)))
        changed = {key for key in defaults if built[key] != defaults[key]}
        assert changed <= set(values), (name, changed - set(values))
        assert all(built[key] == value for key, value in values.items()), name


def test_a_retired_key_loads_at_todays_behaviour_and_is_refused_otherwise():
    """train.random_until_actor is gone: committed configs hold it at false, which is what the
    code does; true asked for a behaviour the code no longer has."""

    from dreaming_cli.config import from_dict
    from dreaming_cli.errors import ConfigError

    saved = to_dict(build_config("cpu"))
    saved["train"]["random_until_actor"] = False
    assert from_dict(saved) == build_config("cpu")
    saved["train"]["random_until_actor"] = True
    with pytest.raises(ConfigError, match="random_until_actor=true .* was retired"):
        from_dict(saved)
    with pytest.raises(ConfigError, match="Config key 'train.random_until_actor' was retired"):
        build_config("cpu", {"train.random_until_actor": "true"})
    committed = Path(__file__).resolve().parents[1] / "results" / "connector" / "connector-insert" / "dreamer" / "seed0"
    config = json.loads((committed / "config.json").read_text())
    assert config["train"]["random_until_actor"] is False
    assert from_dict(config).task == "connector-insert"
