"""Per-sample extras a task declares, and the gate thresholds a task sizes.

The learning core knows no pose: a task declares extras (name -> per-sample shape), every step
gives them, the recorded samples and the dataset keep them as columns of their own, files store
them (and files written before extras existed, with their fixed ``pose`` column, still load).
The HG-DAgger gate's thresholds default to the task's, else 5% of each action range.

Every expected value is written by hand from the documented rule.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from megadagger.il import (
    METHODS,
    AlwaysExpert,
    CheckpointError,
    Dataset,
    Extra,
    Status,
    ThresholdGate,
    collect_rollout,
    config_for_task,
    resolve_gate_thresholds,
    run_training,
)
from megadagger.il.interfaces import StepResult, normalize_extras
from megadagger.il.methods import control_rule as _control_rule
from megadagger.il.offline import recorded_rollouts, run_offline_training

from .rules_tasks import FixedNovice, ScriptedTask

DATA = Path(__file__).resolve().parent / "data"
RNG = np.random.default_rng


class PoseTask(ScriptedTask):
    """:class:`ScriptedTask` that declares a ``pose`` ``(3,)`` and an int ``lap`` ``()`` extra.

    After step t of expert e the pose is ``[e, t + 1, -(t + 1)]`` and the lap ``10 e + t``.
    ``broken`` makes step 1's extras wrong: ``"missing"``, ``"shape"`` or ``"undeclared"``.
    """

    extras = {"pose": (3,), "lap": Extra((), "int32")}

    def __init__(self, n_steps: int, num_experts: int = 1, broken: str | None = None,
                 **kw) -> None:
        super().__init__(n_steps, num_experts, **kw)
        self.broken = broken

    def step(self, action: np.ndarray, expert_in_control: bool) -> StepResult:
        e, t = self.expert, self.t
        res = super().step(action, expert_in_control)
        ex = {"pose": np.array([e, t + 1, -(t + 1)], np.float64), "lap": 10 * e + t}
        if t == 1 and self.broken == "missing":
            del ex["pose"]
        elif t == 1 and self.broken == "shape":
            ex["pose"] = np.zeros((1, 3))
        elif t == 1 and self.broken == "undeclared":
            ex["speed"] = np.float32(1.0)
        res.extras = ex
        return res


# ------------------------------------------------------------------ declarations
def test_declarations_are_normalised_and_bad_ones_name_the_field():
    assert normalize_extras({"pose": (3,), "n": 2, "lap": Extra((), "int32"),
                             "grid": {"shape": [2, 2], "dtype": "bool"}}) == {
        "pose": Extra((3,), "float32"), "n": Extra((2,), "float32"),
        "lap": Extra((), "int32"), "grid": Extra((2, 2), "bool")}
    assert normalize_extras(None) == {}
    for decl, words in [({"obs": (3,)}, ["'obs'", "already has a column"]),
                        ({"my pose": (3,)}, ["'my pose'", "identifier"]),
                        ({"pose": (0,)}, ["'pose'", "positive"]),
                        ({"pose": (3.0,)}, ["'pose'", "positive ints"]),
                        ({"pose": Extra((3,), "object")}, ["'pose'", "float, int or bool"]),
                        ({"pose": Extra((3,), "nonsense")}, ["'pose'", "unknown dtype"])]:
        with pytest.raises(ValueError) as e:
            normalize_extras(decl, "T.extras")
        for w in ["T.extras", *words]:
            assert w in str(e.value), (decl, str(e.value))


# ------------------------------------------------------------------ collection
def test_collect_records_the_declared_extras_of_recorded_steps_only():
    # gate: the novice (label 0) disagrees with the expert (label 10) on steps 1 and 3 only, so
    # only those two steps are recorded, each with the extras *after* its step
    nov = FixedNovice(lambda o: [10.0 if np.argmax(o) in (0, 2, 4) else 0.0, 0.0])
    ro = collect_rollout(PoseTask(5), nov, 0, ThresholdGate((0.5, 0.5)), seed=0, rng=RNG(0))
    assert ro.step.tolist() == [1, 3]
    assert set(ro.extras) == {"pose", "lap"}
    assert ro.extras["pose"].dtype == np.float32 and ro.extras["lap"].dtype == np.int32
    assert ro.extras["pose"].tolist() == [[0, 2, -2], [0, 4, -4]]
    assert ro.extras["lap"].tolist() == [1, 3]


def test_a_task_without_extras_records_none():
    ro = collect_rollout(ScriptedTask(3), None, 0, AlwaysExpert(), seed=0, rng=RNG(0))
    assert ro.extras == {} and len(ro) == 3


@pytest.mark.parametrize("broken,words", [
    ("missing", ["step 1", "missing 'pose'", "(3,)"]),
    ("shape", ["step 1", "'pose'", "(1, 3)", "(3,)"]),
    ("undeclared", ["step 1", "'speed'", "not declared"]),
])
def test_a_wrong_extra_is_an_error_naming_it(broken, words):
    with pytest.raises(ValueError) as e:
        collect_rollout(PoseTask(4, broken=broken), None, 0, AlwaysExpert(), seed=0, rng=RNG(0))
    for w in words:
        assert w in str(e.value), str(e.value)


def test_extras_a_task_does_not_declare_are_refused():
    class Undeclared(ScriptedTask):
        def step(self, action, expert_in_control):
            res = super().step(action, expert_in_control)
            res.extras = {"pose": np.zeros(3)}
            return res

    with pytest.raises(ValueError, match="'pose' not declared"):
        collect_rollout(Undeclared(2), None, 0, AlwaysExpert(), seed=0, rng=RNG(0))


# ------------------------------------------------------------------ dataset and files
def _three_rows(ds: Dataset) -> None:
    ds.append(np.eye(3), np.ones((3, 2)), expert_id=0, rollout_id=0, step=np.arange(3),
              safety=np.zeros(3), progress=np.ones(3),
              extras={"pose": [[1, 2, 3], [4, 5, 6], [7, 8, 9]], "lap": [5, 6, 7],
                      "grid": np.array([[[1, 0], [0, 1]]] * 3, bool)})


def test_dataset_extras_columns_round_trip_through_a_file(tmp_path):
    ds = Dataset(3, 2, capacity=1, extras={"pose": (3,), "lap": Extra((), "int32"),
                                            "grid": Extra((2, 2), "bool")})
    _three_rows(ds)
    ds.append(np.ones((1, 3)), np.zeros((1, 2)), expert_id=1, rollout_id=1, step=[0],
              safety=[0.0], progress=[1.0], extras={"lap": [8], "grid": np.zeros((1, 2, 2))})
    assert ds.column("pose").shape == (4, 3)
    assert ds.column("pose")[:3].tolist() == [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert np.isnan(ds.column("pose")[3]).all()  # a float extra left out: NaN
    assert ds.column("lap").tolist() == [5, 6, 7, 8] and ds.column("lap").dtype == np.int32
    assert ds.column("grid").shape == (4, 2, 2) and ds.column("grid")[0].tolist() == [
        [True, False], [False, True]]
    ds.save(tmp_path / "x.parquet")
    back = Dataset.load(tmp_path / "x.parquet")
    assert back.extras == ds.extras
    for name in ("pose", "lap", "grid", "obs", "action"):
        np.testing.assert_array_equal(back.column(name), ds.column(name), err_msg=name)
        assert back.column(name).dtype == ds.column(name).dtype, name
    # an empty dataset keeps its declaration too
    Dataset(3, 2, extras=ds.extras).save(tmp_path / "e.parquet")
    empty = Dataset.load(tmp_path / "e.parquet")
    assert len(empty) == 0 and empty.extras == ds.extras
    assert empty.column("grid").shape == (0, 2, 2)


def test_a_dataset_without_extras_has_no_pose_column(tmp_path):
    import pyarrow.parquet as pq

    ds = Dataset(3, 2)
    assert ds.extras == {}
    ds.append(np.eye(3), np.ones((3, 2)), expert_id=0, rollout_id=0, step=np.arange(3),
              safety=np.zeros(3), progress=np.ones(3))
    with pytest.raises(KeyError):
        ds.column("pose")
    ds.save(tmp_path / "n.parquet")
    assert "pose" not in pq.read_table(tmp_path / "n.parquet").column_names
    assert Dataset.load(tmp_path / "n.parquet").extras == {}


def test_dataset_append_names_a_wrong_extra_and_writes_nothing():
    ds = Dataset(3, 2, extras={"pose": (3,), "lap": Extra((), "int32")})
    kw = dict(expert_id=0, rollout_id=0, step=np.arange(2), safety=np.zeros(2),
              progress=np.ones(2))
    for extras, words in [({"pose": np.zeros((2, 2)), "lap": [1, 2]}, ["'pose'", "(2, 2)",
                                                                         "(2, 3)"]),
                          ({"pose": np.zeros((2, 3))}, ["missing extra 'lap'"]),
                          ({"lap": [1, 2], "speed": [1, 2]}, ["'speed'", "not declared"])]:
        with pytest.raises(ValueError) as e:
            ds.append(np.zeros((2, 3)), np.zeros((2, 2)), extras=extras, **kw)
        for w in words:
            assert w in str(e.value), str(e.value)
    assert len(ds) == 0  # nothing half-written


def test_a_file_of_the_fixed_pose_layout_loads_with_pose_as_extra(tmp_path):
    """``tests/data/dataset_v1.parquet`` was written by the schema-1 code (the fixed ``pose``
    column): rollout 0 = 3 rows of expert 1 with poses [1, 2, 0.5], [1.5, 2.5, 0.25], [2, 3, 0],
    statuses KEPT, FILTERED_UNSAFE, KEPT, novice actions [NaN, NaN], [0, 1], [0.5, 2] and the
    third step novice-driven; rollout 1 = 2 rows of expert 0 appended without poses; then row 0
    relabelled to [0.4, 4] by row 4 at rollout 1. obs row i = [4i, 4i+1, 4i+2, 4i+3] / 4."""
    ds = Dataset.load(DATA / "dataset_v1.parquet")
    assert (ds.obs_dim, ds.act_dim, len(ds)) == (4, 2, 5)
    assert ds.extras == {"pose": Extra((3,), "float32")}
    pose = ds.column("pose")
    assert pose[:3].tolist() == [[1.0, 2.0, 0.5], [1.5, 2.5, 0.25], [2.0, 3.0, 0.0]]
    assert np.isnan(pose[3:]).all()
    np.testing.assert_array_equal(ds.column("obs"), np.arange(20).reshape(5, 4) / 4)
    assert ds.column("action")[0].tolist() == [pytest.approx(0.4), 4.0]
    assert ds.column("original_action")[0].tolist() == [pytest.approx(0.1), 1.0]
    assert ds.column("replaced_by").tolist() == [4, -1, -1, -1, -1]
    assert ds.column("status").tolist() == [Status.KEPT, Status.FILTERED_UNSAFE, Status.KEPT,
                                            Status.KEPT, Status.KEPT]
    assert ds.column("expert_id").tolist() == [1, 1, 1, 0, 0]
    assert ds.column("expert_in_control").tolist() == [True, True, False, True, True]
    assert ds.column("safety").tolist() == [0.5, -0.25, 1.0, 0.75, 0.125]
    nov = ds.column("novice_action")
    assert np.isnan(nov[0]).all() and nov[1:3].tolist() == [[0.0, 1.0], [0.5, 2.0]]
    assert [r["outcome"] for r in ds.rollouts] == ["overtake", "timeout"]
    # written again it is a current file with the same columns
    ds.save(tmp_path / "v2.parquet")
    back = Dataset.load(tmp_path / "v2.parquet")
    assert back.extras == ds.extras
    np.testing.assert_array_equal(back.column("pose"), pose)
    # the recorded rollouts of the old file carry the pose on to an offline replay
    ros = recorded_rollouts(ds)
    assert [ro.extras["pose"].shape for ro in ros] == [(2, 3), (2, 3)]  # step 2 novice-driven
    assert ros[0].extras["pose"].tolist() == [[1.0, 2.0, 0.5], [1.5, 2.5, 0.25]]


def test_a_file_with_a_bad_extras_declaration_is_reported_as_corrupt(tmp_path):
    import pyarrow.parquet as pq

    from megadagger.il import DatasetError

    ds = Dataset(3, 2, extras={"pose": (3,)})
    ds.save(tmp_path / "a.parquet")
    t = pq.read_table(tmp_path / "a.parquet")
    meta = dict(t.schema.metadata)
    meta[b"megadagger.extras"] = json.dumps({"obs": {"shape": [3]}}).encode()
    pq.write_table(t.replace_schema_metadata(meta), tmp_path / "b.parquet")
    with pytest.raises(DatasetError, match=r"b\.parquet.*corrupt.*'obs'"):
        Dataset.load(tmp_path / "b.parquet")


def test_minari_export_and_import_keep_the_extras(tmp_path):
    pytest.importorskip("minari")
    from megadagger.io.minari_io import export_minari, import_minari

    ds = Dataset(3, 2, extras={"pose": (3,), "lap": Extra((), "int32"),
                               "grid": Extra((2, 2), "bool")})
    _three_rows(ds)
    ds.add_rollout({"rollout_id": 0, "outcome": "timeout"})
    export_minari(ds, tmp_path, "test/extras-v0")
    back = import_minari(tmp_path, "test/extras-v0")
    assert back.extras == ds.extras
    for name in ("pose", "lap", "grid"):
        np.testing.assert_array_equal(back.column(name), ds.column(name), err_msg=name)
        assert back.column(name).dtype == ds.column(name).dtype, name


# ------------------------------------------------------------------ the loop
def test_training_and_offline_replay_keep_the_tasks_extras(tmp_path):
    cfg = METHODS["bc"].with_(updates_per_round=2, hidden=(4,), use_filter=False,
                              experts="round_robin")
    res = run_training(PoseTask(3, num_experts=2), cfg, 2, seed=0)
    ds = res.dataset
    assert ds.extras == {"pose": Extra((3,), "float32"), "lap": Extra((), "int32")}
    # rollout r is supervised by expert r (round robin); pose after step t = [e, t+1, -(t+1)]
    assert ds.column("pose").tolist() == [[0, 1, -1], [0, 2, -2], [0, 3, -3],
                                          [1, 1, -1], [1, 2, -2], [1, 3, -3]]
    assert ds.column("lap").tolist() == [0, 1, 2, 10, 11, 12]
    ds.save(tmp_path / "rec.parquet")
    off = run_offline_training(Dataset.load(tmp_path / "rec.parquet"), cfg, seed=0)
    assert off.dataset.extras == ds.extras
    np.testing.assert_array_equal(off.dataset.column("pose"), ds.column("pose"))
    np.testing.assert_array_equal(off.dataset.column("lap"), ds.column("lap"))
    # a task without extras: its run's dataset has none
    assert run_training(ScriptedTask(2), cfg, 1, seed=0).dataset.extras == {}


# ------------------------------------------------------------------ gate thresholds
class Bounded:
    """Declarations only: a 3-D action with bounds and no thresholds."""

    act_dim = 3
    action_low = (-2.0, 0.0, -1.0)
    action_high = (2.0, 10.0, 1.0)


class Declared(Bounded):
    gate_thresholds = (0.3, 0.4, 0.5)


class Bare:
    act_dim = 2


def test_gate_thresholds_come_from_the_config_then_the_task_then_its_bounds():
    assert resolve_gate_thresholds(Declared, (1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    assert resolve_gate_thresholds(Declared) == (0.3, 0.4, 0.5)
    # 5% of each range: 4 -> 0.2, 10 -> 0.5, 2 -> 0.1
    assert resolve_gate_thresholds(Bounded) == pytest.approx((0.2, 0.5, 0.1))
    assert resolve_gate_thresholds(Bare(), required=False) is None
    with pytest.raises(ValueError, match=r"MethodConfig\.gate_thresholds.*Bare.*2 thresholds"):
        resolve_gate_thresholds(Bare())


@pytest.mark.parametrize("task,given,words", [
    (Bare, (0.1, 1.0, 2.0), ["MethodConfig.gate_thresholds", "3 thresholds", "2-dimensional"]),
    (Bare, (0.1,), ["MethodConfig.gate_thresholds", "1 thresholds"]),
    (Declared, (0.1, -1.0, 0.0), ["MethodConfig.gate_thresholds", ">= 0"]),
    (Bare, (0.1, float("nan")), ["MethodConfig.gate_thresholds", ">= 0"]),
])
def test_bad_gate_thresholds_name_the_field(task, given, words):
    with pytest.raises(ValueError) as e:
        resolve_gate_thresholds(task, given)
    for w in words:
        assert w in str(e.value), str(e.value)


def test_bad_task_declarations_name_the_task():
    class Wrong(Bare):
        gate_thresholds = (0.1, 1.0, 5.0)

    class Flat(Bare):
        action_low, action_high = (0.0, 1.0), (1.0, 1.0)

    with pytest.raises(ValueError, match=r"Wrong\.gate_thresholds: 3 thresholds"):
        resolve_gate_thresholds(Wrong())
    with pytest.raises(ValueError, match=r"Flat's action bounds"):
        resolve_gate_thresholds(Flat())
    assert resolve_gate_thresholds(Bare, (0.0, float("inf"))) == (0.0, float("inf"))


def test_the_method_config_leaves_the_thresholds_to_the_task():
    for name, m in METHODS.items():
        assert m.gate_thresholds is None, name
    cfg = config_for_task(METHODS["hg-dagger"], Bounded)
    assert cfg.gate_thresholds == pytest.approx((0.2, 0.5, 0.1))
    assert _control_rule(cfg).thresholds.tolist() == pytest.approx([0.2, 0.5, 0.1])
    # a method without a gate does not need them from a task that has none
    assert config_for_task(METHODS["bc"], Bare).gate_thresholds is None
    with pytest.raises(ValueError, match="gate_thresholds"):
        config_for_task(METHODS["mega-dagger"], Bare)
    # round trip through JSON, resolved or not
    assert type(cfg).from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    raw = METHODS["hg-dagger"]
    assert type(raw).from_json(json.loads(json.dumps(raw.to_json()))) == raw


class BoundedScripted(ScriptedTask):
    """Label ``[10, 0]`` each step, actions within [0, 20] x [-1, 1]: 5% -> (1.0, 0.1)."""

    action_low = (0.0, -1.0)
    action_high = (20.0, 1.0)


def test_a_run_gates_with_the_resolved_thresholds_and_records_them(tmp_path):
    # gate with thresholds from the bounds: (1.0, 0.1). The untrained novice answers close to 0,
    # about 10 away from the label: every step is a takeover, as ThresholdGate((1.0, 0.1)) says
    cfg = METHODS["hg-dagger"].with_(updates_per_round=1, hidden=(4,))
    res = run_training(BoundedScripted(4), cfg, 1, seed=0, checkpoint_dir=tmp_path / "ck")
    assert res.history[0]["expert_steps"] == 4
    state = json.loads((tmp_path / "ck" / "rollout-0000001" / "state.json").read_text())
    assert state["config"]["gate_thresholds"] == pytest.approx([1.0, 0.1])
    assert res.policy.train_config["gate_thresholds"] == pytest.approx([1.0, 0.1])
    # the same method resumes (resolved again to the same values) ...
    run_training(BoundedScripted(4), cfg, 2, seed=0, checkpoint_dir=tmp_path / "ck")
    # ... other explicit thresholds do not
    with pytest.raises(CheckpointError, match="gate_thresholds"):
        run_training(BoundedScripted(4), cfg.with_(gate_thresholds=(2.0, 0.1)), 3, seed=0,
                     checkpoint_dir=tmp_path / "ck")


def test_racing_configs_resolve_to_the_committed_ones():
    """The reproduction's resolved method config is the one its committed results hold, for
    every committed training unit (the racing task declares the paper's 0.1 rad, 1.0 m/s)."""
    from megadagger.experiments.units import Unit, _method_config
    from megadagger.scenarios.task import RacingTask

    results = Path(__file__).resolve().parent.parent / "docs" / "results"
    units = sorted(results.glob("*/units/train-*/result.json"))
    assert len(units) >= 10
    for f in units:
        got = json.loads((f.parent / "unit.json").read_text())
        cfg = _method_config(Unit.from_json(got))
        committed = json.loads(f.read_text())["method_config"]
        now = json.loads(json.dumps(cfg.to_json()))
        assert {k: now.get(k) for k in committed} == committed, f
    assert RacingTask.gate_thresholds == (0.1, 1.0)
