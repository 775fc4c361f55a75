"""rosbag2 I/O with real files written by rosbags: round trips, alignment, errors, CLI."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from megadagger.il.dataset import Dataset
from megadagger.io.bags import (
    BagError,
    bag_topics,
    load_bag,
    read_bag,
    scan_safety,
    write_rollout_mcap,
)
from megadagger.io.rollout import pure_pursuit_rollout


@pytest.fixture(scope="module")
def rollout():
    return pure_pursuit_rollout(steps=40)


def small(n=20, beams=1080, seed=0):
    """A synthetic rollout with known values (times in s, scans, drive, odometry)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    scans = rng.uniform(0.5, 10.0, (n, beams)).astype(np.float32)
    drive = np.stack([np.linspace(-0.3, 0.3, n), np.linspace(1.0, 3.0, n)], 1)
    odom = np.stack([np.arange(n) * 0.2, np.zeros(n), np.full(n, 0.5), np.full(n, 2.0),
                     np.zeros(n)], 1)
    angles = np.linspace(-2.35, 2.35, beams) if beams == 1080 else \
        -2.356194 + np.arange(beams) * 0.004363323
    return t, scans, drive, odom, angles


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rollout_round_trip(rollout, tmp_path, storage):
    bag = write_rollout_mcap(tmp_path / "bag", rollout["times"], rollout["scans"],
                             rollout["drive"], rollout["ego_odom"], rollout["opp_odom"],
                             rollout["angles"], storage=storage)
    suffix = ".mcap" if storage == "mcap" else ".db3"
    assert any(p.suffix == suffix for p in bag.iterdir())
    topics = bag_topics(bag)
    assert topics["/scan"] == ("sensor_msgs/msg/LaserScan", 40)
    assert topics["/drive"] == ("ackermann_msgs/msg/AckermannDriveStamped", 40)
    assert topics["/ego_racecar/odom"][1] == topics["/opp_racecar/odom"][1] == 40
    assert "/tf" in topics and "/tf_static" in topics

    data = load_bag(bag)
    rep = data.report
    assert (rep.scans, rep.matched, rep.dropped_no_command, rep.storage) == (40, 40, 0, storage)
    np.testing.assert_array_equal(data.ranges, rollout["scans"])
    np.testing.assert_array_equal(data.action, rollout["drive"].astype(np.float32))
    np.testing.assert_array_equal(data.obs, np.clip(rollout["scans"][:, ::10], 0, 30))
    np.testing.assert_allclose(data.pose[:, :2], rollout["ego_odom"][:, :2], atol=1e-5)
    yaw_err = np.angle(np.exp(1j * (data.pose[:, 2] - rollout["ego_odom"][:, 2])))
    assert np.abs(yaw_err).max() < 1e-5
    np.testing.assert_allclose(data.progress, np.abs(rollout["ego_odom"][:, 3]), atol=1e-5)


def test_raw_mcap_file_is_readable(tmp_path):
    t, scans, drive, odom, angles = small()
    bag = write_rollout_mcap(tmp_path / "b", t, scans, drive, odom, angles=angles)
    mcap = next(bag.glob("*.mcap"))
    assert load_bag(mcap).report.matched == 20


def test_time_alignment_latest_command_at_or_before(tmp_path):
    t, scans, drive, odom, angles = small(30)
    # commands every 0.1 s starting at 0.23 s, with a gap between 1.3 and 2.2 s
    td = 0.23 + np.arange(30) * 0.1
    keep = (td < 1.3) | (td > 2.2)
    td, dr = td[keep], np.stack([td, -td], 1)[keep]  # label = its own time, to check pairing
    bag = write_rollout_mcap(tmp_path / "b", t, scans, dr, odom, angles=angles, drive_times=td)
    data = load_bag(bag, max_lag_s=0.25)
    # independent expectation, by a plain loop
    exp_t, exp_a, no_cmd, stale = [], [], 0, 0
    for ts in t:
        before = td[td <= ts + 1e-12]
        if before.size == 0:
            no_cmd += 1
        elif ts - before[-1] > 0.25 + 1e-9:
            stale += 1
        else:
            exp_t.append(ts)
            exp_a.append(before[-1])
    assert data.report.dropped_no_command == no_cmd == 3
    assert data.report.dropped_stale_command == stale > 0
    np.testing.assert_allclose(data.times, exp_t, atol=1e-9)
    np.testing.assert_allclose(data.action[:, 0], exp_a, atol=1e-6)


def test_1081_beam_bag_and_wrong_lengths(tmp_path):
    t, scans, drive, odom, angles = small(10, beams=1081)
    data = load_bag(write_rollout_mcap(tmp_path / "b", t, scans, drive, odom, angles=angles))
    np.testing.assert_array_equal(data.obs, scans[:, 1::10])
    t, scans, drive, odom, angles = small(10, beams=720)
    bag = write_rollout_mcap(tmp_path / "c", t, scans, drive, odom,
                             angles=np.linspace(-2.35, 2.35, 720))
    with pytest.raises(BagError, match="10 of wrong length"):
        load_bag(bag)


def test_missing_topics_give_clear_errors(tmp_path):
    t, scans, drive, odom, angles = small()
    bag = write_rollout_mcap(tmp_path / "b", t, scans, drive, odom, angles=angles,
                             scan_topic="/front_scan", ego_odom_topic="/odom", tf=False)
    with pytest.raises(BagError, match=r"b: topic '/scan' not in bag.*/front_scan"):
        load_bag(bag)
    assert load_bag(bag, scan_topic="/front_scan").report.odom_topic == "/odom"  # auto
    with pytest.raises(BagError, match="'/car/odom' not in bag"):
        load_bag(bag, scan_topic="/front_scan", odom_topic="/car/odom")
    with pytest.raises(BagError, match="has type sensor_msgs/msg/LaserScan"):
        load_bag(bag, scan_topic="/front_scan", drive_topic="/front_scan")


def test_corrupt_and_truncated_bags(tmp_path):
    t, scans, drive, odom, angles = small(50)
    with pytest.raises(BagError, match="no such bag"):
        load_bag(tmp_path / "missing")
    bag = write_rollout_mcap(tmp_path / "m", t, scans, drive, odom, angles=angles)
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(BagError, match="m"):
        load_bag(bag)
    bag = write_rollout_mcap(tmp_path / "s", t, scans, drive, odom, angles=angles,
                             storage="sqlite3")
    db = next(bag.glob("*.db3"))
    db.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(BagError, match="corrupt"):
        load_bag(bag)
    (bag / "metadata.yaml").unlink()
    with pytest.raises(BagError, match="not a rosbag2 bag"):
        load_bag(bag)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BagError):
        load_bag(empty)


def test_several_drivers_become_several_experts(tmp_path):
    ds = None
    for k, name in enumerate(["alice", "bob", "alice"]):
        t, scans, drive, odom, angles = small(10, seed=k)
        bag = write_rollout_mcap(tmp_path / f"b{k}", t, scans, drive, odom, angles=angles)
        ds = read_bag(bag, name, ds)
    assert isinstance(ds, Dataset) and len(ds) == 30
    np.testing.assert_array_equal(ds.column("expert_id"), [0] * 10 + [1] * 10 + [0] * 10)
    np.testing.assert_array_equal(ds.column("rollout_id"), np.repeat([0, 1, 2], 10))
    assert [r["expert"] for r in ds.rollouts] == ["alice", "bob", "alice"]
    assert ds.rollouts[1]["import"]["matched"] == 10


def test_bag_poses_become_the_racing_tasks_pose_extra(tmp_path):
    from megadagger.io.bags import POSE_EXTRAS, bag_to_dataset
    from megadagger.scenarios.task import RacingTask

    t, scans, drive, odom, angles = small(10)
    data = load_bag(write_rollout_mcap(tmp_path / "b", t, scans, drive, odom, angles=angles))
    assert np.isfinite(data.pose).all()
    ds = bag_to_dataset(data, "alice")
    assert RacingTask.extras == POSE_EXTRAS and set(ds.extras) == {"pose"}
    np.testing.assert_array_equal(ds.column("pose"), data.pose)
    # a dataset that declares no pose takes the samples without it
    plain = bag_to_dataset(data, "alice", Dataset(108, 2))
    assert plain.extras == {} and len(plain) == 10


def test_scan_safety_matches_cbf_formula():
    r = np.array([[2.0, 3.0], [1.0, np.inf], [0.5, 4.0]])
    h = np.array([4.0, 1.0, 0.25]) - 0.42 ** 2
    expected = [h[1] - 0.1 * h[0], h[2] - 0.1 * h[1], 0.9 * h[2]]
    np.testing.assert_allclose(scan_safety(r), expected)


def test_cli_import_bag(tmp_path):
    from megadagger.cli.main import app

    t, scans, drive, odom, angles = small(12)
    bag = write_rollout_mcap(tmp_path / "bag", t, scans, drive, odom, angles=angles)
    out = tmp_path / "ds.parquet"
    run = CliRunner().invoke
    res = run(app, ["import-bag", str(bag), "--expert", "carol", "--out", str(out)])
    assert res.exit_code == 0, res.output
    res = run(app, ["import-bag", str(bag), "--expert", "carol", "--out", str(out)])
    assert res.exit_code == 1 and "--append" in res.output
    res = run(app, ["import-bag", str(bag), "--expert", "dave", "--out", str(out), "--append"])
    assert res.exit_code == 0, res.output
    ds = Dataset.load(out)
    assert len(ds) == 24 and set(ds.column("expert_id").tolist()) == {0, 1}
    res = run(app, ["import-bag", str(tmp_path / "nope"), "--expert", "x", "--out",
                    str(tmp_path / "o.parquet")])
    assert res.exit_code == 1 and "no such bag" in res.output
