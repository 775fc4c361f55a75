"""The command line on bad input: every case exits non-zero with a message naming the option, file
or field, prints no traceback, and (for impossible arguments) writes nothing.

Classes: (1) non-finite values fail checks, (2) impossible arguments are refused before any file is
written, (3) user mistakes print one or two lines (rich markup does not eat ``[...]``), (5) inputs
of the wrong kind say what was found and what was expected.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from megadagger.cli.main import app
from megadagger.il.policy import MLPPolicy
from megadagger.tracks import DEFAULT_TRACK, export_track, load_track

runner = CliRunner()


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """The bad inputs, written once."""
    d = tmp_path_factory.mktemp("bad")
    torch.manual_seed(0)
    good = MLPPolicy(hidden=(16,))
    good.save(d / "good_policy")
    nan = MLPPolicy(hidden=(16,))
    with torch.no_grad():
        nan.layers[0].weight[0, 0] = float("nan")
    nan.save(d / "nan_policy")
    huge = MLPPolicy(hidden=(16,))  # finite weights whose outputs overflow float32 to inf
    with torch.no_grad():
        for layer in huge.layers:
            layer.weight.fill_(1e20)
    huge.save(d / "huge_policy")
    from megadagger.deploy.onnx_export import export_onnx

    export_onnx(good, d / "good.onnx")
    trunc = d / "truncated_policy"
    good.save(trunc)
    w = trunc / "policy.safetensors"
    w.write_bytes(w.read_bytes()[:50])

    track = load_track(DEFAULT_TRACK)
    origin = export_track(track, d / "bad_origin")
    y = next(origin.glob("*_map.yaml"))
    meta = yaml.safe_load(y.read_text())
    meta["origin"] = [1.0]
    y.write_text(yaml.safe_dump(meta))
    garbled = export_track(track, d / "bad_yaml")
    next(garbled.glob("*_map.yaml")).write_text("image: x.png\nresolution: 0.05\norigin: [0, 0\n  a: : b\n")

    (d / "a_file").write_text("not a directory\n")
    (d / "bad_proto.yaml").write_text("name: x\nkind: [unterminated\n")
    (d / "garbage.parquet").write_bytes(b"PAR1 this is not really parquet")
    bag = d / "corrupt_bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unterminated\n")
    (bag / "corrupt_bag_0.mcap").write_bytes(b"\x89MCAP0\r\n garbage")
    import json
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(Path(__file__).parent / "data" / "dataset_v1.parquet")
    obs = table.column("obs").combine_chunks()

    def with_obs(values: np.ndarray, name: str) -> None:
        col = pa.FixedSizeListArray.from_arrays(pa.array(values), obs.type.list_size)
        pq.write_table(table.set_column(table.column_names.index("obs"), "obs", col), d / name)

    flat = obs.values.to_numpy(zero_copy_only=False)
    with_obs(flat.astype(np.int32), "int_obs.parquet")  # a recording of another writer: not cast
    with_obs(flat.astype(np.float64), "f64_obs.parquet")
    meta = dict(table.schema.metadata)
    meta[b"megadagger.obs_dim"] = b"7"  # 4 values a row, the metadata says 7
    pq.write_table(table.replace_schema_metadata(meta), d / "dim_mismatch.parquet")
    safety = table.column("safety").to_numpy().copy()
    safety[2] = np.nan  # a score that conflict resolution compares
    pq.write_table(table.set_column(table.column_names.index("safety"), "safety",
                                    pa.array(safety)), d / "nan_safety.parquet")
    list_card = d / "list_card_policy"
    shutil.copytree(d / "good_policy", list_card)
    (list_card / "policy.json").write_text("[16, 2]\n")
    wide = d / "wide_card_policy"  # the card says 32 hidden units, the weights have 16
    shutil.copytree(d / "good_policy", wide)
    card = json.loads((wide / "policy.json").read_text())
    card["hidden"] = [32]
    (wide / "policy.json").write_text(json.dumps(card))
    (d / "not_results").mkdir()
    (d / "not_results" / "units").mkdir()
    base = yaml.safe_load((Path(__file__).parents[1] / "src/megadagger/experiments/protocols/"
                           "collision-map.yaml").read_text())
    base["profiles"]["tiny"]["evaluation.rollouts"] = 0
    (d / "eval0_proto.yaml").write_text(yaml.safe_dump(base))
    return {"dir": d, "good_policy": d / "good_policy", "nan_policy": d / "nan_policy",
            "list_card": list_card, "wide_card": wide, "not_results": d / "not_results",
            "eval0_proto": d / "eval0_proto.yaml",
            "huge_policy": d / "huge_policy",
            "onnx": d / "good.onnx", "truncated_policy": trunc, "bad_origin": origin,
            "bad_yaml": garbled, "file": d / "a_file", "garbage": d / "garbage.parquet",
            "bag": bag, "bad_proto": d / "bad_proto.yaml"}


# (args with {placeholders}, exit code, fragments the output must contain)
TRAIN = ["train", "--track", "twin-straights", "--experts", "2", "--rollouts", "1"]
CASES = [
    # 1. non-finite values
    (["export", "{nan_policy}", "--out", "{new}/p.onnx"], 1, ["nan_policy", "non-finite", "layers.0.weight"]),
    (["evaluate", "-p", "{nan_policy}", "-n", "1"], 1, ["nan_policy", "non-finite commands"]),
    (["export", "{huge_policy}", "--out", "{dir}/huge.onnx"], 1,
     ["parity check failed", "huge.onnx", "non-finite outputs"]),
    (["evaluate", "-p", "{huge_policy}", "-n", "1"], 1, ["huge_policy", "non-finite commands"]),
    ([*TRAIN, "--out", "{new}", "--p-undesired", "nan"], 2, ["--p-undesired"]),
    (["render", "-p", "expert", "--seconds", "inf", "-o", "{new}/r.gif"], 2, ["--seconds", "finite"]),
    (["import-bag", "{bag}", "--expert", "a", "--out", "{new}/d.parquet", "--max-lag", "nan"], 2,
     ["--max-lag"]),
    # 2. impossible arguments, refused before anything is written
    ([*TRAIN, "--out", "{new}", "--seed", "-1"], 2, ["--seed"]),
    ([*TRAIN, "--out", "{new}", "--checkpoint-every", "0"], 2, ["--checkpoint-every"]),
    ([*TRAIN, "--out", "{new}", "--updates-per-round", "0"], 2, ["--updates-per-round"]),
    (["train", "--out", "{new}", "--rollouts", "0"], 2, ["--rollouts"]),
    (["train", "--out", "{new}", "--experts", "0"], 2, ["--experts"]),
    ([*TRAIN, "--out", "{new}", "--device", "tpu9"], 2, ["--device", "tpu9"]),
    ([*TRAIN, "--out", "{new}", "--device", "cuda:7"], 2, ["--device", "cuda:7"]),
    ([*TRAIN, "--out", "{new}", "--expert-seeds", "1,-2"], 2, ["--expert-seeds", ">= 0"]),
    ([*TRAIN, "--out", "{file}"], 2, ["--out", "a_file", "existing file"]),
    ([*TRAIN, "--out", "{file}/run"], 2, ["--out", "a_file", "cannot be created"]),
    (["evaluate", "--seed", "-3", "-n", "1"], 2, ["--seed"]),
    (["evaluate", "-n", "0"], 2, ["--rollouts"]),
    (["evaluate", "-n", "1", "--device", "foo"], 2, ["--device", "foo"]),
    (["evaluate", "-n", "1", "--plot", "{dir}"], 2, ["--plot", "existing directory"]),
    # (-e no-such: a reproduce that got past the check would stop at once, not run for minutes)
    (["reproduce", "-e", "no-such", "--workers", "-2", "--out", "{new}"], 2, ["--workers"]),
    (["reproduce", "-e", "no-such", "--workers", "0", "--out", "{new}"], 2, ["--workers"]),
    (["reproduce", "-e", "no-such", "--out", "{file}"], 2, ["--out", "existing file"]),
    (["export-bag", "{new}", "--steps", "0"], 2, ["--steps"]),
    (["export-bag", "{new}", "--seed", "-1"], 2, ["--seed"]),
    (["export-bag", "{new}", "--storage", "zip"], 2, ["--storage", "zip"]),
    (["tracks", "generate", "--seed", "-1", "--out", "{new}"], 2, ["--seed"]),
    (["tracks", "generate", "--length", "nan", "--out", "{new}"], 2, ["--length"]),
    (["tracks", "generate", "--out", "{file}"], 2, ["--out", "existing file"]),
    (["render", "--fps", "0", "-o", "{new}/r.gif"], 2, ["--fps"]),
    (["export", "{good_policy}", "--out", "{dir}"], 2, ["--out", "existing directory"]),
    # output paths and seeds checked before a person drives a single episode, or any data is read
    (["drive", "--input", "virtual:0.1", "--out", "{file}/d.parquet"], 2, ["--out", "a_file", "is a file"]),
    (["drive", "--input", "virtual:0.1", "--out", "{dir}"], 2, ["--out", "existing directory"]),
    (["drive", "--input", "virtual:0.1", "--out", "{new}/d.parquet", "--seed", "-1"], 2, ["--seed"]),
    (["drive", "--input", "virtual:0.1", "--out", "{new}/d.parquet", "--rounds-dir", "{file}"], 2,
     ["--rounds-dir", "existing file"]),
    (["export-dataset", "{garbage}", "--out", "{file}"], 2, ["--out", "existing file"]),
    (["import-dataset", "{dir}", "--dataset-id", "x/y-v0", "--out", "{dir}"], 2, ["--out", "existing directory"]),
    (["import-dataset", "{dir}", "--dataset-id", "x/y-v0", "--out", "{file}/d.parquet"], 2, ["--out", "is a file"]),
    # 3. user mistakes: one line, markup does not eat [...]
    (["evaluate", "-t", "{bad_origin}", "-n", "1"], 1, ["must be a list [x, y, yaw], got [1.0]", "origin"]),
    ([*TRAIN, "--out", "{new}", "--expert-seeds", "[1,2]"], 2, ["--expert-seeds", "'[1,2]'"]),
    (["evaluate", "-p", "{truncated_policy}", "-n", "1"], 1, ["truncated_policy", "safetensors"]),
    (["import-bag", "{bag}", "--expert", "a", "--out", "{garbage}", "--append"], 1,
     ["garbage.parquet", "Parquet"]),
    (["import-bag", "{bag}", "--expert", "a", "--out", "{new}/d.parquet"], 1, ["corrupt_bag"]),
    (["export", "{truncated_policy}", "--out", "{new}/p.onnx"], 1, ["truncated_policy", "safetensors"]),
    (["reproduce", "-e", "{bad_proto}", "--out", "{new}"], 2, ["bad_proto.yaml", "does not parse as YAML (line 3"]),
    (["report", "{new}"], 2, ["does not exist"]),
    # 5. inputs of the wrong kind
    (["evaluate", "-p", "{onnx}", "-n", "1"], 1, ["good.onnx", "ONNX model", "expected a policy directory"]),
    (["export", "{onnx}", "--out", "{new}/p.onnx"], 1, ["good.onnx", "ONNX model", "expected a policy directory"]),
    (["evaluate", "-p", "{garbage}", "-n", "1"], 1, ["garbage.parquet", "Parquet", "expected a policy directory"]),
    (["evaluate", "-t", "{bad_yaml}", "-n", "1"], 1, ["bad_yaml", "does not parse as YAML", "line 4"]),
    (["evaluate", "-t", "{good_policy}", "-n", "1"], 1, ["good_policy", "no map YAML"]),
    # probe of 2026-12-24 (docs/reliability.md); image sizes: cli.common.check_dpi / check_image_size
    (["tracks", "show", "twin-straights", "--dpi", "5000", "-o", "{new}/t.png"], 2, ["--dpi", "10..1200"]),
    (["tracks", "show", "twin-straights", "--dpi", "1000", "-o", "{new}/t.png"], 2,
     ["--dpi", "10000 x 6608 pixels", "50 MP", "at most 869 dpi"]),
    (["render", "--dpi", "1201", "-o", "{new}/r.gif"], 2, ["--dpi", "10..1200"]),
    (["render", "--dpi", "5", "-o", "{new}/r.gif"], 2, ["--dpi", "10..1200"]),
    (["render", "--dpi", "1200", "--window", "0", "-o", "{new}/r.gif"], 2,
     ["--dpi", "36 frames of 7200 x 4096 pixels", "gigapixel"]),
    (["render", "--hold", "1e12", "-o", "{new}/r.gif"], 2, ["--hold"]),
    (["render", "--fps", "100000", "-o", "{new}/r.gif"], 2, ["--fps"]),
    # options: output paths, counts
    (["evaluate", "-n", "1", "--plot", "{file}/x.png"], 2, ["--plot", "a_file is a file"]),
    (["tracks", "show", "twin-straights", "-o", "{dir}"], 2, ["--out", "existing directory"]),
    (["export-bag", "{file}"], 2, ["a_file is an existing file"]),
    (["drive", "--input", "virtual:0.1", "--episodes", "0", "--out", "{new}/d.parquet"], 2, ["--episodes"]),
    (["drive", "--input", "virtual:nan", "--out", "{new}/d.parquet"], 1, ["virtual:nan", "P(U) must be in [0, 1]"]),
    (["tracks", "generate", "--width", "-1", "--out", "{new}"], 1, ["width must be in [1, 10] m"]),
    # OS errors: a folder that refuses even the superuser is refused while parsing
    ([*TRAIN, "--out", "/proc/megadagger-run"], 2, ["--out", "/proc", "no permission to write"]),
    (["evaluate", "-n", "1", "--plot", "/proc/x.png"], 2, ["--plot", "no permission to write in /proc"]),
    (["prune", "{not_results}"], 2, ["not_results", "not a results directory", "manifest.json"]),
    # data content: recordings of another type or shape, never cast (il.dataset._check_column_types)
    (["train", "--dataset", "{dir}/int_obs.parquet", "--method", "hg-dagger", "--out", "{new}"], 1,
     ["int_obs.parquet", "column 'obs' holds int32 x 4, expected float32 x 4"]),
    (["train", "--dataset", "{dir}/f64_obs.parquet", "--method", "hg-dagger", "--out", "{new}"], 1,
     ["f64_obs.parquet", "column 'obs' holds float64 x 4, expected float32 x 4"]),
    (["train", "--dataset", "{dir}/dim_mismatch.parquet", "--method", "hg-dagger", "--out", "{new}"], 1,
     ["dim_mismatch.parquet", "float32 x 4, expected float32 x 7"]),
    (["train", "--dataset", "{dir}/nan_safety.parquet", "--method", "hg-dagger", "--out", "{new}"], 1,
     ["nan_safety.parquet", "column 'safety' holds a non-finite value (nan) at row 2"]),
    (["export-dataset", "{dir}/int_obs.parquet", "--out", "{new}"], 1, ["int_obs.parquet", "int32 x 4"]),
    (["drive", "--input", "virtual:0.1", "--out", "{dir}/f64_obs.parquet", "--append"], 1,
     ["f64_obs.parquet", "float64 x 4"]),
    (["import-bag", "{bag}", "--expert", "a", "--out", "{dir}/nan_safety.parquet", "--append"], 1,
     ["nan_safety.parquet", "'safety'"]),
    # data content: policy cards (il.policy.MLPPolicy.load, load_checked_weights)
    (["evaluate", "-n", "1", "-p", "{list_card}"], 1, ["list_card_policy", "must be a JSON object, got a list"]),
    (["drive", "--input", "virtual:0.1", "--policy", "{list_card}", "--out", "{new}/d.parquet"], 1,
     ["--policy", "must be a JSON object"]),
    (["export", "{list_card}", "--out", "{new}/p.onnx"], 1, ["list_card_policy", "JSON object"]),
    (["import-bag", "{bag}", "--expert", "a", "--policy", "{list_card}", "--out", "{new}/d.parquet"], 1,
     ["JSON object"]),
    (["evaluate", "-n", "1", "-p", "{wide_card}"], 1,
     ["wide_card_policy", "tensor 'layers.0.bias' has shape [16], the card gives [32]"]),
    (["export", "{wide_card}", "--out", "{new}/p.onnx"], 1, ["tensor 'layers.0.bias' has shape [16]"]),
    # protocols: a profile's value is validated too
    (["reproduce", "-e", "{eval0_proto}", "--profile", "tiny", "--out", "{new}"], 2,
     ["eval0_proto.yaml", "evaluation.rollouts", "greater than or equal to 1"]),
]


def _fill(args: list[str], files: dict[str, Path], new: Path) -> list[str]:
    return [a.format(new=new, **files) for a in args]


@pytest.mark.parametrize(("args", "code", "needles"), CASES, ids=[" ".join(c[0]).replace("{", "").replace("}", "") for c in CASES])
def test_bad_input_is_one_clear_message(files, tmp_path, args, code, needles):
    if "cuda:7" in args and torch.cuda.device_count() > 7:
        pytest.skip("this machine has a cuda:7")
    new = tmp_path / "new"
    r = runner.invoke(app, _fill(args, files, new))
    flat = " ".join(r.output.replace("│", " ").split())
    assert r.exit_code == code, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output
    for needle in needles:
        assert needle in flat, f"{needle!r} not in: {r.output}"
    assert not new.exists(), f"{new} was created by a refused command"


def test_a_real_process_prints_one_line_and_no_traceback(files):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    r = subprocess.run([sys.executable, "-m", "megadagger.cli.main", "evaluate", "-t",
                        str(files["bad_origin"]), "-n", "1"], capture_output=True, text=True,
                       env=env, timeout=120)
    assert r.returncode == 1
    assert "Traceback" not in r.stderr + r.stdout
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("error: ") and "[x, y, yaw]" in err[0], r.stderr


def test_parity_with_nan_outputs_fails_in_the_library(files, tmp_path):
    """verify_onnx returns NaN (never 0) when an output is NaN, so ``not diff <= tol`` fails."""
    from megadagger.deploy.onnx_export import export_onnx, verify_onnx

    pol = MLPPolicy.load(files["nan_policy"])
    res = export_onnx(pol, tmp_path / "nan.onnx")
    diff = verify_onnx(res.onnx_path, pol)
    assert np.isnan(diff)
    assert not diff <= 1e-5
    # a sound policy still passes with a small finite difference
    good = MLPPolicy.load(files["good_policy"])
    ok = verify_onnx(export_onnx(good, tmp_path / "good.onnx").onnx_path, good)
    assert np.isfinite(ok) and ok <= 1e-5


def test_an_inf_policy_output_is_named_by_the_controller():
    from megadagger.scenarios.controllers import NonFiniteCommandError, PolicyController

    class Inf:
        def predict(self, obs):
            out = np.zeros((len(obs), 2))
            out[1, 1] = np.inf
            return out

    class Scenario:
        def observation(self):
            return np.zeros((3, 108), np.float32)

    with pytest.raises(NonFiniteCommandError, match=r"policy 'runs/x' .* 1 of 3 cars"):
        PolicyController(Inf(), name="runs/x")(Scenario())


def test_a_track_with_a_bad_raceline_loads_with_one_warning_line(tmp_path):
    """Class 5, the lenient side: the sound rest of the track is used; the warning is one line."""
    tr = load_track(DEFAULT_TRACK)
    d = export_track(tr, tmp_path / "rl")
    xy = tr.centerline.xy.copy()
    n = np.stack([-np.sin(tr.centerline.heading), np.cos(tr.centerline.heading)], axis=-1)
    xy[200:220] += 2.0 * n[200:220]
    rows = [f"0.0; {x}; {y}; 0.0; 0.0; 3.0; 0.0" for x, y in xy]
    (d / "traj_race_cl.csv").write_text("# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2\n"
                                        + "\n".join([*rows, rows[0]]) + "\n")
    r = runner.invoke(app, ["tracks", "show", str(d), "-o", str(tmp_path / "t.png")])
    assert r.exit_code == 0, r.output
    warn = [ln for ln in r.output.splitlines() if ln.startswith("warning: ")]
    assert len(warn) == 1 and "traj_race_cl.csv" in warn[0] and "raceline is ignored" in warn[0]
    assert (tmp_path / "t.png").is_file()


def test_report_comparisons_with_a_nan_rate_are_not_measured():
    """Python's max/min skip a NaN that is not first: the report's verdicts must not."""
    from megadagger.experiments.report import _holds, _verdict

    rates_worst, rates_other = [0.1, float("nan")], [0.5]
    naive = max(rates_worst) < min(rates_other)
    assert naive is True  # the trap: the NaN was silently dropped
    assert _holds(naive, *rates_worst, *rates_other) is None
    assert _verdict(_holds(naive, *rates_worst, *rates_other)) == "not measured"
    assert _holds(True, 0.1, 0.5) is True and _holds(False, 0.1, 0.5) is False
    assert _holds(float("nan") > 0, float("inf")) is None


def test_the_gate_hands_control_to_the_expert_on_a_non_finite_novice_action():
    from megadagger.il import ThresholdGate

    g = ThresholdGate((0.1, 1.0))
    expert = np.array([0.0, 2.0])
    assert not g.expert_in_control(None, np.array([0.05, 2.5]), expert, None)  # within: novice
    assert g.expert_in_control(None, np.array([0.2, 2.0]), expert, None)  # steering off: expert
    for bad in ([np.nan, 2.0], [0.0, np.inf], [np.nan, np.nan]):
        assert g.expert_in_control(None, np.array(bad), expert, None), bad


@pytest.mark.parametrize("column", ["obs", "action"])
def test_a_recording_with_non_finite_values_is_refused_naming_file_column_and_row(tmp_path, column):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from megadagger.il import Dataset, DatasetError

    src = Path(__file__).parent / "data" / "dataset_v1.parquet"
    table = pq.read_table(src)
    values = table.column(column).combine_chunks()  # fixed-size lists: one per row
    width = values.type.list_size
    flat = values.values.to_numpy(zero_copy_only=False).copy()
    flat[3 * width + 1] = np.nan  # row 3, second value
    bad_col = pa.FixedSizeListArray.from_arrays(pa.array(flat, type=values.type.value_type), width)
    bad = tmp_path / "nan.parquet"
    pq.write_table(table.set_column(table.column_names.index(column), column, bad_col), bad)
    with pytest.raises(DatasetError, match=rf"nan\.parquet: column '{column}' holds a non-finite value \(nan\) at row 3"):
        Dataset.load(bad)
    r = runner.invoke(app, ["train", "--dataset", str(bad), "--method", "hg-dagger", "--track", "twin-straights",
                            "--out", str(tmp_path / "run")])
    assert r.exit_code == 1 and "non-finite value" in r.output and not (tmp_path / "run" / "policy").exists()


def test_a_failed_export_removes_what_it_wrote(files, tmp_path):
    out = tmp_path / "huge.onnx"
    r = runner.invoke(app, ["export", str(files["huge_policy"]), "--out", str(out)])
    assert r.exit_code == 1 and "parity check failed" in r.output and "removed it" in r.output
    assert not out.exists() and not out.with_name(out.name + ".json").exists()


@pytest.mark.parametrize("field, value, match", [
    ("hidden", None, "policy card has no field 'hidden'"),
    ("hidden", [256, "x"], "policy card field 'hidden' must be a list of layer widths"),
    ("obs_dim", 0, "policy card field 'obs_dim' must be a whole number >= 1"),
])
def test_a_policy_card_with_a_missing_or_bad_field_names_it(files, tmp_path, field, value, match):
    import json
    import shutil

    from megadagger.il import MLPPolicy
    from megadagger.il.policy import PolicyLoadError

    d = tmp_path / "p"
    shutil.copytree(files["good_policy"], d)
    card = json.loads((d / "policy.json").read_text())
    if value is None:
        del card[field]
    else:
        card[field] = value
    (d / "policy.json").write_text(json.dumps(card))
    with pytest.raises(PolicyLoadError, match=re.escape(str(d / "policy.json")) + ": " + re.escape(match)):
        MLPPolicy.load(d)


def test_integer_weights_are_refused_not_cast(files, tmp_path):
    import shutil

    from safetensors.torch import load_file, save_file

    from megadagger.il import MLPPolicy
    from megadagger.il.policy import PolicyLoadError

    d = tmp_path / "p"
    shutil.copytree(files["good_policy"], d)
    state = load_file(str(d / "policy.safetensors"))
    state["layers.0.weight"] = state["layers.0.weight"].round().to(torch.int32)
    save_file(state, str(d / "policy.safetensors"))
    with pytest.raises(PolicyLoadError, match=r"tensor 'layers.0.weight' has dtype int32, expected float32"):
        MLPPolicy.load(d)


@pytest.mark.parametrize("error", [
    OSError(28, "No space left on device", "runs/x/checkpoints/policy.safetensors.tmp"),
    PermissionError(13, "Permission denied", "runs/x/config.json"),
])
def test_an_os_error_mid_run_is_one_line_naming_the_path(tmp_path, monkeypatch, error):
    import megadagger.il.policy as policy_mod

    def full_disk(*args, **kwargs):
        raise error

    monkeypatch.setattr(policy_mod, "save_file", full_disk)
    r = runner.invoke(app, [*TRAIN, "--out", str(tmp_path / "run")])
    assert r.exit_code == 1, r.output
    assert f"error: {error.filename}: {error.strerror}" in r.output and "Traceback" not in r.output


def test_a_safetensors_error_from_a_full_disk_is_one_line(tmp_path, monkeypatch):
    import megadagger.il.policy as policy_mod

    class SafetensorError(Exception):
        pass

    def full_disk(*args, **kwargs):
        raise SafetensorError("Error while serializing: IoError(Os { code: 28, kind: StorageFull, "
                              "message: \"No space left on device\" })")

    monkeypatch.setattr(policy_mod, "save_file", full_disk)
    r = runner.invoke(app, [*TRAIN, "--out", str(tmp_path / "run")])
    assert r.exit_code == 1 and "error: No space left on device (writing weights)" in r.output


# ------------------------------------------------ options a mode ignores (cli.common.warn_ignored)
# (args, the warnings expected, the option the test sets but must NOT be warned about). Each case
# then stops at a cheap error of its own (unknown method or track, corrupt bag), so no work runs.
IGNORED = [
    (["train", "--dataset", "{data}", "--method", "dagger", "--rollouts", "5", "--p-undesired", "0.1",
      "--experts", "2", "--schedule", "single", "--seed", "3", "--out", "{new}"],
     ["--rollouts", "--experts", "--p-undesired", "--schedule"], "with --dataset", "--seed"),
    (["train", "--dataset", "{data}", "--method", "dagger", "--eval-episodes", "5", "--out", "{new}"],
     ["--eval-episodes"], "with --dataset and no --track", None),
    (["train", "--method", "no-such", "--eval-episodes", "5", "--out", "{new}"],
     ["--eval-episodes"], "without --dataset", "--method"),
    (["evaluate", "-t", "no-such-track", "--device", "cpu"], ["--device"], "with an expert --policy", None),
    (["render", "-t", "no-such-track", "--device", "cpu", "-o", "{new}/r.gif"], ["--device"],
     "with an expert --policy", None),
    (["drive", "-t", "no-such-track", "--input", "virtual:0.1", "--eval-episodes", "2",
      "--updates-per-round", "3", "--rounds-dir", "{new}/rounds", "--out", "{new}/d.parquet"],
     ["--updates-per-round", "--eval-episodes", "--rounds-dir"], "without --method", None),
    (["drive", "-t", "no-such-track", "--input", "virtual:0.1", "--append", "--out", "{new}/d.parquet"],
     ["--append"], "does not exist", None),
    (["import-bag", "{bag}", "--expert", "a", "--append", "--out", "{new}/d.parquet"], ["--append"],
     "does not exist", None),
    (["reproduce", "-e", "no-such", "--resume", "--out", "{new}"], ["--resume"], "does not exist", None),
    (["reproduce", "-e", "no-such", "--ray-address", "10.0.0.1:6379", "--workers", "3", "--out", "{new}"],
     ["--workers"], "with --ray-address of a cluster", None),
]


@pytest.mark.parametrize(("args", "warned", "because", "not_warned"), IGNORED,
                         ids=[" ".join(c[0][:3]) + f" {c[1][0]}" for c in IGNORED])
def test_an_option_the_mode_ignores_is_named_in_a_warning(files, tmp_path, args, warned, because,
                                                          not_warned):
    new = tmp_path / "new"
    data = Path(__file__).parent / "data" / "dataset_v1.parquet"
    r = runner.invoke(app, [a.format(new=new, data=data, **files) for a in args])
    assert r.exit_code != 0 and "Traceback" not in r.output, r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("warning: ") and "has no effect" in ln]
    assert [ln.split()[1] for ln in lines] == warned, r.output
    assert all(because in ln for ln in lines), r.output
    if not_warned is not None:
        assert f"warning: {not_warned} " not in r.output


def test_options_left_at_their_defaults_are_not_warned_about(files):
    """The mode ignores --device and --eval-episodes here too, but the user did not set them."""
    for args in (["evaluate", "-t", "no-such-track"],
                 ["train", "--dataset", str(Path(__file__).parent / "data" / "dataset_v1.parquet"),
                  "--method", "dagger", "--out", str(files["dir"] / "never")]):
        r = runner.invoke(app, args)
        assert r.exit_code != 0 and "has no effect" not in r.output, r.output


# ------------------------------------------------------------- image sizes (io.figures limits)
def test_image_size_limits_by_hand():
    from megadagger.io.figures import image_size_problem

    assert image_size_problem(10, 5, 1000) is None  # 10000 x 5000 = 50 MP: the limit itself
    why = image_size_problem(10, 6, 1000)  # 10000 x 6000 = 60 MP; 1000 * sqrt(50/60) = 912.87
    assert why is not None and "10000 x 6000 pixels (60 MP)" in why and "at most 912 dpi" in why
    assert "1200" in image_size_problem(1, 1, 1201)
    assert "finite" in image_size_problem(float("inf"), 1, 100)
    # 6 x 3.72 in at 100 dpi = 600 x 372 = 223200 px a frame: 4480 frames are 0.99999 gigapixels
    assert image_size_problem(6, 3.72, 100, frames=4480, frames_in_memory=True) is None
    why = image_size_problem(6, 3.72, 100, frames=4481, frames_in_memory=True)
    assert why is not None and "4481 frames of 600 x 372 pixels" in why
    assert image_size_problem(6, 3.72, 100, frames=10**6) is None  # streamed (mp4): per frame only


def test_frame_count_by_hand():
    from megadagger.scenarios.render import RenderOptions, frame_count

    # 246 steps of 10 ms at 10 fps: steps 0, 10, ..., 240 (25 frames), the final step 246, then
    # 1 s of hold at 10 fps (10 frames)
    assert frame_count(246, 0.01, RenderOptions(fps=10, hold_s=1.0)) == 36
    assert frame_count(240, 0.01, RenderOptions(fps=10, hold_s=0.0)) == 25  # 240 is on the stride
    assert frame_count(246, 0.01, RenderOptions(fps=10, max_seconds=0.5)) == 6  # steps 0..50


def test_evaluate_refuses_a_collision_map_too_large_before_any_episode(monkeypatch, tmp_path):
    import megadagger.cli.evaluate as ev
    import megadagger.scenarios as scenarios

    def no_episodes(*args, **kwargs):
        raise AssertionError("an episode ran before the size check")

    monkeypatch.setattr(scenarios, "evaluate", no_episodes)
    monkeypatch.setattr(ev, "PLOT_DPI", 1200)
    w, h = ev.plot_size_in(load_track("twin-straights"))
    assert w * 1200 * h * 1200 > 50e6  # the map at that resolution is over the limit
    r = runner.invoke(app, ["evaluate", "-n", "1", "--plot", str(tmp_path / "m.png")])
    assert r.exit_code == 2 and "--plot" in r.output and "50 MP" in r.output, r.output
    assert not (tmp_path / "m.png").exists()
