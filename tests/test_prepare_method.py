"""One way to build a method's configuration (``megadagger.il.prepare_method``): the rule by
hand, and every entry point (``train``, ``train --dataset``, ``drive``'s training rounds, the
protocol's training units) writing the same ``method_config`` for the same method and sizes."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from megadagger.il import METHODS, MethodConfigError, prepare_method


class _Task:
    """A task's declarations as ``config_for_task`` reads them (no episodes needed)."""

    act_dim = 2
    action_low = (-1.0, 0.0)
    action_high = (1.0, 4.0)  # 5% of each range: (0.1, 0.2)


def test_resolve_then_fill_in_for_the_task_by_hand():
    cfg = prepare_method("mega-dagger", {"updates_per_round": 7}, task=_Task, rollouts=12)
    assert cfg.updates_per_round == 7 and cfg.mixture_rollouts == 12
    assert cfg.gate_thresholds == pytest.approx((0.1, 0.2))
    assert cfg.with_(updates_per_round=1000, mixture_rollouts=None, gate_thresholds=None) \
        == METHODS["mega-dagger"]  # nothing else changed
    assert prepare_method(cfg, task=_Task, rollouts=12) == cfg  # idempotent
    assert prepare_method(cfg, task=_Task, rollouts=99) == cfg  # a resolved length stays
    # given thresholds win over the task's; no task or length: left open
    assert prepare_method("hg-dagger", {"gate_thresholds": (0.5, 0.5)}, task=_Task
                          ).gate_thresholds == (0.5, 0.5)
    open_ = prepare_method("hg-dagger")
    assert open_.gate_thresholds is None and open_.mixture_rollouts is None
    assert prepare_method("bc", task=_Task).gate_thresholds == pytest.approx((0.1, 0.2))
    with pytest.raises(MethodConfigError, match="unknown MethodConfig field"):
        prepare_method("bc", {"updates": 3})
    with pytest.raises(MethodConfigError, match="unknown method 'nope'"):
        prepare_method("nope")
    with pytest.raises(MethodConfigError, match="updates_per_round = -1: must be an integer >= 0"):
        prepare_method("bc", {"updates_per_round": -1})


def test_a_protocol_validates_method_fields_by_the_method_rule():
    """TrainingSpec's method fields have no bounds of their own: MethodConfig's apply."""
    from megadagger.experiments.protocol import ParameterSpec, TrainingSpec

    assert TrainingSpec(updates_per_round=0).updates_per_round == 0  # as MethodConfig allows
    for field, bad, rule in (("updates_per_round", -1, "an integer >= 0"),
                             ("batch_size", 0, "an integer >= 1"),
                             ("lr", 0.0, "a positive finite number"),
                             ("epsilon", 1.5, "in [-1, 1]"),
                             ("expert_block", 0, "an integer >= 1"),
                             ("episode_seed_period", -1, "an integer >= 0")):
        # the same rule, naming the field as a protocol spells it
        with pytest.raises(ValueError, match=rf"Value error, {field} = .*must be {re.escape(rule)}"):
            TrainingSpec(**{field: bad})
        with pytest.raises(MethodConfigError, match=rf"MethodConfig\.{field} = "):
            METHODS["mega-dagger"].with_(**{field: bad})  # the same rule
    with pytest.raises(ValueError, match=r"filter_beta value 7.5: filter_beta = 7.5: must be an integer >= 0"):
        ParameterSpec(name="filter_beta", values=(5, 7.5))
    assert ParameterSpec(name="filter_beta", values=(5.0, 70)).values == (5.0, 70.0)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A 2-rollout ``train`` run of MEGA-DAgger (its config.json and dataset.parquet)."""
    from megadagger.cli.main import app

    out = tmp_path_factory.mktemp("prep") / "train"
    r = CliRunner().invoke(app, ["train", "--track", "twin-straights", "--experts", "2",
                                 "--method", "mega-dagger", "--rollouts", "2",
                                 "--updates-per-round", "5", "--seed", "3", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


class _Stop(Exception):
    pass


def _unit_method_config(tmp_path: Path, monkeypatch) -> dict:
    """What a protocol's training unit (mega-dagger, 2 rollouts, 5 updates) writes into its
    config.json: the unit is run up to the training loop, which is stopped there."""
    import megadagger.il
    from megadagger.experiments.protocol import load_protocol
    from megadagger.experiments.runner import plan_units
    from megadagger.experiments.units import _run_train

    p = load_protocol("method-comparison", "tiny", {"tracks": ["twin-straights"],
                                                    "training.rollouts": 2,
                                                    "training.updates_per_round": 5})
    unit = next(pu.unit for pu in plan_units(p)
                if pu.unit.kind == "train" and pu.unit.method == "mega-dagger")

    def stop(*a, **k):
        raise _Stop

    monkeypatch.setattr(megadagger.il, "run_training", stop)
    with pytest.raises(_Stop):
        _run_train(unit, tmp_path / "unit")
    return json.loads((tmp_path / "unit" / "config.json").read_text())["method_config"]


def test_every_entry_point_writes_the_same_method_config(recorded, tmp_path, monkeypatch):
    from megadagger.cli.main import app
    from megadagger.humans.rounds import train_round as _train_round
    from megadagger.il import Dataset

    written = {"train": json.loads((recorded / "config.json").read_text())["method_config"]}
    off = tmp_path / "offline"
    r = CliRunner().invoke(app, ["train", "--dataset", str(recorded / "dataset.parquet"),
                                 "--method", "mega-dagger", "--updates-per-round", "5",
                                 "--seed", "3", "--out", str(off)])
    assert r.exit_code == 0, r.output
    written["train --dataset"] = json.loads((off / "config.json").read_text())["method_config"]
    rounds = tmp_path / "rounds"
    _train_round(Dataset.load(recorded / "dataset.parquet"), "mega-dagger", 3, rounds,
                 tmp_path / "novice", 5)
    written["drive"] = json.loads((rounds / "config.json").read_text())["method_config"]
    written["reproduce"] = _unit_method_config(tmp_path, monkeypatch)
    # independent expectation: the method's settings, 5 updates, a 2-rollout run, the racing
    # gate (0.1 rad, 1.0 m/s), as JSON
    expected = json.loads(json.dumps(METHODS["mega-dagger"].with_(
        updates_per_round=5, mixture_rollouts=2, gate_thresholds=(0.1, 1.0)).to_json()))
    for name, cfg in written.items():
        assert cfg == expected, name
