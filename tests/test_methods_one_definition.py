"""A method name means one algorithm everywhere: ``megadagger train --method X`` and the
reproduction's X resolve to the same :class:`MethodConfig`, both taken from ``METHODS``; and a
method configuration is validated when it is made (errors name the field)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from megadagger.cli.main import app
from megadagger.experiments.protocol import METHOD_NAMES, load_protocol
from megadagger.experiments.runner import plan_units
from megadagger.experiments.units import _method_config
from megadagger.il import METHODS, MethodConfig, MethodConfigError, config_for_task, method_config

runner = CliRunner()
ROLLOUTS, UPDATES = 2, 3


def cli_config(tmp_path, method: str) -> dict:
    out = tmp_path / method
    r = runner.invoke(app, ["train", "--method", method, "--track", "twin-straights",
                            "--rollouts", str(ROLLOUTS), "--updates-per-round", str(UPDATES),
                            "--out", str(out)])
    assert r.exit_code == 0, r.output
    return json.loads((out / "config.json").read_text())["method_config"]


def reproduction_config(method: str) -> dict:
    p = load_protocol("method-comparison", "tiny", overrides={
        "methods": [method], "tracks": ["twin-straights"], "trials": 1,
        "training.rollouts": ROLLOUTS, "training.updates_per_round": UPDATES})
    (unit,) = [pu.unit for pu in plan_units(p) if pu.unit.kind == "train"]
    return json.loads(json.dumps(_method_config(unit).to_json()))


def test_one_method_list():
    assert tuple(METHODS) == METHOD_NAMES
    r = runner.invoke(app, ["train", "--help"], env={"COLUMNS": "400"})
    assert all(m in r.output for m in METHODS)


@pytest.mark.parametrize("method", sorted(METHODS))
def test_train_and_the_reproduction_run_the_same_algorithm(tmp_path, method):
    cli, rep = cli_config(tmp_path, method), reproduction_config(method)
    assert cli == rep
    # and it is the registry's method with only the sizes changed (and what the registry leaves
    # to the task, the gate thresholds, filled in from the racing task)
    from megadagger.scenarios.task import RacingTask

    reg = json.loads(json.dumps(config_for_task(METHODS[method].resolved(ROLLOUTS),
                                                RacingTask).to_json()))
    assert {k for k in reg if reg[k] != cli[k]} == {"updates_per_round"}
    # the paper's settings: MEGA-DAgger learns from every expert, the baselines from one;
    # every method trains after each rollout; DAgger's mixture spans the run. The ILEED-style
    # methods weigh several experts against each other, so they learn from all of them too
    all_experts = ("mega-dagger", "ileed", "ileed-filter")
    assert cli["experts"] == ("round_robin" if method in all_experts else "single")
    assert cli["train_every"] == "rollout" and cli["mixture_rollouts"] == ROLLOUTS


def test_train_schedule_option_overrides_only_that_field(tmp_path):
    out = tmp_path / "rr"
    r = runner.invoke(app, ["train", "--method", "hg-dagger", "--track", "twin-straights",
                            "--rollouts", "2", "--updates-per-round", "3", "--experts", "2",
                            "--schedule", "round-robin", "--out", str(out)])
    assert r.exit_code == 0, r.output
    cfg = json.loads((out / "config.json").read_text())["method_config"]
    assert cfg["experts"] == "round_robin"
    assert [json.loads(x)["expert_id"] for x in (out / "log.jsonl").read_text().splitlines()] == [0, 1]
    r = runner.invoke(app, ["train", "--method", "hg-dagger", "--schedule", "sometimes",
                            "--out", str(tmp_path / "bad")])
    assert r.exit_code != 0 and "sometimes" in r.output


@pytest.mark.parametrize(("change", "needle"), [
    ({"control": "gat"}, "MethodConfig.control = 'gat': choose one of"),
    ({"experts": "all"}, "MethodConfig.experts"),
    ({"train_every": "epoch"}, "MethodConfig.train_every"),
    ({"gate_thresholds": (0.1, -1.0)}, "MethodConfig.gate_thresholds"),
    ({"epsilon": 1.5}, "MethodConfig.epsilon"),
    ({"filter_beta": -1}, "MethodConfig.filter_beta"),
    ({"filter_beta": 2.5}, "MethodConfig.filter_beta"),
    ({"use_filter": "yes"}, "MethodConfig.use_filter"),
    ({"lr": float("nan")}, "MethodConfig.lr"),
    ({"mixture_start": 1.2}, "MethodConfig.mixture_start"),
    ({"mixture_rollouts": 0}, "MethodConfig.mixture_rollouts"),
    ({"omega_weights": (0.0, 0.0)}, "MethodConfig.omega_weights"),
    ({"hidden": (64, 0)}, "MethodConfig.hidden"),
    ({"random_truncation": True}, "random-truncation control replaces the data filter"),
    ({"gate_threshold": (1.0, 1.0)}, "unknown MethodConfig field(s) ['gate_threshold']"),
])
def test_bad_method_configs_name_the_field(change, needle):
    with pytest.raises(MethodConfigError) as e:
        METHODS["mega-dagger"].with_(**change)
    assert needle in str(e.value)


def test_numpy_scalars_and_switched_off_gate_dimensions_are_valid():
    import numpy as np

    cfg = method_config("bc", updates_per_round=np.int64(5), lr=np.float32(1e-3))
    assert cfg.updates_per_round == 5
    assert METHODS["hg-dagger"].with_(gate_thresholds=(float("inf"), 0.0)).gate_thresholds == \
        (float("inf"), 0.0)
    with pytest.raises(MethodConfigError, match="gate_thresholds"):
        METHODS["hg-dagger"].with_(gate_thresholds=(float("nan"), 1.0))
    with pytest.raises(MethodConfigError, match="updates_per_round"):
        method_config("bc", updates_per_round=np.float64(5.0))


def test_from_json_and_lookup_errors():
    good = METHODS["dagger"].resolved(7).to_json()
    assert MethodConfig.from_json(json.loads(json.dumps(good))) == METHODS["dagger"].resolved(7)
    old = {k: v for k, v in good.items() if k != "relabel_stored"}  # a file older than a field
    assert MethodConfig.from_json(old).relabel_stored is True
    with pytest.raises(MethodConfigError, match=r"unknown MethodConfig field\(s\) \['colour'\]"):
        MethodConfig.from_json({**good, "colour": "red"})
    with pytest.raises(MethodConfigError, match="unknown method 'hg'; choose from bc, dagger"):
        method_config("hg")
    # the random-truncation control is valid once the filter is off (as registered)
    assert METHODS["hg-dagger-random-trunc"].use_filter is False


def test_an_unresolved_mixture_is_refused_where_it_would_be_used():
    from megadagger.il.methods import control_rule

    with pytest.raises(MethodConfigError, match="mixture_rollouts is unresolved"):
        control_rule(METHODS["dagger"])
    assert control_rule(METHODS["dagger"].resolved(10)).schedule(9) == 0.0


def test_protocol_and_track_setting_defaults_are_the_methods_own():
    from megadagger.experiments.protocol import TRAINING_RUN_FIELDS, TrainingSpec
    from megadagger.tracks.settings import SETTING_KEYS

    default = MethodConfig()
    spec = TrainingSpec()
    for k in TrainingSpec.model_fields:
        if k not in TRAINING_RUN_FIELDS:
            assert getattr(spec, k) == getattr(default, k), k
    for key, (_, value) in SETTING_KEYS.items():
        if key.startswith("training."):
            assert value == getattr(default, key.split(".", 1)[1]), key
