"""rosbag2 I/O without ROS (the pure-Python ``rosbags`` package): import recorded driving as
expert data, and export simulated rollouts as bags that open in Foxglove or RViz.

Topics (f1tenth_gym_ros conventions): ``/scan`` sensor_msgs/LaserScan, ``/drive``
ackermann_msgs/AckermannDriveStamped, ``/ego_racecar/odom`` and ``/opp_racecar/odom``
nav_msgs/Odometry; exported bags also carry ``/tf`` (map -> each car's ``base_link``) and
``/tf_static`` (``base_link`` -> ``laser``). ``ackermann_msgs`` is not in rosbags' stores; it is
registered from its ``.msg`` definition (:func:`typestore`).

Import (:func:`load_bag`, :func:`bag_to_dataset`, :func:`read_bag`):

* time alignment: each scan is paired with the latest drive command at or before the scan's time,
  if that command is at most ``max_lag_s`` older; scans without one are dropped and counted
  (:class:`BagReport`). Times are the bag's log (receive) times by default (teleop nodes often
  leave ``header.stamp`` zero); ``time_source="header"`` uses the message stamps;
* the pose of a sample is the latest odometry at or before the scan (within ``max_lag_s``), NaN
  without odometry;
* the observation is the scan subsampled by an :class:`~megadagger.car.ObservationSpec`: the
  one in the card of the policy the data are for (``megadagger import-bag --policy``,
  :func:`megadagger.deploy.drive.spec_from_policy`), default ``ranges[::10]`` of 1080; 1081-beam
  scans have their first beam dropped. The rollout record holds the spec (``"observation"``);
* the dataset's ``safety`` column is a scan-based control-barrier score: ``h_t = d_t² − α²`` with
  ``d_t`` the scan's shortest valid range (the nearest wall or car, m), ``σ_t = h_{t+1} −
  (1 − γ) h_t`` (α = 0.42 m, γ = 0.9: the wall constants of :class:`megadagger.car.CBFParams`;
  the last sample gets ``γ h_t``); ``progress`` is the odometry
  speed (m/s), or the commanded speed without odometry. Both feed the data filter and conflict
  resolution like the simulator's scores, but they are estimates from the recording.

Every failure (missing file, corrupt or truncated storage, missing topic, wrong message type,
undecodable message) raises :class:`BagError` naming the bag and, where relevant, the topic.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from megadagger.car import LIDAR_MAX_RANGE, CBFParams, ObservationSpec, beam_angles

__all__ = [
    "ACKERMANN_DRIVE_MSG",
    "ACKERMANN_DRIVE_STAMPED_MSG",
    "BagData",
    "BagError",
    "BagReport",
    "POSE_EXTRAS",
    "bag_to_dataset",
    "bag_topics",
    "expert_id_for",
    "load_bag",
    "odom_from_state",
    "read_bag",
    "scan_safety",
    "typestore",
    "write_rollout_bag",
    "write_rollout_mcap",
]

ACKERMANN_DRIVE_MSG = """\
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
"""
ACKERMANN_DRIVE_STAMPED_MSG = """\
std_msgs/Header header
ackermann_msgs/AckermannDrive drive
"""
SCAN_T = "sensor_msgs/msg/LaserScan"
DRIVE_T = "ackermann_msgs/msg/AckermannDriveStamped"
ODOM_T = "nav_msgs/msg/Odometry"
TF_T = "tf2_msgs/msg/TFMessage"
BOOL_T = "std_msgs/msg/Bool"
INTERVENTION_TOPIC = "/megadagger/intervention"
NOVICE_TOPIC = "/megadagger/novice_drive"
DEFAULT_ODOM_TOPICS = ("/ego_racecar/odom", "/odom")
# the per-sample extras of a bag's samples: the racing task's (scenarios.task.RacingTask.extras)
POSE_EXTRAS = {"pose": (3,)}
STORAGES = ("mcap", "sqlite3")


class BagError(RuntimeError):
    """A bag cannot be read or written as asked; the message names the bag (and topic)."""


@lru_cache(maxsize=1)
def typestore() -> Any:
    """ROS 2 Humble typestore with ``ackermann_msgs/msg/AckermannDrive(Stamped)`` registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    types.update(get_types_from_msg(ACKERMANN_DRIVE_MSG, "ackermann_msgs/msg/AckermannDrive"))
    types.update(get_types_from_msg(ACKERMANN_DRIVE_STAMPED_MSG,
                                    "ackermann_msgs/msg/AckermannDriveStamped"))
    store.register(types)
    return store


# ------------------------------------------------------------------------------------ writing
def odom_from_state(state: np.ndarray) -> np.ndarray:
    """Simulator states ``(T, 7)`` [x, y, steer, v, yaw, yaw_rate, slip] -> odometry columns
    ``(T, 5)`` [x (m), y (m), yaw (rad), v (m/s), yaw_rate (rad/s)]."""
    s = np.asarray(state, dtype=np.float64)
    return s[..., [0, 1, 4, 3, 5]]


def _quat(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def write_rollout_mcap(path: str | os.PathLike[str], times: np.ndarray, scans: np.ndarray,
                       drive: np.ndarray, ego_odom: np.ndarray,
                       opp_odom: np.ndarray | None = None, angles: np.ndarray | None = None, *,
                       storage: str = "mcap", start_ns: int = 0,
                       range_max: float = LIDAR_MAX_RANGE,
                       scan_topic: str = "/scan", drive_topic: str = "/drive",
                       ego_odom_topic: str = "/ego_racecar/odom",
                       opp_odom_topic: str = "/opp_racecar/odom", tf: bool = True,
                       drive_times: np.ndarray | None = None,
                       intervention: np.ndarray | None = None,
                       novice_drive: np.ndarray | None = None,
                       intervention_topic: str = INTERVENTION_TOPIC,
                       novice_topic: str = NOVICE_TOPIC) -> Path:
    """Write a simulated rollout as a rosbag2 directory (MCAP by default).

    Args:
        path: the bag directory to create (must not exist).
        times: ``(T,)`` seconds since the rollout start (non-decreasing).
        scans: ``(T, B)`` ego scan ranges (m).
        drive: ``(T, 2)`` [steering_angle rad, speed m/s] commanded at each step (written with
            the scan's time, so the importer pairs step t's scan with step t's command).
        intervention: ``(T,)`` bool, written as std_msgs/Bool on ``intervention_topic`` with
            each scan's time (the car node's takeover flag); optional.
        novice_drive: ``(T, 2)`` the novice's [steer, speed] on ``novice_topic``; optional.
        ego_odom, opp_odom: ``(T, k)`` odometry, k in 3..5: [x, y, yaw, (v), (yaw_rate)]
            (see :func:`odom_from_state`); ``opp_odom`` optional.
        angles: ``(B,)`` relative beam angles (rad); default the simulator's 1080 beams.
        storage: ``"mcap"`` or ``"sqlite3"``.
        start_ns: time (ns) of ``times == 0`` in the bag.
        tf: also write ``/tf`` and ``/tf_static`` for RViz/Foxglove's 3D panel.
        drive_times: ``(D,)`` seconds of the drive commands when they were not issued with the
            scans (then ``drive`` is ``(D, 2)``); default ``times``.

    Returns:
        ``path``.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

    path = Path(path)
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
    odoms = [(ego_odom_topic, "ego_racecar", np.asarray(ego_odom, np.float64))]
    if opp_odom is not None:
        odoms.append((opp_odom_topic, "opp_racecar", np.asarray(opp_odom, np.float64)))
    t, sc, dr, td, ang = _checked_rollout(times, scans, drive, drive_times, odoms, angles,
                                          intervention, novice_drive)
    n = t.size
    msgs = _Messages(typestore())
    store = msgs.store
    ns = (int(start_ns) + np.round(t * 1e9)).astype(np.int64)
    ns_drive = (int(start_ns) + np.round(td * 1e9)).astype(np.int64)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    try:
        with Writer(path, version=9, storage_plugin=plugin) as w:
            c_scan = w.add_connection(scan_topic, SCAN_T, typestore=store)
            c_drive = w.add_connection(drive_topic, DRIVE_T, typestore=store)
            c_odom = [w.add_connection(tp, ODOM_T, typestore=store) for tp, _, _ in odoms]
            c_flag = (w.add_connection(intervention_topic, BOOL_T, typestore=store)
                      if intervention is not None else None)
            c_nov = (w.add_connection(novice_topic, DRIVE_T, typestore=store)
                     if novice_drive is not None else None)
            c_tf = None
            if tf:
                c_tf = w.add_connection("/tf", TF_T, typestore=store)
                c_tfs = w.add_connection("/tf_static", TF_T, typestore=store)
                t0 = int(ns[0]) if n else 0
                w.write(c_tfs, t0, msgs.static_tf(t0, [name for _, name, _ in odoms]))
            queue: list[tuple[int, int, Any, Any]] = []  # (time, order, connection, cdr)
            for i in range(n):
                stamp = int(ns[i])
                queue.append((stamp, 0, c_scan, msgs.scan(stamp, sc[i], ang, range_max)))
                if c_flag is not None:
                    queue.append((stamp, 1, c_flag, msgs.flag(bool(intervention[i]))))
                if c_nov is not None:
                    queue.append((stamp, 1, c_nov, msgs.drive(stamp, novice_drive[i])))
                queue += msgs.odometry(stamp, [(conn, name, od[i]) for conn, (_, name, od)
                                               in zip(c_odom, odoms, strict=True)], c_tf)
            for j in range(td.size):
                queue.append((int(ns_drive[j]), 1, c_drive, msgs.drive(int(ns_drive[j]), dr[j])))
            queue.sort(key=lambda item: (item[0], item[1]))  # time order, scan before command
            for stamp, _, conn, data in queue:
                w.write(conn, stamp, data)
    except WriterError as e:
        raise BagError(f"{path}: cannot write bag ({e})") from e
    return path


def _checked_rollout(times: np.ndarray, scans: np.ndarray, drive: np.ndarray,
                     drive_times: np.ndarray | None, odoms: list[tuple[str, str, np.ndarray]],
                     angles: np.ndarray | None, intervention: np.ndarray | None,
                     novice_drive: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The arrays of :func:`write_rollout_mcap` as ``(times (T,), scans (T, B) float32, drive
    (D, 2), drive times (D,), beam angles (B,))``, after checking every shape (ValueError)."""
    t = np.asarray(times, np.float64).reshape(-1)
    sc = np.asarray(scans, np.float32)
    dr = np.asarray(drive, np.float64)
    n = t.size
    td = t if drive_times is None else np.asarray(drive_times, np.float64).reshape(-1)
    if sc.ndim != 2 or sc.shape[0] != n or dr.shape != (td.size, 2):
        raise ValueError(f"shapes: times {t.shape}, scans {sc.shape} (need (T, B)), "
                         f"drive {dr.shape} (need ({td.size}, 2))")
    if n and np.any(np.diff(t) < 0):
        raise ValueError("times must be non-decreasing")
    for topic, _, od in odoms:
        if od.ndim != 2 or od.shape[0] != n or not 3 <= od.shape[1] <= 5:
            raise ValueError(f"{topic}: odometry must be (T, 3..5), got {od.shape}")
    if angles is None:
        angles = beam_angles(sc.shape[1])
    ang = np.asarray(angles, np.float64)
    if ang.shape != (sc.shape[1],):
        raise ValueError(f"angles {ang.shape} do not match {sc.shape[1]} beams")
    if intervention is not None and np.asarray(intervention).shape != (n,):
        raise ValueError(f"intervention must be ({n},), got {np.asarray(intervention).shape}")
    if novice_drive is not None and np.asarray(novice_drive).shape != (n, 2):
        raise ValueError(f"novice_drive must be ({n}, 2), got {np.asarray(novice_drive).shape}")
    return t, sc, dr, td, ang


class _Messages:
    """Builds the CDR-serialised messages of an exported bag (stamps in ns since the bag epoch)."""

    def __init__(self, store: Any) -> None:
        self.store = store
        self.T = store.types
        self._empty = np.zeros(0, np.float32)
        self._cov = np.zeros(36, np.float64)

    def header(self, stamp: int, frame: str) -> Any:
        return self.T["std_msgs/msg/Header"](
            stamp=self.T["builtin_interfaces/msg/Time"](sec=int(stamp // 1_000_000_000),
                                                        nanosec=int(stamp % 1_000_000_000)),
            frame_id=frame)

    def transform(self, stamp: int, parent: str, child: str, x: float, y: float, yaw: float) -> Any:
        T = self.T
        qx, qy, qz, qw = _quat(yaw)
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))

    def static_tf(self, stamp: int, cars: list[str]) -> Any:
        """``/tf_static``: each car's ``base_link`` -> ``laser`` (identity)."""
        static = self.T[TF_T](transforms=[
            self.transform(stamp, f"{name}/base_link", f"{name}/laser", 0.0, 0.0, 0.0)
            for name in cars])
        return self.store.serialize_cdr(static, TF_T)

    def scan(self, stamp: int, ranges: np.ndarray, ang: np.ndarray, range_max: float) -> Any:
        """LaserScan of ``ranges`` ``(B,)`` float32 (m) at beam angles ``ang`` ``(B,)`` (rad)."""
        inc = float((ang[-1] - ang[0]) / max(1, ang.size - 1))
        msg = self.T[SCAN_T](header=self.header(stamp, "ego_racecar/laser"),
                             angle_min=float(ang[0]), angle_max=float(ang[-1]),
                             angle_increment=inc, time_increment=0.0, scan_time=0.0,
                             range_min=0.0, range_max=float(range_max),
                             ranges=np.ascontiguousarray(ranges), intensities=self._empty)
        return self.store.serialize_cdr(msg, SCAN_T)

    def flag(self, value: bool) -> Any:
        return self.store.serialize_cdr(self.T[BOOL_T](data=value), BOOL_T)

    def drive(self, stamp: int, cmd: np.ndarray) -> Any:
        """AckermannDriveStamped of ``cmd`` = [steering_angle rad, speed m/s]."""
        msg = self.T[DRIVE_T](header=self.header(stamp, "ego_racecar/base_link"),
                              drive=self.T["ackermann_msgs/msg/AckermannDrive"](
                                  steering_angle=float(cmd[0]), steering_angle_velocity=0.0,
                                  speed=float(cmd[1]), acceleration=0.0, jerk=0.0))
        return self.store.serialize_cdr(msg, DRIVE_T)

    def odometry(self, stamp: int, cars: list[tuple[Any, str, np.ndarray]], c_tf: Any
                 ) -> list[tuple[int, int, Any, Any]]:
        """Queue entries of one step's odometry, one per ``(connection, car, row (3..5,))``, and
        the step's ``/tf`` (map -> each car's ``base_link``) when ``c_tf`` is a connection."""
        T = self.T
        out: list[tuple[int, int, Any, Any]] = []
        tfs = []
        for conn, name, row in cars:
            x, y, yaw = float(row[0]), float(row[1]), float(row[2])
            v = float(row[3]) if row.size > 3 else 0.0
            wz = float(row[4]) if row.size > 4 else 0.0
            qx, qy, qz, qw = _quat(yaw)
            msg = T[ODOM_T](
                header=self.header(stamp, "map"), child_frame_id=f"{name}/base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)),
                    covariance=self._cov),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=T["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
                        angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=wz)),
                    covariance=self._cov))
            out.append((stamp, 2, conn, self.store.serialize_cdr(msg, ODOM_T)))
            tfs.append(self.transform(stamp, "map", f"{name}/base_link", x, y, yaw))
        if c_tf is not None:
            out.append((stamp, 3, c_tf, self.store.serialize_cdr(T[TF_T](transforms=tfs), TF_T)))
        return out


write_rollout_bag = write_rollout_mcap
"""Alias of :func:`write_rollout_mcap` (pass ``storage="sqlite3"`` for a .db3 bag)."""


# ------------------------------------------------------------------------------------ reading
@dataclass
class BagReport:
    """What an import found and dropped (counts of messages / scans)."""

    bag: str
    scan_topic: str
    drive_topic: str
    odom_topic: str | None
    storage: str
    scans: int = 0
    drives: int = 0
    odoms: int = 0
    matched: int = 0
    dropped_no_command: int = 0  # no drive command at or before the scan
    dropped_stale_command: int = 0  # latest command older than max_lag_s
    dropped_bad_shape: int = 0  # scan length not accepted by the observation spec
    without_pose: int = 0  # matched scans without odometry within max_lag_s
    dropped_nonfinite_odom: int = 0  # odometry messages with a NaN/inf pose or speed (skipped)
    duration_s: float = 0.0
    topics: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class BagData:
    """Aligned samples of one bag (K matched scans).

    Attributes:
        times: ``(K,)`` scan times (s, bag clock).
        obs: ``(K, dim)`` observations (preprocessed scans).
        ranges: ``(K, B)`` the raw scans (B as recorded: 1080 or 1081).
        action: ``(K, 2)`` aligned [steering_angle rad, speed m/s].
        pose: ``(K, 3)`` [x, y, yaw] from odometry, NaN where none.
        speed: ``(K,)`` odometry speed (m/s), NaN where none.
        safety: ``(K,)`` scan-based σ (see module docstring). progress: ``(K,)`` m/s.
        report: counts.
        intervention: ``(K,)`` bool, the car node's takeover flag (the person drove) paired like
            the command, ``None`` if the bag has no intervention topic.
        novice_action: ``(K, 2)`` the novice's command (NaN where none within the lag), ``None``
            if the bag has no novice topic.
        spec: the observation spec that made ``obs`` from ``ranges``.
    """

    times: np.ndarray
    obs: np.ndarray
    ranges: np.ndarray
    action: np.ndarray
    pose: np.ndarray
    speed: np.ndarray
    safety: np.ndarray
    progress: np.ndarray
    report: BagReport
    intervention: np.ndarray | None = None
    novice_action: np.ndarray | None = None
    spec: ObservationSpec | None = None


def _open_reader(path: Path) -> Any:
    from rosbags.rosbag2 import Reader

    if not path.exists():
        raise BagError(f"{path}: no such bag")
    try:
        reader = Reader(path)
        reader.open()
    except BagError:
        raise
    except FileNotFoundError as e:
        raise BagError(f"{path}: not a rosbag2 bag ({e}); pass the bag directory (with "
                       "metadata.yaml) or a .mcap/.db3 file") from e
    except Exception as e:  # rosbags, sqlite3, mcap and yaml errors are all "unreadable bag"
        raise BagError(f"{path}: corrupt or unreadable bag ({type(e).__name__}: {e})") from e
    return reader


def _stamp_s(msg: Any) -> float:
    st = msg.header.stamp
    return float(st.sec) + 1e-9 * float(st.nanosec)


def _latest_before(t_query: np.ndarray, t_ref: np.ndarray, max_lag: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """For each query time the index of the latest ref time <= it (-1 if none) and whether it is
    within ``max_lag`` seconds. ``t_ref`` sorted ascending."""
    idx = np.searchsorted(t_ref, t_query, side="right") - 1
    ok = idx >= 0
    lag = np.where(ok, t_query - t_ref[np.clip(idx, 0, None)], np.inf)
    return idx, ok & (lag <= max_lag + 1e-9)


_CBF = CBFParams()


def scan_safety(ranges: np.ndarray, *, alpha: float = _CBF.alpha_wall, gamma: float = _CBF.gamma,
                max_range: float = LIDAR_MAX_RANGE) -> np.ndarray:
    """Scan-based CBF score ``(K,)`` of consecutive scans ``(K, B)`` (see module docstring);
    ``alpha`` (m) and ``gamma`` default to the walls' constants of :class:`~megadagger.car.CBFParams`."""
    r = np.asarray(ranges, np.float64)
    r = np.where(np.isfinite(r) & (r > 0), np.minimum(r, max_range), max_range)
    d = r.min(axis=1) if r.size else np.zeros(0)
    h = d * d - alpha * alpha
    sigma = np.empty_like(h)
    if h.size:
        sigma[:-1] = h[1:] - (1.0 - gamma) * h[:-1]
        sigma[-1] = gamma * h[-1]
    return sigma


def load_bag(path: str | os.PathLike[str], *, scan_topic: str = "/scan",
             drive_topic: str = "/drive", odom_topic: str | None = None,
             spec: ObservationSpec | None = None, max_lag_s: float = 0.25,
             time_source: str = "log", intervention_topic: str = INTERVENTION_TOPIC,
             novice_topic: str = NOVICE_TOPIC) -> BagData:
    """Read and align one bag.

    Args:
        path: rosbag2 directory (MCAP or SQLite storage) or a single ``.mcap`` / ``.db3`` file.
        scan_topic, drive_topic: required topics (LaserScan, AckermannDriveStamped).
        odom_topic: nav_msgs/Odometry topic for poses. ``None``: the first of
            ``/ego_racecar/odom``, ``/odom`` present, else no poses. An explicitly named topic
            must exist.
        spec: observation spec, e.g. from the card of the policy the data are for
            (:func:`megadagger.deploy.drive.spec_from_policy`); default ``ranges[::10]`` of 1080.
        max_lag_s: largest accepted age (s) of the drive command (and odometry) paired with a scan.
        time_source: ``"log"`` (bag receive times) or ``"header"`` (``header.stamp``).
        intervention_topic, novice_topic: optional topics of the car node's takeover
            (std_msgs/Bool, AckermannDriveStamped); read when present. A scan without a flag
            within ``max_lag_s`` counts as driven by the novice.
    """
    path = Path(path)
    spec = spec or ObservationSpec()
    if time_source not in ("log", "header"):
        raise ValueError(f"time_source must be 'log' or 'header', got {time_source!r}")
    reader = _open_reader(path)
    try:
        conns = reader.connections
        topics = {c.topic: c.msgtype for c in conns}
        if odom_topic is None:
            odom_topic = next((tp for tp in DEFAULT_ODOM_TOPICS if tp in topics), None)
        roles = {scan_topic: "scan", drive_topic: "drive"}
        if odom_topic is not None:
            roles[odom_topic] = "odom"
        for topic, role in (intervention_topic, "flag"), (novice_topic, "novice"):
            if topic in topics:
                roles[topic] = role
        _check_topics(path, topics, {tp: _ROLE_TYPES[r] for tp, r in roles.items()})
        storage = "mcap" if any(p.suffix == ".mcap" for p in
                                ([path] if path.is_file() else path.iterdir())) else "sqlite3"
        report = BagReport(bag=path.name, scan_topic=scan_topic, drive_topic=drive_topic,
                           odom_topic=odom_topic, storage=storage, topics=topics)
        raw = _read_messages(path, reader, [c for c in conns if c.topic in roles], roles,
                             time_source)
    finally:
        reader.close()
    return _align(path, raw, report, spec, max_lag_s, time_source,
                  "flag" in roles.values(), "novice" in roles.values())


# the message type of each role a topic plays in an import
_ROLE_TYPES = {"scan": SCAN_T, "drive": DRIVE_T, "odom": ODOM_T, "flag": BOOL_T, "novice": DRIVE_T}


def _check_topics(path: Path, topics: dict[str, str], wanted: dict[str, str]) -> None:
    """Raise :class:`BagError` unless every ``wanted`` topic is in the bag with its type."""
    for topic, typ in wanted.items():
        if topic not in topics:
            raise BagError(f"{path}: topic {topic!r} not in bag (topics: "
                           f"{', '.join(sorted(topics)) or 'none'})")
        if topics[topic] != typ:
            raise BagError(f"{path}: topic {topic!r} has type {topics[topic]}, expected {typ}")


def _read_messages(path: Path, reader: Any, sel: list[Any], roles: dict[str, str],
                   time_source: str) -> dict[str, tuple[list[float], list[Any]]]:
    """Decode every message of the selected connections: role -> (times s, values), values as
    scan ranges ``(B,)`` float32, drive/novice ``(steer, speed)``, odometry ``(x, y, yaw, v)``
    or the takeover flag. The flag always uses the log time; a decoding failure is a BagError."""
    store = typestore()
    raw: dict[str, tuple[list[float], list[Any]]] = {r: ([], []) for r in _ROLE_TYPES}
    topic = "?"
    try:
        for conn, ts, data in reader.messages(connections=sel):
            topic = conn.topic
            role = roles[topic]
            msg = store.deserialize_cdr(data, conn.msgtype)
            t = ts * 1e-9 if time_source == "log" or role == "flag" else _stamp_s(msg)
            if role == "flag":
                value: Any = bool(msg.data)
            elif role in ("novice", "drive"):
                value = (float(msg.drive.steering_angle), float(msg.drive.speed))
            elif role == "scan":
                value = np.asarray(msg.ranges, np.float32)
            else:
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
                value = (float(p.x), float(p.y), yaw, float(msg.twist.twist.linear.x))
            raw[role][0].append(t)
            raw[role][1].append(value)
    except BagError:
        raise
    except Exception as e:  # truncated chunks, bad CDR, sqlite errors ...
        raise BagError(f"{path}: corrupt or truncated bag while reading {topic!r} "
                       f"({type(e).__name__}: {e})") from e
    return raw


def _align(path: Path, raw: dict[str, tuple[list[float], list[Any]]], report: BagReport,
           spec: ObservationSpec, max_lag_s: float, time_source: str, has_flag: bool,
           has_novice: bool) -> BagData:
    """Pair each scan with the latest command (and odometry, flag, novice command) before it."""
    (scan_t, scan_r), (drive_t, drive_a) = raw["scan"], raw["drive"]
    report.scans, report.drives, report.odoms = len(scan_t), len(drive_t), len(raw["odom"][0])
    for topic, count in ((report.scan_topic, len(scan_t)), (report.drive_topic, len(drive_t))):
        if count == 0:
            raise BagError(f"{path}: topic {topic!r} has no messages")
    if time_source == "header" and (max(scan_t) == 0.0 or max(drive_t) == 0.0):
        raise BagError(f"{path}: header stamps are zero; use time_source='log'")
    ts_scan = np.asarray(scan_t)
    order = np.argsort(ts_scan, kind="stable")
    ts_scan = ts_scan[order]
    scans = [scan_r[i] for i in order]
    td = np.asarray(drive_t)
    dorder = np.argsort(td, kind="stable")
    td, da = td[dorder], np.asarray(drive_a, np.float32).reshape(-1, 2)[dorder]
    report.duration_s = float(max(ts_scan[-1], td[-1]) - min(ts_scan[0], td[0]))
    kept, idx = _paired_scans(path, scans, ts_scan, td, spec, max_lag_s, report)
    ranges = np.stack([scans[i] for i in kept])
    action = da[idx[kept]]
    pose, speed = _poses(path, raw["odom"], ts_scan[kept], max_lag_s, report)
    flag = nov = None
    if has_flag:
        flag = np.zeros(kept.size, bool)
        flag_t, flag_v = raw["flag"]
        if flag_t:
            tf_, vf = np.asarray(flag_t), np.asarray(flag_v, bool)
            fo = np.argsort(tf_, kind="stable")
            fi, fok = _latest_before(ts_scan[kept], tf_[fo], max_lag_s)
            flag[fok] = vf[fo][fi[fok]]
    if has_novice:
        nov = np.full((kept.size, 2), np.nan, np.float32)
        nov_t, nov_a = raw["novice"]
        if nov_t:
            tn, an = np.asarray(nov_t), np.asarray(nov_a, np.float32).reshape(-1, 2)
            no = np.argsort(tn, kind="stable")
            ni, nok = _latest_before(ts_scan[kept], tn[no], max_lag_s)
            nov[nok] = an[no][ni[nok]]
    obs = spec.observe(ranges)
    progress = np.where(np.isnan(speed), np.abs(action[:, 1]), np.abs(speed)).astype(np.float32)
    safety = scan_safety(ranges, max_range=spec.max_range).astype(np.float32)
    return BagData(times=ts_scan[kept], obs=obs, ranges=ranges, action=action, pose=pose,
                   speed=speed, safety=safety, progress=progress, report=report,
                   intervention=flag, novice_action=nov, spec=spec)


def _paired_scans(path: Path, scans: list[np.ndarray], ts_scan: np.ndarray, td: np.ndarray,
                  spec: ObservationSpec, max_lag_s: float, report: BagReport
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The indices of the kept scans (time-sorted) and, per scan, the index of its command.

    A scan is kept when the spec accepts its length and a command at most ``max_lag_s`` older
    exists; the drop counts go into ``report``. BagError when none is kept or lengths mix."""
    good_shape = np.array([r.size in spec.input_lengths() for r in scans])
    report.dropped_bad_shape = int((~good_shape).sum())
    idx, fresh = _latest_before(ts_scan, td, max_lag_s)
    report.dropped_no_command = int((good_shape & (idx < 0)).sum())
    report.dropped_stale_command = int((good_shape & (idx >= 0) & ~fresh).sum())
    keep = good_shape & fresh
    report.matched = int(keep.sum())
    if report.matched == 0:
        raise BagError(f"{path}: no scan on {report.scan_topic!r} could be paired with a command on "
                       f"{report.drive_topic!r} ({report.dropped_bad_shape} of wrong length, "
                       f"{report.dropped_no_command} before the first command, "
                       f"{report.dropped_stale_command} with commands older than {max_lag_s} s)")
    kept = np.flatnonzero(keep)
    lengths = {scans[i].size for i in kept}
    if len(lengths) > 1:
        raise BagError(f"{path}: {report.scan_topic!r} mixes scan lengths {sorted(lengths)}")
    return kept, idx


def _poses(path: Path, odom: tuple[list[float], list[Any]], t_kept: np.ndarray, max_lag_s: float,
           report: BagReport) -> tuple[np.ndarray, np.ndarray]:
    """Pose ``(K, 3)`` [x, y, yaw] and speed ``(K,)`` of the kept scans from the latest finite
    odometry at most ``max_lag_s`` older (NaN without one); non-finite messages are skipped
    with a warning."""
    odom_t, odom_p = odom
    pose = np.full((t_kept.size, 3), np.nan, np.float32)
    speed = np.full(t_kept.size, np.nan, np.float32)
    if odom_t:
        to, op = np.asarray(odom_t), np.asarray(odom_p, np.float64).reshape(-1, 4)
        finite = np.isfinite(op).all(axis=1) & np.isfinite(to)
        report.dropped_nonfinite_odom = int((~finite).sum())
        if report.dropped_nonfinite_odom:
            warnings.warn(f"{path}: {report.dropped_nonfinite_odom} of {len(odom_t)} odometry "
                          f"messages on {report.odom_topic!r} have a NaN or infinite pose or speed; "
                          "skipped (dropped_nonfinite_odom)", stacklevel=4)
        to, op = to[finite], op[finite]
    if odom_t and to.size:
        oorder = np.argsort(to, kind="stable")
        to, op = to[oorder], op[oorder]
        oi, ook = _latest_before(t_kept, to, max_lag_s)
        pose[ook] = op[oi[ook], :3]
        speed[ook] = op[oi[ook], 3]
    report.without_pose = int(np.isnan(pose[:, 0]).sum())
    return pose, speed


def expert_id_for(dataset: Any, expert: str) -> int:
    """The id of expert name ``expert`` in ``dataset`` (from its rollout records), or a new one.

    The dataset stores ids (int16) only; names live in the rollout records' ``"expert"`` field.
    """
    for rec in dataset.rollouts:
        if rec.get("expert") == expert and "expert_id" in rec:
            return int(rec["expert_id"])
    used = [int(r["expert_id"]) for r in dataset.rollouts if "expert_id" in r]
    if len(dataset):
        used.append(int(np.max(dataset.column("expert_id"))))
    return max(used, default=-1) + 1


def bag_to_dataset(data: BagData, expert: str, dataset: Any = None, *,
                   expert_id: int | None = None, rollout_id: int | None = None) -> Any:
    """Append a bag's aligned samples to ``dataset`` (a new ``Dataset`` if ``None``) as one
    rollout of expert ``expert``; the rollout record holds the name, id, import report and the
    observation spec. A dataset whose earlier rollouts record another spec is refused.

    The poses go into the dataset's ``pose`` extra (the racing task's, :data:`POSE_EXTRAS`); a
    new dataset declares it, a given dataset without a ``pose`` extra gets no poses."""
    from megadagger.il.dataset import Dataset

    k, dim = data.obs.shape
    if dataset is None:
        dataset = Dataset(dim, 2, capacity=max(1, k), extras=POSE_EXTRAS)
    if dataset.obs_dim != dim or dataset.act_dim != 2:
        raise ValueError(f"dataset is ({dataset.obs_dim}, {dataset.act_dim}); bag gives ({dim}, 2)")
    if data.spec is not None:
        mine = data.spec.to_json()
        for rec in dataset.rollouts:
            other = rec.get("observation")
            if other is not None and other != mine:
                raise ValueError(f"the dataset's rollout {rec.get('rollout_id')} was recorded with "
                                 f"observation {other}; this bag is imported with {mine}")
    eid = expert_id_for(dataset, expert) if expert_id is None else int(expert_id)
    if rollout_id is None:
        ids = [int(r["rollout_id"]) for r in dataset.rollouts if "rollout_id" in r]
        if len(dataset):
            ids.append(int(np.max(dataset.column("rollout_id"))))
        rollout_id = max(ids, default=-1) + 1
    record: dict[str, Any] = {"rollout_id": int(rollout_id), "expert": expert,
                              "expert_id": eid, "source": "rosbag2", "samples": int(k),
                              "import": data.report.to_dict()}
    if data.spec is not None:
        record["observation"] = data.spec.to_json()
    status = None
    if data.intervention is not None:  # a car drive with takeover: an HG-DAgger rollout
        from megadagger.il.dataset import Status

        flag = data.intervention
        status = np.where(flag, Status.KEPT, Status.NOT_LABELLED).astype(np.int8)
        record.update(mode="takeover", person_steps=int(flag.sum()),
                      takeovers=int(flag[:1].sum() + np.sum(flag[1:] & ~flag[:-1])))
    dataset.append(data.obs, data.action, expert_id=eid, rollout_id=rollout_id,
                   step=np.arange(k, dtype=np.int32), safety=data.safety, progress=data.progress,
                   status=status, expert_in_control=data.intervention,
                   novice_action=data.novice_action,
                   extras={"pose": data.pose} if "pose" in dataset.extras else None)
    dataset.add_rollout(record)
    return dataset


def read_bag(path: str | os.PathLike[str], expert: str, dataset: Any = None, *,
             expert_id: int | None = None, scan_topic: str = "/scan", drive_topic: str = "/drive",
             odom_topic: str | None = None, spec: ObservationSpec | None = None,
             max_lag_s: float = 0.25,
             time_source: str = "log") -> Any:
    """:func:`load_bag` + :func:`bag_to_dataset`: the bag as one rollout of ``expert``.

    Returns the dataset (new, or ``dataset`` appended to); the import report is in
    ``dataset.rollouts[-1]["import"]``.
    """
    data = load_bag(path, scan_topic=scan_topic, drive_topic=drive_topic, odom_topic=odom_topic,
                    spec=spec, max_lag_s=max_lag_s, time_source=time_source)
    return bag_to_dataset(data, expert, dataset, expert_id=expert_id)


def bag_topics(path: str | os.PathLike[str]) -> dict[str, tuple[str, int]]:
    """``{topic: (msgtype, message count)}`` of a bag (for a quick look)."""
    reader = _open_reader(Path(path))
    try:
        return {c.topic: (c.msgtype, int(c.msgcount)) for c in reader.connections}
    finally:
        reader.close()
