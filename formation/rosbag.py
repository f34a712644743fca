"""A run as a ROS 2 bag (rosbag2: MCAP or sqlite3), written with ``rosbags``.

The adapter between a run folder (:func:`formation.run_folder.read_run`) and
the ROS 2 tools: Foxglove, RViz, ``ros2 bag info`` and ``ros2 bag play``. It
converts; every number comes from the run's CSV and scenario, the body-frame
twist from :func:`blocks.robot.body_velocity` and the formation error from
:func:`formation.metrics.run_formation_errors`.

The bag is ``<out_dir>/rosbag2/`` (``metadata.yaml`` and ``rosbag2.mcap`` or
``rosbag2.db3``), bag format version 8 (ROS 2 Humble), the ROS 2 Humble
message types, CDR serialization, and every message definition stored in the
file. Row ``k`` of ``trajectory.csv`` is stamped ``start_time + t_k``
(nanoseconds; the header stamps and the log times agree). Topics, one
message per row unless noted (:func:`topics` lists them with their types):

- ``/<robot>/odom`` (nav_msgs/msg/Odometry): frame ``map``, child
  ``<robot>/base_link``; pose (x, y, 0) with the yaw quaternion; twist in the
  body frame (v, 0, 0; 0, 0, omega) from the applied wheel speeds; zero
  covariances;
- ``/<robot>/wheel_speeds`` (sensor_msgs/msg/JointState):
  ``<robot>/wheel_right`` and ``<robot>/wheel_left``, applied speeds in
  ``velocity`` (rad/s);
- ``/<robot>/target`` (geometry_msgs/msg/PoseStamped): s_r - q_i with heading
  theta_r (q_i(t) where the offset changes, docs/departures.md §21);
- ``/tf`` (tf2_msgs/msg/TFMessage): map -> ``<robot>/base_link`` for every
  robot and map -> ``<leader>`` (the reference s_r, theta_r), in one message;
- ``/formation/reference`` (geometry_msgs/msg/PoseStamped): s_r, theta_r;
- ``/formation/error`` (std_msgs/msg/Float64MultiArray): ``|s_i - s_r + q_i(t)|``
  per robot, in scenario order (``layout.dim[0]``: label ``robot``; the order
  is also ``custom_data["formation.robots"]`` in ``metadata.yaml``);
- ``/formation/graph`` (visualization_msgs/msg/MarkerArray): the digraph as
  LINE_LIST arrows, sender -> receiver (namespace ``graph`` between robots,
  ``pinning`` from the reference to the robots that hear the leader);
- ``/obstacles`` (visualization_msgs/msg/MarkerArray), once, at the first
  row (at every row when an obstacle moves, docs/departures.md §18), offered
  transient-local (latched): per obstacle an opaque CYLINDER of
  radius r_o (namespace ``obstacles``) and a translucent one of R_o
  (``influence``); per wall (docs/departures.md §20) a LINE_STRIP through its
  points, closed walls back to their first point (namespace ``walls``, id the
  wall's index, line width 0.05 m).

Examples
--------
>>> import tempfile
>>> from formation.cli import main
>>> from formation.run_folder import read_run
>>> d = tempfile.mkdtemp()
>>> main(["run", "--out", d, "--t-final", "0.5", "--quiet", "--no-plots"])
0
>>> path = write_bag(read_run(d), d)
>>> sorted(os.listdir(path))
['metadata.yaml', 'rosbag2.mcap']
>>> write_bag(read_run(d), d)
Traceback (most recent call last):
...
formation.rosbag.BagError: .../rosbag2: exists already; remove it or write elsewhere (--out)
"""

import math
import os
import shutil
import tempfile

import numpy as np

from blocks.robot import body_velocity

from .metrics import obstacle_paths, offset_paths, run_formation_errors
from .refusal import require

__all__ = ["BAG_FOLDER", "BAG_VERSION", "DEFAULT_START_TIME", "STORAGES", "BagError",
           "check_output", "topics", "write_bag"]

#: The bag's folder inside the output folder.
BAG_FOLDER = "rosbag2"
#: rosbag2 format version: 8 is what ROS 2 Humble writes and reads.
BAG_VERSION = 8
#: Seconds since the epoch of the first row (so tools do not show 1970).
DEFAULT_START_TIME = 1.7e9
#: The storage plugins: MCAP (the default since ROS 2 Iron) and sqlite3.
STORAGES = ("mcap", "sqlite3")
#: The fixed frame.
MAP = "map"
#: builtin_interfaces/msg/Time holds seconds in an int32.
_MAX_SECONDS = 2**31 - 1

class BagError(ValueError):
    """A bag cannot be written: a one-line reason naming the path or the option."""


def _rosbags():
    """rosbags' writer, storages, ROS 2 typestore and latched QoS; MissingExtra without it."""
    what = "the ROS 2 bag export (--bag)"
    interfaces = require("rosbags.interfaces", "ros", what)  # the [ros] extra
    rosbag2 = require("rosbags.rosbag2", "ros", what)
    typesys = require("rosbags.typesys", "ros", what)
    Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime = (
        getattr(interfaces, n) for n in ("Qos", "QosDurability", "QosHistory", "QosLiveliness",
                                         "QosReliability", "QosTime"))
    StoragePlugin, Writer = rosbag2.StoragePlugin, rosbag2.Writer
    Stores, get_typestore = typesys.Stores, typesys.get_typestore
    infinite = QosTime(2**31 - 1, 4294967295)  # rmw's "infinite" duration, as ros2 bag records it
    latched = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                  infinite, infinite, QosLiveliness.AUTOMATIC, infinite, False)
    plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
    return Writer, plugins, get_typestore(Stores.ROS2_HUMBLE), latched


def check_output(out_dir):
    """Refuse early: :class:`BagError` if ``out_dir/rosbag2`` exists, MissingExtra without rosbags.

    ``formation-sim run --bag`` calls it before the run, so a refusal writes nothing.
    """
    target = os.path.join(str(out_dir), BAG_FOLDER)
    if os.path.lexists(target):
        raise BagError(f"{target}: exists already; remove it or write elsewhere (--out)")
    _rosbags()
    return target


def topics(run):
    """``{topic: message type}`` of the bag of ``run``, in writing order.

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> list(topics(SimpleNamespace(robots=("r1",))).items())[:2]
    [('/r1/odom', 'nav_msgs/msg/Odometry'), ('/r1/wheel_speeds', 'sensor_msgs/msg/JointState')]
    """
    out = {}
    for name in run.robots:
        out[f"/{name}/odom"] = "nav_msgs/msg/Odometry"
        out[f"/{name}/wheel_speeds"] = "sensor_msgs/msg/JointState"
        out[f"/{name}/target"] = "geometry_msgs/msg/PoseStamped"
    out["/tf"] = "tf2_msgs/msg/TFMessage"
    out["/formation/reference"] = "geometry_msgs/msg/PoseStamped"
    out["/formation/error"] = "std_msgs/msg/Float64MultiArray"
    out["/formation/graph"] = "visualization_msgs/msg/MarkerArray"
    out["/obstacles"] = "visualization_msgs/msg/MarkerArray"
    return out


def _start_ns(start_time, t_last):
    try:
        start = float(start_time)
    except (TypeError, ValueError):
        raise BagError(f"start_time (--start-time): must be a number of seconds, "
                       f"got {start_time!r}") from None
    if not (math.isfinite(start) and start >= 0 and start + t_last <= _MAX_SECONDS):
        raise BagError(f"start_time (--start-time): must be a finite number of seconds >= 0 "
                       f"with start + duration <= {_MAX_SECONDS} (ROS time is an int32 of "
                       f"seconds), got {start_time!r}")
    sec = math.floor(start)
    return sec * 10**9 + round((start - sec) * 1e9)  # exact for integer seconds like 1.7e9


def write_bag(run, out_dir, storage="mcap", start_time=DEFAULT_START_TIME):
    """Write the run ``run`` as the ROS 2 bag ``out_dir/rosbag2/``; return its path.

    Parameters
    ----------
    run : formation.run_folder.RunFolder
        What :func:`formation.run_folder.read_run` returns.
    out_dir : str or path
        The bag goes to ``out_dir/rosbag2``; it must not exist. The bag is
        written in a temporary folder beside it and renamed at the end, so a
        failure leaves nothing behind.
    storage : {"mcap", "sqlite3"}
    start_time : float
        Seconds since the epoch of ``t = 0``.

    Raises
    ------
    BagError
        ``out_dir/rosbag2`` exists, ``storage`` or ``start_time`` is not
        valid; one line.
    formation.refusal.MissingExtra
        rosbags (the ``[ros]`` extra) is not installed.
    """
    if storage not in STORAGES:
        raise BagError(f"storage (--storage): must be one of {', '.join(STORAGES)}, got {storage!r}")
    for robot, sig in [(n, s) for n in run.robots for s in ("x", "y", "theta", "w_r", "w_l")] + \
            [(run.leader, s) for s in ("x", "y", "theta")]:
        if not run.has(robot, sig):
            raise BagError(f"{os.path.join(str(run.path), 'trajectory.csv')}: {robot}.{sig}: "
                           "column missing (the bag needs it)")
    t = np.asarray(run.time, dtype=float)
    start_ns = _start_ns(start_time, float(t[-1]) if t.size else 0.0)
    out_dir = str(out_dir)
    target = check_output(out_dir)
    Writer, plugins, ts, latched = _rosbags()
    created = not os.path.exists(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{BAG_FOLDER}-partial-", dir=out_dir)
    try:
        bag = os.path.join(tmp, BAG_FOLDER)  # the storage file is named after this folder
        writer = Writer(bag, version=BAG_VERSION, storage_plugin=plugins[storage])
        writer.set_custom_data("formation.robots", ",".join(run.robots))
        title = run.scenario.extra.get("title", run.scenario.source)
        writer.set_custom_data("formation.scenario", str(title))
        with writer:
            _write_messages(writer, ts, latched, run, start_ns + np.rint(t * 1e9).astype(np.int64))
        if os.path.lexists(target):  # appeared meanwhile: still never overwrite
            raise BagError(f"{target}: exists already; remove it or write elsewhere (--out)")
        os.rename(bag, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if created:
            shutil.rmtree(out_dir, ignore_errors=True)
        raise
    os.rmdir(tmp)
    return target


# ---------------------------------------------------------------------------- messages


class _Messages:
    """Message constructors of one typestore, with the empty values every field needs."""

    def __init__(self, ts):
        T = ts.types
        self.T = T
        self.Time = T["builtin_interfaces/msg/Time"]
        self.Header = T["std_msgs/msg/Header"]
        self.Point = T["geometry_msgs/msg/Point"]
        self.Vector3 = T["geometry_msgs/msg/Vector3"]
        self.Quaternion = T["geometry_msgs/msg/Quaternion"]
        self.Pose = T["geometry_msgs/msg/Pose"]
        self.Color = T["std_msgs/msg/ColorRGBA"]
        self.Marker = T["visualization_msgs/msg/Marker"]
        self.none_u8 = np.zeros(0, dtype=np.uint8)
        self.none_f8 = np.zeros(0, dtype=np.float64)
        self.zero_cov = np.zeros(36, dtype=np.float64)

    def header(self, ns, frame):
        return self.Header(stamp=self.Time(sec=int(ns // 10**9), nanosec=int(ns % 10**9)),
                           frame_id=frame)

    def pose(self, x, y, yaw, z=0.0):
        return self.Pose(position=self.Point(x=float(x), y=float(y), z=float(z)),
                         orientation=self.Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw),
                                                     w=math.cos(0.5 * yaw)))

    def pose_stamped(self, ns, x, y, yaw):
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(ns, MAP),
                                                       pose=self.pose(x, y, yaw))

    def marker(self, stamp, namespace, ident, kind, pose, scale, color, points=()):
        T = self.T
        return self.Marker(
            header=self.header(stamp, MAP), ns=namespace, id=ident, type=kind,
            action=self.Marker.ADD, pose=pose, scale=self.Vector3(x=scale[0], y=scale[1], z=scale[2]),
            color=self.Color(r=color[0], g=color[1], b=color[2], a=color[3]),
            lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),  # 0: forever
            frame_locked=False, points=list(points), colors=[],
            texture_resource="",
            texture=T["sensor_msgs/msg/CompressedImage"](header=self.header(0, ""), format="",
                                                         data=self.none_u8),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=self.none_u8),
            mesh_use_embedded_materials=False)


def _arrows(m, segments, head):
    """LINE_LIST points of arrows ``(x0, y0) -> (x1, y1)`` with two head strokes each."""
    pts = []
    for x0, y0, x1, y1 in segments:
        dx, dy = x1 - x0, y1 - y0
        length = math.hypot(dx, dy)
        pts += [m.Point(x=x0, y=y0, z=0.0), m.Point(x=x1, y=y1, z=0.0)]
        if length == 0.0:
            continue
        ux, uy, h = dx / length, dy / length, head * length
        for c, s in ((math.cos(0.4), math.sin(0.4)), (math.cos(0.4), -math.sin(0.4))):
            bx, by = -(c * ux - s * uy), -(s * ux + c * uy)  # the direction rotated by +-0.4, back
            pts += [m.Point(x=x1, y=y1, z=0.0), m.Point(x=x1 + h * bx, y=y1 + h * by, z=0.0)]
    return pts


def _write_messages(writer, ts, latched, run, stamps):
    m = _Messages(ts)
    T = ts.types
    sc = run.scenario
    names = run.robots
    types = topics(run)
    conns = {topic: writer.add_connection(topic, msgtype, typestore=ts,
                                          offered_qos_profiles=[latched] if topic == "/obstacles"
                                          else ())
             for topic, msgtype in types.items()}

    def put(topic, stamp, msg):
        writer.write(conns[topic], int(stamp), ts.serialize_cdr(msg, types[topic]))

    X = {n: run.column(n, "x") for n in names}
    Y = {n: run.column(n, "y") for n in names}
    TH = {n: run.column(n, "theta") for n in names}
    WR = {n: run.column(n, "w_r") for n in names}
    WL = {n: run.column(n, "w_l") for n in names}
    rates = {r.name: body_velocity(WR[r.name], WL[r.name], r.wheel_radius, r.half_axle)
             for r in sc.robots}  # the body-frame twist (v, 0, 0; 0, 0, omega)
    srx, sry, thr = (run.column(sc.leader, s) for s in ("x", "y", "theta"))
    err = run_formation_errors(run)
    errors = np.array([err[r.name] for r in sc.robots])
    robot_edges = [(u, v) for u, v, _ in sc.edges if u != sc.leader]
    pinned = [v for u, v, _ in sc.edges if u == sc.leader]
    xs = np.concatenate([X[n] for n in names] + [srx])
    ys = np.concatenate([Y[n] for n in names] + [sry])
    width = max(1e-3, 0.005 * math.hypot(np.ptp(xs), np.ptp(ys)))  # lines scale with the scene

    Odometry = T["nav_msgs/msg/Odometry"]
    PoseCov = T["geometry_msgs/msg/PoseWithCovariance"]
    TwistCov = T["geometry_msgs/msg/TwistWithCovariance"]
    Twist = T["geometry_msgs/msg/Twist"]
    JointState = T["sensor_msgs/msg/JointState"]
    TFMessage = T["tf2_msgs/msg/TFMessage"]
    TransformStamped = T["geometry_msgs/msg/TransformStamped"]
    Transform = T["geometry_msgs/msg/Transform"]
    MarkerArray = T["visualization_msgs/msg/MarkerArray"]
    F64Array = T["std_msgs/msg/Float64MultiArray"]
    layout = T["std_msgs/msg/MultiArrayLayout"](
        dim=[T["std_msgs/msg/MultiArrayDimension"](label="robot", size=len(names),
                                                   stride=len(names))], data_offset=0)
    qx, qy = offset_paths(sc, run.time)  # q_i(t) where an offset changes (§21)
    offsets = {r.name: (qx[i], qy[i]) for i, r in enumerate(sc.robots)}
    moving = (obstacle_paths(sc, run.time) if getattr(sc, "moving_obstacles", False)
              else None)  # c_k(t) at the rows (§18)

    for k, stamp in enumerate(stamps):
        transforms = []
        for n in names:
            x, y, th = float(X[n][k]), float(Y[n][k]), float(TH[n][k])
            v, omega = (float(a[k]) for a in rates[n])
            pose = m.pose(x, y, th)
            put(f"/{n}/odom", stamp, Odometry(
                header=m.header(stamp, MAP), child_frame_id=f"{n}/base_link",
                pose=PoseCov(pose=pose, covariance=m.zero_cov),
                twist=TwistCov(twist=Twist(linear=m.Vector3(x=v, y=0.0, z=0.0),
                                           angular=m.Vector3(x=0.0, y=0.0, z=omega)),
                               covariance=m.zero_cov)))
            put(f"/{n}/wheel_speeds", stamp, JointState(
                header=m.header(stamp, f"{n}/base_link"),
                name=[f"{n}/wheel_right", f"{n}/wheel_left"], position=m.none_f8,
                velocity=np.array([WR[n][k], WL[n][k]], dtype=np.float64), effort=m.none_f8))
            q = [float(np.ravel(v)[k] if np.ndim(v) else v) for v in offsets[n]]
            put(f"/{n}/target", stamp, m.pose_stamped(stamp, srx[k] - q[0], sry[k] - q[1],
                                                      float(thr[k])))
            transforms.append((f"{n}/base_link", pose))
        ref = m.pose(srx[k], sry[k], float(thr[k]))
        transforms.append((sc.leader, ref))
        put("/tf", stamp, TFMessage(transforms=[
            TransformStamped(header=m.header(stamp, MAP), child_frame_id=child,
                             transform=Transform(translation=m.Vector3(x=p.position.x,
                                                                       y=p.position.y, z=0.0),
                                                 rotation=p.orientation))
            for child, p in transforms]))
        put("/formation/reference", stamp, m.pose_stamped(stamp, srx[k], sry[k], float(thr[k])))
        put("/formation/error", stamp, F64Array(layout=layout, data=errors[:, k].copy()))
        at = {n: (float(X[n][k]), float(Y[n][k])) for n in names}
        s_r = (float(srx[k]), float(sry[k]))
        put("/formation/graph", stamp, MarkerArray(markers=[
            m.marker(stamp, "graph", 0, m.Marker.LINE_LIST, m.pose(0, 0, 0), (width, 0, 0),
                     (0.1, 0.4, 0.9, 1.0), _arrows(m, [at[u] + at[v] for u, v in robot_edges], 0.15)),
            m.marker(stamp, "pinning", 0, m.Marker.LINE_LIST, m.pose(0, 0, 0), (width, 0, 0),
                     (0.2, 0.7, 0.2, 1.0), _arrows(m, [s_r + at[v] for v in pinned], 0.15)),
        ]))
        if k == 0 or moving is not None:  # moving obstacles (§18): a MarkerArray per row
            obstacles = []
            for i, o in enumerate(sc.obstacles):
                h = 2.0 * o.inner_radius
                c = o.center if moving is None else (float(moving[0][i][k]), float(moving[1][i][k]))
                for ns, radius, color in (("obstacles", o.inner_radius, (0.45, 0.45, 0.45, 1.0)),
                                          ("influence", o.outer_radius, (1.0, 0.55, 0.0, 0.25))):
                    obstacles.append(m.marker(
                        stamp, ns, i, m.Marker.CYLINDER,
                        m.pose(c[0], c[1], 0.0, z=0.5 * h),
                        (2.0 * radius, 2.0 * radius, h), color))
            for i, wall in enumerate(getattr(sc, "walls", ())):  # §20: one LINE_STRIP a wall
                pts = list(wall.points) + (list(wall.points[:1]) if wall.closed else [])
                obstacles.append(m.marker(
                    stamp, "walls", i, m.Marker.LINE_STRIP, m.pose(0, 0, 0), (0.05, 0, 0),
                    (0.25, 0.25, 0.25, 1.0),
                    [m.Point(x=float(x), y=float(y), z=0.0) for x, y in pts]))
            put("/obstacles", stamp, MarkerArray(markers=obstacles))
