"""One observation spec (megadagger.car.ObservationSpec): its layout and scan -> observation
function, its JSON form, the policy card written by training and read back by evaluation, ONNX
export, the drive pipeline and bag import — checked with a policy trained on another stride."""

from __future__ import annotations

import importlib.util
import json
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from megadagger.car import (
    CAR_LENGTH,
    CAR_WIDTH,
    CBFParams,
    ObservationSpec,
    ObservationSpecError,
    ObservationSpecWarning,
    ScanError,
)

STRIDE20 = ObservationSpec(step=20, offset=5)  # 54 values: beams 5, 25, ..., 1065
GUESS20 = ObservationSpec(step=20)  # what the old rule guesses for 54 values: 0, 20, ..., 1060


# ------------------------------------------------------------------------------- the spec
def test_default_spec_is_the_authors_layout_and_bit_identical_to_the_old_rule():
    s = ObservationSpec()
    assert (s.num_beams, s.step, s.offset, s.dim, s.max_range) == (1080, 10, 0, 108, 30.0)
    np.testing.assert_array_equal(s.indices(), np.arange(0, 1080, 10))
    # the scenario's angles were beam_angles(1080)[::10]: -2.35 + i * 4.7 / 1079, every 10th
    old = -4.7 / 2.0 + np.arange(1080) * (4.7 / 1079)
    assert np.array_equal(s.angles(), old[::10])
    assert STRIDE20.dim == 54 and np.array_equal(STRIDE20.angles(), old[5::20])
    assert ObservationSpec(step=7, offset=3).dim == len(range(3, 1080, 7))


def test_observe_selects_clips_and_handles_non_finite_by_hand():
    s = ObservationSpec(num_beams=6, step=2, offset=1, max_range=5.0)  # beams 1, 3, 5
    assert s.dim == 3
    r = np.array([9.0, 1.5, 7.0, np.nan, 2.0, 8.0])
    np.testing.assert_array_equal(s.observe(r), np.float32([1.5, 5.0, 5.0]))  # NaN, 8 -> 5
    r2 = np.array([0.0, -np.inf, 0.0, np.inf, 0.0, -1.0])
    np.testing.assert_array_equal(s.observe(r2), np.float32([0.0, 5.0, 0.0]))  # -inf, -1 -> 0
    # seven ranges (a Hokuyo's extra first beam): dropped, then the same selection
    out = s.observe(np.vstack([np.r_[99.0, r], np.r_[99.0, r2]]))
    assert out.shape == (2, 3) and out.dtype == np.float32
    np.testing.assert_array_equal(out, [[1.5, 5.0, 5.0], [0.0, 5.0, 0.0]])
    with pytest.raises(ScanError, match="5 ranges; expected 6 or 7"):
        s.observe(np.ones(5))


@pytest.mark.parametrize("spec", [ObservationSpec(), STRIDE20,
                                  ObservationSpec(num_beams=1081, step=3, offset=2, dim=50,
                                                  max_range=12.5, fov=4.0)])
def test_spec_round_trips_through_json(spec):
    text = json.dumps(spec.to_json())
    back = ObservationSpec.from_json(json.loads(text))
    assert back == spec and back.to_json() == spec.to_json()
    assert np.array_equal(back.indices(), spec.indices())


@pytest.mark.parametrize("change, field", [
    ({"step": None}, "missing field 'step'"),
    ({"stride": 20}, "unknown field 'stride'"),
    ({"kind": "camera"}, "kind must be"),
    ({"step": "10"}, "step must be an integer"),
    ({"step": 0}, "step must be >= 1"),
    ({"offset": 1080}, "offset must be in"),
    ({"dim": 200}, "dim 200"),
    ({"max_range": -1.0}, "max_range must be"),
    ({"max_range": "30"}, "max_range must be a finite number"),
    ({"num_beams": 2.5}, "num_beams must be an integer"),
    ({"fov": 9.0}, "fov must be"),
])
def test_malformed_spec_names_the_field(change, field):
    d = ObservationSpec().to_json()
    for k, v in change.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    with pytest.raises(ObservationSpecError, match=field) as e:
        ObservationSpec.from_json(d, where="pol/policy.json: observation")
    assert str(e.value).startswith("pol/policy.json: observation: ")


def test_card_without_a_layout_gets_the_old_rule_with_a_warning():
    with pytest.warns(ObservationSpecWarning, match="no observation layout recorded"):
        assert ObservationSpec.from_card({"dim": 54}, 54) == GUESS20  # 1080 // 54 = 20
    with pytest.warns(ObservationSpecWarning):
        assert ObservationSpec.from_card(None, 108) == ObservationSpec()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a recorded layout: no warning
        assert ObservationSpec.from_card(STRIDE20.to_json(), 54) == STRIDE20
    with pytest.raises(ObservationSpecError, match="dim 54 != the policy's obs_dim 108"):
        ObservationSpec.from_card(STRIDE20.to_json(), 108)


def test_footprint_and_cbf_constants_are_defined_once():
    from megadagger.experts.lane_switcher import LaneSwitcher
    from megadagger.io.bags import scan_safety
    from megadagger.scenarios import CBFParams as ScenarioCBF
    from megadagger.scenarios import ScenarioParams
    from megadagger.sim.lidar import CAR_LENGTH as LIDAR_LENGTH
    from megadagger.sim.vehicle import VehicleParams

    assert ScenarioCBF is CBFParams and ScenarioParams().cbf == CBFParams()
    assert (VehicleParams().length, VehicleParams().width) == (CAR_LENGTH, CAR_WIDTH)
    assert LIDAR_LENGTH == CAR_LENGTH and ScenarioParams().overtake_margin == CAR_LENGTH
    import inspect

    sig = inspect.signature(LaneSwitcher).parameters
    assert (sig["car_length"].default, sig["car_width"].default) == (CAR_LENGTH, CAR_WIDTH)
    # the bag's scan score uses the walls' alpha and gamma: h = d^2 - a^2, sigma = h' - (1-g) h
    p = CBFParams()
    r = np.array([[2.0, 3.0], [1.0, 5.0]])
    h = np.array([4.0, 1.0]) - p.alpha_wall ** 2
    np.testing.assert_allclose(scan_safety(r), [h[1] - (1 - p.gamma) * h[0], p.gamma * h[1]])


# ------------------------------------------------------------------------------- stride 20
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A policy trained (2 rollouts, a few updates) on the racing task with every 20th beam from
    beam 5 (a layout the old ``1080 // dim`` rule cannot guess)."""
    from megadagger.il import METHODS, run_training
    from megadagger.scenarios import ScenarioParams
    from megadagger.scenarios.task import RacingTask
    from megadagger.tracks import load_track

    track = load_track("twin-straights")
    task = RacingTask(track, params=ScenarioParams(observation=STRIDE20), expert_seeds=(5392,))
    assert task.obs_dim == 54
    cfg = METHODS["mega-dagger"].with_(updates_per_round=3, hidden=(16,), max_steps=60)
    res = run_training(task, cfg, num_rollouts=2, seed=0)
    d = tmp_path_factory.mktemp("stride20") / "policy"
    res.policy.save(d)
    return track, d, res.policy


@pytest.fixture(scope="module")
def sim_scans():
    """The simulator's own stride-20 observations and its full 1080-beam scans of the same
    states (noise off, same commands), (T, 54) and (T, 1080)."""
    from megadagger.scenarios import OvertakingScenario, ScenarioParams
    from megadagger.tracks import load_track

    track = load_track("twin-straights")
    out = []
    for spec in (STRIDE20, ObservationSpec(step=1)):
        sc = OvertakingScenario(track, 1, ScenarioParams(observation=spec, noise_std=0.0))
        obs = [sc.reset(np.array([7]))[0]]
        for k in range(25):
            obs.append(sc.step(np.array([[0.08 * np.sin(k / 4), 2.5]])).obs[0])
        out.append(np.stack(obs))
    assert out[1].shape == (26, 1080) and out[1].max() <= 30.0
    return out[0], out[1]


def test_training_records_the_spec_in_the_policy_card(trained):
    _, d, policy = trained
    card = json.loads((d / "policy.json").read_text())
    assert card["observation"] == STRIDE20.to_json() and card["obs_dim"] == 54
    assert ObservationSpec.from_card(card["observation"], card["obs_dim"]) == STRIDE20


def test_sim_observation_is_the_spec_applied_to_the_full_scan(sim_scans):
    obs20, full = sim_scans
    assert np.array_equal(STRIDE20.observe(full), obs20.astype(np.float32))


def test_evaluation_runs_the_policy_on_its_own_layout(trained):
    from megadagger.cli.evaluate import PolicySpec, make_controller, scenario_params_for
    from megadagger.scenarios import PolicyController, ScenarioParams, evaluate

    track, d, _ = trained
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the card has the layout: nothing guessed
        ctl = make_controller(PolicySpec("policy", path=d), track)
    assert ctl.obs_spec == STRIDE20 and scenario_params_for(ctl).observation == STRIDE20
    seen = []
    inner = ctl.policy.predict
    ctl.policy.predict = lambda x: (seen.append(np.array(x)), inner(x))[1]
    res = evaluate(ctl, track, n=2, seed=0, params=scenario_params_for(ctl))
    assert res.n == 2 and seen[0].shape == (2, 54)
    # the scenario's default layout is refused, naming both layouts
    with pytest.raises(ValueError, match="trained on observation .*'step': 20"):
        evaluate(PolicyController(ctl.policy), track, n=2, seed=0, params=ScenarioParams())
    r = CliRunner().invoke(_app(), ["evaluate", "--policy", str(d), "--track", "twin-straights",
                                    "--rollouts", "2", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["n"] == 2


def test_drive_pipeline_uses_the_card(trained, sim_scans):
    from megadagger.deploy.drive import (
        NativePolicy,
        drive_config_for,
        scan_to_command,
        shape_command,
    )

    _, d, policy = trained
    obs20, full = sim_scans
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        native = NativePolicy.load(d)
    assert native.spec == STRIDE20
    cfg = drive_config_for(native)  # what the ROS node builds from its parameters
    assert cfg.accepted_beams == (1080, 1081) and cfg.expected_angle_min == -2.35
    inc = 4.7 / 1079
    for t in (0, 12, 25):
        want = shape_command(policy.predict(obs20[t]), cfg)
        assert scan_to_command(full[t], -2.35, 2.35, inc, native, cfg) == want
        # a real Hokuyo's 1081 beams: the extra first beam is dropped
        hokuyo = np.r_[0.123, full[t]]
        assert scan_to_command(hokuyo, -2.35 - inc, 2.35, inc, native, cfg) == want


@pytest.mark.skipif(importlib.util.find_spec("onnxruntime") is None
                    or importlib.util.find_spec("onnx") is None,
                    reason="onnx / onnxruntime not installed")
def test_onnx_export_uses_the_card(trained, sim_scans, tmp_path):
    from megadagger.deploy.drive import OnnxPolicy
    from megadagger.deploy.onnx_export import export_onnx

    _, _, policy = trained
    obs20, full = sim_scans
    res = export_onnx(policy, tmp_path / "p.onnx")
    assert res.card["input"]["observation"] == STRIDE20.to_json()
    onnx_fn = OnnxPolicy(res.onnx_path)
    assert onnx_fn.spec == STRIDE20  # read back from the graph's metadata
    got = np.stack([onnx_fn(full[t]) for t in range(len(full))])
    np.testing.assert_allclose(got, policy.predict(obs20), atol=1e-5)


def test_bag_import_uses_the_card(trained, sim_scans, tmp_path):
    pytest.importorskip("rosbags")
    from megadagger.deploy.drive import spec_from_policy
    from megadagger.il import Dataset
    from megadagger.io.bags import load_bag, write_rollout_mcap

    _, d, policy = trained
    obs20, full = sim_scans
    t = np.arange(len(full)) * 0.01
    drive = np.column_stack([np.zeros(len(t)), np.full(len(t), 2.5)])
    odom = np.column_stack([t, np.zeros(len(t)), np.zeros(len(t))])
    bag = write_rollout_mcap(tmp_path / "bag", t, full, drive, odom)
    data = load_bag(bag, spec=spec_from_policy(policy))
    assert np.array_equal(data.obs, obs20.astype(np.float32))
    out = tmp_path / "ds.parquet"
    r = CliRunner().invoke(_app(), ["import-bag", str(bag), "--expert", "car", "--out", str(out),
                                    "--policy", str(d)])
    assert r.exit_code == 0, r.output
    ds = Dataset.load(out)
    assert np.array_equal(ds.column("obs"), obs20.astype(np.float32))
    assert ds.rollouts[-1]["observation"] == STRIDE20.to_json()
    # training on the import writes its layout into the new policy's card, and --track
    # evaluates the novice with that layout
    run = tmp_path / "run"
    r = CliRunner().invoke(_app(), ["train", "--dataset", str(out), "--method", "bc", "--out",
                                    str(run), "--updates-per-round", "2", "--track",
                                    "twin-straights", "--eval-episodes", "2"])
    assert r.exit_code == 0, r.output
    assert json.loads((run / "policy" / "policy.json").read_text())["observation"] == \
        STRIDE20.to_json()
    assert json.loads((run / "evaluation.json").read_text())["n"] == 2
    # appending the same bag under the default layout is refused (54 vs 108 values)
    r = CliRunner().invoke(_app(), ["import-bag", str(bag), "--expert", "car", "--out", str(out),
                                    "--append"])
    assert r.exit_code == 1 and "bag gives (108, 2)" in r.output


def test_malformed_spec_in_a_card_is_an_error_naming_the_field(trained, tmp_path):
    import shutil

    from megadagger.deploy.drive import NativePolicy

    _, d, _ = trained
    bad = tmp_path / "bad"
    shutil.copytree(d, bad)
    card = json.loads((bad / "policy.json").read_text())
    card["observation"]["step"] = "twenty"
    (bad / "policy.json").write_text(json.dumps(card))
    with pytest.raises(ObservationSpecError, match=r"bad: observation: step must be an integer"):
        NativePolicy.load(bad)
    for args in (["export", str(bad), "--out", str(tmp_path / "x.onnx"), "--no-check"],
                 ["evaluate", "--policy", str(bad), "--rollouts", "1"]):
        r = CliRunner().invoke(_app(), args)
        assert r.exit_code == 1, (args, r.output)
        assert "step must be an integer" in r.output and "Traceback" not in r.output


def test_old_card_deploys_with_the_old_rule_and_a_warning(trained, tmp_path):
    import shutil

    from megadagger.deploy.drive import NativePolicy

    _, d, _ = trained
    old = tmp_path / "old"
    shutil.copytree(d, old)
    card = json.loads((old / "policy.json").read_text())
    card["observation"] = {"dim": 54}  # what cards held before training wrote the layout
    (old / "policy.json").write_text(json.dumps(card))
    with pytest.warns(ObservationSpecWarning, match="old: observation: no observation layout"):
        assert NativePolicy.load(old).spec == GUESS20  # not what it was trained on


def _app():
    from megadagger.cli.main import app

    return app


def test_policy_card_kwargs_is_generic_and_checked():
    from megadagger.il.interfaces import policy_card_kwargs
    from megadagger.il.toy import CorridorTask

    assert policy_card_kwargs(CorridorTask()) == {}  # a task without policy_metadata()

    class Task:
        def __init__(self, meta):
            self.meta = meta

        def policy_metadata(self):
            return self.meta

    assert policy_card_kwargs(Task({"observation": {"kind": "x"}, "action": {"dim": 2}})) == \
        {"obs_spec": {"kind": "x"}, "action_spec": {"dim": 2}}
    with pytest.raises(ValueError, match="unknown entry 'obs'"):
        policy_card_kwargs(Task({"obs": {}}))
    with pytest.raises(ValueError, match=r"\['observation'\] must be a dict"):
        policy_card_kwargs(Task({"observation": [1]}))


def test_the_simulator_traces_to_the_specs_max_range():
    from megadagger.scenarios import OvertakingScenario, ScenarioParams
    from megadagger.tracks import load_track

    track = load_track("twin-straights")
    far = []
    for max_range in (30.0, 5.0):
        spec = ObservationSpec(max_range=max_range)
        sc = OvertakingScenario(track, 1, ScenarioParams(observation=spec, noise_std=0.0))
        obs = [sc.reset(np.array([7]))[0]]
        for _ in range(10):
            obs.append(sc.step(np.array([[0.0, 2.0]])).obs[0])
        far.append(float(np.max(obs)))
    # the straights see further than 5 m; with max_range 5 no beam reports more than that
    assert far[0] > 6.0 and far[1] <= 5.0 + 1e-6


# ------------------------------------------------------------------------------- one reader
class _CardOnly:
    """A policy as the readers see it: ``card()`` and ``obs_dim`` (no weights needed)."""

    def __init__(self, observation, obs_dim: int) -> None:
        self.obs_dim = obs_dim
        self._obs = observation

    def card(self):
        return {"obs_dim": self.obs_dim, "observation": self._obs}

    def predict(self, obs):  # pragma: no cover - not driven here
        return np.zeros((len(obs), 2), np.float32)


def test_every_reader_of_an_old_card_applies_the_one_rule():
    from megadagger.deploy.drive import spec_from_policy
    from megadagger.scenarios import PolicyController

    old = _CardOnly({"dim": 54}, 54)  # 1080 // 54 = 20: beams 0, 20, ..., 1060
    readers = {
        "for_policy": lambda: ObservationSpec.for_policy(old),
        "for_policy(card)": lambda: ObservationSpec.for_policy(old.card()),
        "deploy": lambda: spec_from_policy(old),
        "evaluation": lambda: PolicyController(old).obs_spec,
    }
    for name, read in readers.items():
        with pytest.warns(ObservationSpecWarning, match="step = 1080 // 54 = 20"):
            assert read() == GUESS20, name
    new = _CardOnly(STRIDE20.to_json(), 54)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for read in (lambda: ObservationSpec.for_policy(new), lambda: spec_from_policy(new),
                     lambda: PolicyController(new).obs_spec):
            assert read() == STRIDE20
    with pytest.raises(ObservationSpecError, match="x: observation: dim 54 != the policy's obs_dim 108"):
        ObservationSpec.for_policy(_CardOnly(STRIDE20.to_json(), 108), where="x: observation")
    with pytest.raises(ObservationSpecError, match="has no policy card"):
        ObservationSpec.for_policy(object())
    assert PolicyController(lambda o: o).obs_spec is None  # no card: the layout is unknown


def test_a_recordings_layout_is_read_by_the_same_rule():
    from types import SimpleNamespace as NS

    rec = NS(obs_dim=54, rollouts=[{"rollout_id": 0, "observation": STRIDE20.to_json()},
                                   {"rollout_id": 1}])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert ObservationSpec.for_dataset(rec, where="d.parquet") == STRIDE20
    with pytest.warns(ObservationSpecWarning, match="d.parquet: observation: no observation"):
        assert ObservationSpec.for_dataset(NS(obs_dim=54, rollouts=[{}]),
                                           where="d.parquet") == GUESS20
    mixed = NS(obs_dim=54, rollouts=[{"observation": STRIDE20.to_json()},
                                     {"observation": GUESS20.to_json()}])
    with pytest.raises(ObservationSpecError, match="d.parquet: the rollouts were recorded with "
                       "different observation layouts"):
        ObservationSpec.for_dataset(mixed, where="d.parquet")
    with pytest.raises(ObservationSpecError, match="but the samples have 108 values"):
        ObservationSpec.for_dataset(NS(obs_dim=108, rollouts=rec.rollouts), where="d.parquet")
    bad = NS(obs_dim=54, rollouts=[{"rollout_id": 3, "observation": {**STRIDE20.to_json(),
                                                                     "step": "x"}}])
    with pytest.raises(ObservationSpecError, match="d.parquet: rollout 3 observation: step"):
        ObservationSpec.for_dataset(bad, where="d.parquet")


def test_dropped_beams_and_raw_slice_by_hand():
    d = ObservationSpec()
    assert (d.dropped_beams(1080), d.dropped_beams(1081)) == (0, 1)
    with pytest.raises(ScanError, match="scan has 1079 ranges; expected 1080 or 1081"):
        d.dropped_beams(1079)
    assert d.raw_slice(1080) == slice(0, 1071, 10)  # beams 0, 10, ..., 1070
    assert d.raw_slice(1081) == slice(1, 1072, 10)  # the Hokuyo's first range dropped
    assert STRIDE20.raw_slice(1081) == slice(6, 1067, 20)  # 1 + 5, ..., 1 + 1065
    raw = np.arange(1081, dtype=np.float32) / 100.0  # all within 30 m: no clipping
    for spec in (d, STRIDE20):
        for n in spec.input_lengths():
            np.testing.assert_array_equal(raw[:n][spec.raw_slice(n)], spec.observe(raw[:n]))
    assert d.describe() == "108 values: every 10th beam of 1080 from beam 0, clipped to 30 m"


def _beam_constants(path) -> list[str]:
    """Where a Python file writes the scan's beam count (1080, 1081) or the authors' stride of
    10 (as a slice step ``[::10]`` or a ``step=`` / ``beam_stride=`` value) as a number."""
    import ast

    hits = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Constant) and type(node.value) is int and node.value in (1080, 1081):
            hits.append(f"{path}:{node.lineno}: {node.value}")
        elif isinstance(node, ast.Slice) and isinstance(node.step, ast.Constant) \
                and node.step.value == 10:
            hits.append(f"{path}:{node.lineno}: [::10]")
        elif isinstance(node, ast.keyword | ast.AnnAssign):
            name = node.arg if isinstance(node, ast.keyword) else getattr(node.target, "id", "")
            if name in ("step", "beam_stride") and isinstance(node.value, ast.Constant) \
                    and node.value.value == 10:
                hits.append(f"{path}:{node.lineno}: {name}=10")
    return hits


def test_the_beam_count_and_stride_are_written_as_numbers_only_in_car_py():
    """The layout is defined once: a numeric literal 1080/1081, a ``[::10]`` slice or a stride
    ``step``/``beam_stride`` of 10 appears in no module of ``src/`` but ``car.py``. Comments,
    docstrings and message texts may mention the numbers (they are not the definition)."""
    from pathlib import Path

    import megadagger

    root = Path(megadagger.__file__).parent
    hits = {p.relative_to(root).as_posix(): _beam_constants(p) for p in sorted(root.rglob("*.py"))}
    assert [h for p, hs in hits.items() if p != "car.py" for h in hs] == []
    assert len(hits["car.py"]) == 2  # LIDAR_NUM_BEAMS = 1080 and ObservationSpec.step = 10
