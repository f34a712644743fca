"""formation.live without ROS: the loops that turn measured poses into commands, the
[live] table, the statistics, the stand-in robots' arcs and the Foxglove view.

The ROS 2 side (real DDS between processes) is tests/test_formation/test_live.py.
"""

import asyncio
import json
import math
import struct
import threading
import time

import numpy as np
import pytest

from blocks.robot import body_velocity
from formation.engines import build_system
from formation.engines.sample_step import SAMPLE_SIGNALS
from formation.live import (CentralLoop, LiveSettings, LoopStats, RobotLoop, build_live_engine,
                            listeners, needed_robots, parse_live, percentiles)
from formation.live_fake import FakeRobots, twist_arc
from formation.live_ros import quaternion_of, yaw_of
from formation.simulate import sample_count
from graphs.scenario import ScenarioError, parse_scenario

FIVE = """
title = "live test: five robots, CBF, estimators, 50 Hz"
[simulation]
t_final = 1.5
output_step = 0.05
[gains]
k1 = 1.5
k2 = 2.0
[reference]
rho = ["cos(0.1*t)", "sin(0.1*t)"]
a = [8.0, 8.0]
d = [0.5, -0.3]
[graph]
leader = "leader"
edges = [["leader", "r1"], ["leader", "r2"], ["r1", "r3"], ["r2", "r4"], ["r3", "r5"],
         ["r4", "r5"], ["r5", "r1", 0.5]]
[control]
rate = 50.0
adaptation = "normalized"
[safety]
avoidance = "{avoidance}"
alpha = 10.0
[[obstacles]]
center = [9.5, 1.5]
inner_radius = 0.3
outer_radius = 1.2
{robots}
{extra}
"""
# r1 and r3 start with headings outside (-pi, pi] and turn further: the yaw read from the
# odometry is wrapped, the controller's theta is not
ROBOTS = [("r1", (7.0, 0.2, 3.5), (0.0, 1.0), ""), ("r2", (7.6, -0.5, 0.4), (0.0, -1.0), ""),
          ("r3", (6.2, 1.0, -2.9), (1.0, 1.0), "gamma = 2.0\na_hat = [7.0, 9.0]"),
          ("r4", (6.5, -1.4, 1.2), (1.0, -1.0), "gamma = 1.5"),
          ("r5", (5.6, -0.1, -0.3), (2.0, 0.0), "gamma = 1.0\nd_hat = [0.2, 0.1]")]


def five_toml(avoidance="field+cbf", extra=""):
    """The test scenario's TOML: five robots, the CBF, three estimating robots, a cycle."""
    robots = "\n".join(
        f'[[robots]]\nname = "{n}"\npose = {list(p)}\noffset = {list(q)}\nwheel_radius = 0.1\n'
        f"half_axle = 0.2\nomega1 = 0.1\nomega2 = 1.0\nbody_radius = 0.2\n"
        f"max_wheel_speed = 25.0\nzeta = 0.3\n{more}\n" for n, p, q, more in ROBOTS)
    return FIVE.format(avoidance=avoidance, robots=robots, extra=extra)


def five(avoidance="field+cbf", extra=""):
    import tomllib

    return parse_scenario(tomllib.loads(five_toml(avoidance, extra)), source="five.toml")


def reference_run(sc):
    """The sampled engine's own run: states (nstates, n + 1) and outputs (noutputs, n)."""
    eng = build_system("fused", None, sc)
    n = sample_count(sc.simulation.t_final, eng.period)
    X, Y, kf = eng.run(n)
    assert kf is None
    return eng, X, Y, n


def measured(eng, X, k, turns=None):
    """The poses of sample k as odometry gives them: the yaw wrapped into (-pi, pi]."""
    ix = eng.layout.index
    th = np.arctan2(np.sin(X[ix["theta"], k]), np.cos(X[ix["theta"], k]))
    return np.stack([X[ix["x"], k], X[ix["y"], k], th], axis=1)


def test_the_test_scenario_exercises_the_filter_the_scaling_and_the_estimators():
    eng, X, Y, n = reference_run(five())
    lab = eng.output_labels
    rows = lambda s: np.array([Y[lab.index(f"{r}_{s}")] for r in eng.layout.names])  # noqa
    assert (rows("cbf_active") > 0).sum() > 50 and (rows("scale") < 1).sum() > 20
    assert set(eng.formation.estimating) == {"r3", "r4", "r5"}
    th = X[eng.layout.index["theta"]]
    assert th.max() > math.pi and th.min() < -math.pi  # unwrapping matters


def test_central_loop_on_measured_poses_is_the_sampled_engine():
    sc = five()
    eng, X, Y, n = reference_run(sc)
    loop = CentralLoop(build_live_engine(sc))
    for k in range(n):
        loop.sample(k, measured(eng, X, k))
    ts, XL, YL = loop.record()
    assert np.allclose(ts, np.arange(n) * eng.period, rtol=0, atol=1e-12)
    assert np.abs(XL[:, :n] - X[:, :n]).max() < 1e-9
    assert np.abs(YL - Y).max() < 1e-9
    # the commands are (2) of the held wheels
    lab = eng.output_labels
    v, w = loop.commands(loop.signals[7])
    for i, r in enumerate(loop.names):
        spec = sc.robot(r)
        v_, w_ = body_velocity(Y[lab.index(f"{r}_w_r"), 7], Y[lab.index(f"{r}_w_l"), 7],
                               spec.wheel_radius, spec.half_axle)
        assert abs(v[i] - v_) < 1e-12 and abs(w[i] - w_) < 1e-12


def test_central_loop_reads_the_noise_the_sampled_sensor_reads():
    """With [noise], the live sensor is noise-free: fed the true pose plus sample k's noise
    (what fake-robots --noise publishes), it is the noisy sampled engine."""
    sc = five(extra="[noise]\npose_std = [0.02, 0.02, 0.01]\nseed = 4")
    eng, X, Y, n = reference_run(sc)
    live_eng = build_live_engine(sc)
    assert not live_eng.formation.scenario.noise.active
    loop = CentralLoop(live_eng)
    for k in range(n):
        loop.sample(k, measured(eng, X, k) + eng.noise_table[k])
    _, _, YL = loop.record()
    lab = eng.output_labels
    for s in ("w_r", "w_l", "e_x", "zeta"):
        rows = [lab.index(f"{r}_{s}") for r in loop.names]
        assert np.abs(YL[rows] - Y[rows]).max() < 1e-9, s


@pytest.mark.parametrize("avoidance", ["field+cbf", "field"])
def test_one_loop_per_robot_exchanging_m_and_s_bar_is_the_sampled_engine(avoidance):
    """The distributed controller: each RobotLoop hears only what needed_robots says."""
    sc = five(avoidance)
    eng, X, Y, n = reference_run(sc)
    loops = [RobotLoop(build_live_engine(sc), r) for r in eng.layout.names]
    for k in range(n):
        P = measured(eng, X, k)
        sent = {L.i: L.send(k, P[L.i]) for L in loops}
        for L in loops:
            L.sample(k, {j: sent[j] for j in L.needs})
    lab = eng.output_labels
    for L in loops:
        _, XL, YL = L.record()
        slots = eng.layout.robots[L.i]
        own = [slots.x + d for d in range(4)]
        assert np.abs(XL[own, :n] - X[own, :n]).max() < 1e-9
        rows = [j for j, name in enumerate(lab) if name.startswith(f"{L.robot}_")]
        assert np.abs(YL[rows] - Y[rows]).max() < 1e-9, L.robot


def test_a_robot_hears_its_in_neighbours_and_with_the_filter_everyone():
    lay = build_live_engine(five("field")).layout
    idx = {r: i for i, r in enumerate(lay.names)}
    # the graph's edges into each robot (robot to robot): r1 <- r5, r3 <- r1, r4 <- r2, ...
    into = {"r1": {"r5"}, "r2": set(), "r3": {"r1"}, "r4": {"r2"}, "r5": {"r3", "r4"}}
    for r, srcs in into.items():
        assert {lay.names[j] for j in needed_robots(lay, idx[r])} == srcs
        assert {lay.names[j] for j in listeners(lay, idx[r])} == \
            {d for d, s in into.items() if r in s}
    cbf = build_live_engine(five()).layout
    assert needed_robots(cbf, 0) == [1, 2, 3, 4]


def test_a_loop_takes_its_samples_in_order():
    loop = CentralLoop(build_live_engine(five()))
    with pytest.raises(ValueError, match="the next sample is 0"):
        loop.sample(1, loop.initial_poses())
    rl = RobotLoop(build_live_engine(five()), "r2")
    with pytest.raises(ValueError, match="send"):
        rl.sample(0, {})


def test_the_stand_in_robots_move_along_the_exact_arc():
    """twist_arc against the closed form of MATH-NOTES §14, written out here."""
    x, y, th, v, w, T = 1.0, -2.0, 0.7, 0.8, -1.3, 0.37
    th1 = th + w * T
    X1, Y1, TH1 = twist_arc(x, y, th, v, w, T)
    assert abs(TH1 - th1) < 1e-15
    assert abs(X1 - (x + v / w * (math.sin(th1) - math.sin(th)))) < 1e-14
    assert abs(Y1 - (y - v / w * (math.cos(th1) - math.cos(th)))) < 1e-14
    assert twist_arc(x, y, th, v, 0.0, T) == pytest.approx((x + v * T * math.cos(th),
                                                            y + v * T * math.sin(th), th),
                                                           abs=1e-15)


def test_fake_robots_hold_each_twist_from_its_arrival():
    sc = five()
    eng = build_system("fused", None, sc)
    fr = FakeRobots(eng)
    start = fr.pose.copy()
    fr.hold(0, 0.3, (1.0, 0.5))          # robot 0 stands still until 0.3 s
    fr.advance(1.0)
    exp = twist_arc(*start[0], 1.0, 0.5, 0.7)
    assert np.allclose(fr.pose[0], exp, atol=1e-14) and np.array_equal(fr.pose[1:], start[1:])


def test_yaw_from_the_quaternion():
    from types import SimpleNamespace as Q

    for a in np.linspace(-3.1, 3.1, 13):
        x, y, z, w = quaternion_of(a)
        assert abs(math.hypot(z, w) - 1.0) < 1e-15
        assert abs(yaw_of(Q(x=x, y=y, z=z, w=w)) - a) < 1e-12
    # a quaternion with roll and pitch parts: the yaw of its rotation matrix
    q = Q(x=0.1, y=0.2, z=0.3, w=math.sqrt(1 - 0.14))
    R10 = 2 * (q.x * q.y + q.w * q.z)
    R00 = 1 - 2 * (q.y ** 2 + q.z ** 2)
    assert abs(yaw_of(q) - math.atan2(R10, R00)) < 1e-15


@pytest.mark.parametrize("home", ["unset", "read-only"])
def test_without_a_writable_home_ros_logs_go_to_a_private_folder_not_a_fixed_tmp_name(
        home, tmp_path, monkeypatch):
    """rclpy needs a log folder: without a writable home, a folder of the process's own
    (owned by this user, mode 0700), not the fixed name another user could plant a link at."""
    import os
    import stat
    import tempfile

    from formation.live_ros import _log_dir

    shared = tmp_path / "tmp"
    shared.mkdir()
    elsewhere = tmp_path / "someone-elses"
    elsewhere.mkdir()
    (shared / "formation-ros-log").symlink_to(elsewhere)  # planted at the old fixed name
    monkeypatch.setattr(tempfile, "tempdir", str(shared))
    monkeypatch.setenv("ROS_LOG_DIR", "")
    monkeypatch.delenv("ROS_HOME", raising=False)
    if home == "unset":
        monkeypatch.delenv("HOME")
    else:
        if os.geteuid() == 0:
            pytest.skip("root may write to any folder: there is no read-only home")
        locked = tmp_path / "home"
        locked.mkdir(mode=0o500)
        monkeypatch.setenv("HOME", str(locked))
    _log_dir()
    chosen = os.environ["ROS_LOG_DIR"]
    assert os.path.dirname(chosen) == str(shared)
    assert os.path.basename(chosen) != "formation-ros-log"
    st = os.lstat(chosen)
    assert stat.S_ISDIR(st.st_mode) and not stat.S_ISLNK(st.st_mode)
    assert st.st_uid == os.getuid() and stat.S_IMODE(st.st_mode) == 0o700
    assert list(elsewhere.iterdir()) == []
    _log_dir()  # set now: the process makes one folder at most
    assert os.environ["ROS_LOG_DIR"] == chosen and len(list(shared.iterdir())) == 2


def test_a_writable_home_or_a_given_log_folder_is_left_to_ros(tmp_path, monkeypatch):
    import os

    from formation.live_ros import _log_dir

    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "given"))
    _log_dir()
    assert os.environ["ROS_LOG_DIR"] == str(tmp_path / "given")
    monkeypatch.delenv("ROS_LOG_DIR")
    monkeypatch.delenv("ROS_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    _log_dir()  # ~/.ros/log, made by ROS itself
    assert "ROS_LOG_DIR" not in os.environ


def test_the_live_table():
    s = parse_live({"cmd_vel": "twist_stamped", "namespace": "/fleet/", "odom_timeout": 0.25})
    assert s.topic("r2", "cmd_vel") == "/fleet/r2/cmd_vel" and s.timeout(0.02) == 0.25
    assert LiveSettings().timeout(0.04) == pytest.approx(0.2)
    for table, key in (({"cmd_vel": "twist2"}, "live.cmd_vel"),
                       ({"odom_timeout": 0}, "live.odom_timeout"),
                       ({"odom_timeout": True}, "live.odom_timeout"),
                       ({"namespace": 3}, "live.namespace"), ({"rate": 5}, "live.rate")):
        with pytest.raises(ScenarioError) as err:
            parse_live(table, "s.toml")
        assert err.value.key == key and "\n" not in str(err.value)


def test_statistics_of_the_loop():
    T = 0.02
    st = LoopStats(T, ["a", "b"])
    starts = [0.0, 0.021, 0.0405, 0.065, 0.0801]
    for k, s in enumerate(starts):
        st.add(k * T, s, s + 0.002 + (0.02 if k == 3 else 0.0), {"a": 0.001 * k, "b": 0.003})
    doc = st.summary()
    jit = np.abs(np.diff(starts) - T)
    assert doc["jitter_ms"]["max"] == pytest.approx(jit.max() * 1e3)
    assert doc["jitter_ms"]["p50"] == pytest.approx(np.median(jit) * 1e3)
    assert doc["late_commands"] == 1  # sample 3: 0.065 + 0.022 - 0.06 > T
    assert doc["odom_age_ms"]["a"]["max"] == pytest.approx(4.0)
    assert percentiles([5.0])["p99"] == 5.0


# ---------------------------------------------------------------------------- Foxglove


def test_the_foxglove_view_streams_the_scene_and_takes_a_gain_change():
    pytest.importorskip("foxglove", reason="the [live] extra (foxglove-sdk) is not installed")
    tornado_ws = pytest.importorskip("tornado.websocket")
    from formation.live_foxglove import FoxgloveView, foxglove_refusal
    from formation.metrics import formation_error

    sc = five()
    eng = build_live_engine(sc)
    loop = CentralLoop(eng)
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        assert "in use" in foxglove_refusal(port)
    view = FoxgloveView(eng, port)
    view.attach(loop)
    fake = FakeRobots(eng)
    go = threading.Event()

    def drive():  # the live loop, with the stand-in robots as the plant, 60 samples
        go.wait(20)
        for k in range(60):
            sig = loop.sample(k, fake.measured(k))
            v, w = loop.commands(sig)
            fake.t[:] = 0.0
            fake.twist[:] = np.stack([v, w], axis=1)
            fake.advance(eng.period)
            view(k, loop, sig)
            time.sleep(0.005)

    async def client():
        ws = await tornado_ws.websocket_connect(f"ws://127.0.0.1:{port}",
                                                subprotocols=["foxglove.sdk.v1"])
        chans, seen, errors, params = {}, {}, [], {}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and "end" not in params:
            msg = await asyncio.wait_for(ws.read_message(), 30)
            if isinstance(msg, str):
                d = json.loads(msg)
                if d["op"] == "advertise":
                    for c in d["channels"]:
                        chans[c["id"]] = c
                    ws.write_message(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": cid, "channelId": cid} for cid in chans]}))
                    if "get" not in params:
                        ws.write_message(json.dumps({"op": "getParameters",
                                                     "parameterNames": [], "id": "get"}))
                elif d["op"] == "parameterValues" and d.get("id"):
                    params[d["id"]] = {p["name"]: p["value"] for p in d["parameters"]}
                    if d["id"] == "get":  # one good change and one the scenario refuses
                        ws.write_message(json.dumps({"op": "setParameters", "id": "set",
                                                     "parameters": [{"name": "k1",
                                                                     "value": 0.75}]}))
                        ws.write_message(json.dumps({"op": "setParameters", "id": "bad",
                                                     "parameters": [{"name": "k2",
                                                                     "value": -1.0}]}))
                    elif d["id"] == "bad":
                        go.set()  # both are pending: the loop starts
            else:
                assert msg[0] == 1  # message data: opcode, subscription id, time, payload
                topic = chans[struct.unpack("<I", msg[1:5])[0]]["topic"]
                seen[topic] = seen.get(topic, 0) + 1
                if topic == "/errors":
                    errors.append(json.loads(msg[13:]))
                    if len(errors) == 40:
                        ws.write_message(json.dumps({"op": "getParameters",
                                                     "parameterNames": [], "id": "end"}))
                elif seen[topic] == 1:
                    assert b"robot/r3" in msg and b"obstacle/0" in msg
        ws.close()
        return chans, seen, errors, params

    th = threading.Thread(target=drive)
    th.start()
    try:
        chans, seen, errors, params = asyncio.run(client())
    finally:
        go.set()
        th.join(30)
        view.close()
    topics = {c["topic"]: c for c in chans.values()}
    assert topics["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert topics["/errors"]["encoding"] == "json" and seen["/scene"] > 10
    assert params["get"] == {"k1": 1.5, "k2": 2.0, "alpha": 10.0}
    # each /errors message: |s - s_r + q| at the pose the controller read
    e = errors[5]
    k = e["sample"]
    ref = eng.reference(k * eng.period)
    X = loop.states[k]
    i = loop.names.index("r4")
    ix = eng.layout.index
    assert e["r4"]["error"] == pytest.approx(float(formation_error(
        X[ix["x"][i]], X[ix["y"][i]], ref[0], ref[1], sc.robot("r4").offset)), abs=1e-12)
    # k1 = 0.75 applied from sample 1 on (both changes were pending at sample 0); k2 = -1
    # refused, each on its own
    assert view.changes == [{"sample": 1, "t": eng.period, "k1": 0.75}]
    assert loop.eng.formation.scenario.k1 == 0.75 and loop.eng.formation.scenario.k2 == 2.0
    assert params["end"] == {"k1": 0.75, "k2": 2.0, "alpha": 10.0}
    # and the law ran with k1 = 0.75 from sample 1: the same samples on a loop built with it
    poses = [loop.states[k][[ix["x"], ix["y"], ix["theta"]]].T for k in range(3)]
    redo, plain = CentralLoop(build_live_engine(sc)), CentralLoop(build_live_engine(sc))
    for k in range(3):
        if k == 1:
            redo.retune(build_live_engine(sc.replace(k1=0.75)))
        redo.sample(k, poses[k])
        plain.sample(k, poses[k])
    assert np.abs(redo.signals[2] - loop.signals[2]).max() < 1e-12
    assert np.abs(plain.signals[2] - loop.signals[2]).max() > 1e-6  # k1 made a difference


def test_run_with_foxglove_streams_the_sampled_run_itself(tmp_path, capsys):
    pytest.importorskip("foxglove", reason="the [live] extra (foxglove-sdk) is not installed")
    import socket

    from formation.cli import main

    sc = tmp_path / "five.toml"
    sc.write_text(five_toml())
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["run", str(sc), "--foxglove", str(port), "--out", str(tmp_path / "fx"),
                 "--quiet", "--no-plots"]) == 0
    assert main(["run", str(sc), "--engine", "fused", "--out", str(tmp_path / "plain"),
                 "--quiet", "--no-plots"]) == 0
    a = np.genfromtxt(tmp_path / "fx" / "trajectory.csv", delimiter=",", names=True)
    b = np.genfromtxt(tmp_path / "plain" / "trajectory.csv", delimiter=",", names=True)
    assert a.shape == b.shape and a.dtype.names == b.dtype.names
    for col in a.dtype.names:
        assert np.all(np.abs(a[col] - b[col]) <= 1e-9 * np.maximum(1, np.abs(b[col]))), col
    m = json.loads((tmp_path / "fx" / "metrics.json").read_text())
    assert m["complete"] and m["foxglove_parameter_changes"] == []
    code = main(["run", "--foxglove", str(port), "--out", str(tmp_path / "no")])
    assert code == 2 and "needs a sampled scenario" in capsys.readouterr().err
