"""formation-sim live and fake-robots over real DDS between processes on this machine.

Each test has its own ROS_DOMAIN_ID (0-101), discovery on the loopback only
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), ROS_PYTHON_CHECK_FIELDS=1 (an int
in a float field raises instead of arriving as 5e-324) and a writable
ROS_LOG_DIR. Every wait has a timeout, and every process started is killed
at the end, so a hung node fails its test instead of hanging the suite.
Without rclpy (the [ros] extra) the module is skipped, and pytest reports it.
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy (the [ros] extra: Linux x86_64 wheels, or a "
                            "system ROS 2) is not installed")

from blocks.robot import body_velocity  # noqa: E402
from formation.cli import main  # noqa: E402
from formation.live import LiveSettings, RobotLoop, build_live_engine  # noqa: E402
from formation.live_ros import run_robot  # noqa: E402
from graphs.scenario import load_scenario  # noqa: E402

from test_live_loops import five_toml, reference_run  # noqa: E402

# rclpy's first node imports lark, which imports two deprecated modules of the standard library
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")
ROOT = Path(__file__).resolve().parents[2]
WAIT = 60  # s: the longest any one step of a test may take before it fails


def _domains():
    """Domain ids for this pytest process: 5 of them in 12..96, apart from another run's."""
    base = 12 + 5 * (os.getpid() % 17)
    return iter(range(base, base + 5))


DOMAINS = _domains()


@pytest.fixture
def ros(tmp_path, monkeypatch):
    """This test's ROS 2 environment (its own domain), and a way to start processes in it."""
    env = {"ROS_DOMAIN_ID": str(next(DOMAINS)), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_PYTHON_CHECK_FIELDS": "1", "ROS_LOG_DIR": str(tmp_path / "roslog")}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    full = {**os.environ, **env, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    procs = []

    class Ros:
        domain = int(env["ROS_DOMAIN_ID"])

        @staticmethod
        def start(*args):
            p = subprocess.Popen([sys.executable, "-m", "formation.cli", *args], env=full,
                                 cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True)
            procs.append(p)
            return p

    yield Ros
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=WAIT)


def _scenario(tmp_path, extra=""):
    path = tmp_path / "five.toml"
    path.write_text(five_toml(extra=extra))
    return str(path)


def _read(path):
    return np.genfromtxt(path, delimiter=",", names=True, deletechars="")


class Listener:
    """An independent subscriber in this process: every twist on the given topics, with the
    time it arrived."""

    def __init__(self, domain, topics, stamped=False):
        from geometry_msgs.msg import Twist, TwistStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("listener", context=self.ctx)
        self.got = {t: [] for t in topics}
        kind = TwistStamped if stamped else Twist
        for t in topics:
            self.node.create_subscription(kind, t, lambda m, t=t: self.got[t].append(
                (time.monotonic(), m)), 100)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self.stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def wait(self, ready, timeout=WAIT):
        end = time.monotonic() + timeout
        while not ready():
            assert time.monotonic() < end, "timed out"
            time.sleep(0.02)

    def close(self):
        self.stop.set()
        self.thread.join(5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _samples_agree(samples, eng, X, Y, robots, noise=None):
    """live_samples.csv against the sampled engine's run: the pose read at each sample (the
    true one, plus the noise the sensor adds) and the twist sent, (2) of its wheels."""
    lab = eng.output_labels
    ix = eng.layout.index
    k = samples["k"].astype(int)
    assert np.array_equal(k, np.arange(Y.shape[1]))
    for r in robots:
        i = eng.layout.names.index(r)
        spec = eng.formation.scenario.robot(r)
        nz = np.zeros((k.size, 3)) if noise is None else noise[:, i, :]
        for c, s in enumerate(("x", "y", "theta")):
            assert np.abs(samples[f"{r}.{s}"] - (X[ix[s][i], :k.size] + nz[:, c])).max() < 1e-9
        v, w = body_velocity(Y[lab.index(f"{r}_w_r")], Y[lab.index(f"{r}_w_l")],
                             spec.wheel_radius, spec.half_axle)
        assert np.abs(samples[f"{r}.v"] - v).max() < 1e-9
        assert np.abs(samples[f"{r}.omega"] - w).max() < 1e-9


def test_lockstep_live_is_formation_sim_run_centralized(ros, tmp_path):
    sc = _scenario(tmp_path)
    fake = ros.start("fake-robots", sc, "--lockstep", "--quiet")
    out = tmp_path / "live"
    assert main(["live", sc, "--lockstep", "--out", str(out), "--quiet", "--no-plots",
                 "--wait", str(WAIT)]) == 0
    fake.send_signal(signal.SIGTERM)
    assert fake.wait(WAIT) == 0
    eng, X, Y, n = reference_run(load_scenario(sc))
    _samples_agree(_read(out / "live_samples.csv"), eng, X, Y, eng.layout.names)
    # the run folder against formation-sim run's, at the common times (both CSVs hold 10
    # significant digits)
    assert main(["run", sc, "--engine", "fused", "--out", str(tmp_path / "run"), "--quiet",
                 "--no-plots"]) == 0
    a, b = _read(out / "trajectory.csv"), _read(tmp_path / "run" / "trajectory.csv")
    assert a.dtype.names == b.dtype.names and a.size == n
    common = [(i, int(np.argmin(np.abs(b["t"] - t)))) for i, t in enumerate(a["t"])
              if np.abs(b["t"] - t).min() < 1e-9]
    assert len(common) == 16  # every 0.1 s of 1.5 s (samples 0.02 s, rows 0.05 s apart)
    ia, ib = map(list, zip(*common))
    for col in a.dtype.names:
        assert np.all(np.abs(a[col][ia] - b[col][ib]) <= 1e-9 * np.maximum(1, np.abs(b[col][ib])))
    import json

    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"] == "live" and m["complete"] and m["live"]["stop"]["reason"] == "complete"
    assert m["live"]["samples"] == n and m["live"]["mode"] == "lockstep"


def test_lockstep_live_is_formation_sim_run_distributed(ros, tmp_path):
    """One node per robot, exchanging m and s_bar over DDS; fake-robots adds the scenario's
    noise to the odometry, which the sampled engine's sensor adds. r1's node is the CLI in
    its own process, the others run in this one (a context each)."""
    sc = _scenario(tmp_path, extra="[noise]\npose_std = [0.01, 0.01, 0.005]\nseed = 3")
    fake = ros.start("fake-robots", sc, "--lockstep", "--noise", "--quiet")
    node1 = ros.start("live", sc, "--lockstep", "--robot", "r1", "--out", "r1", "--quiet",
                      "--wait", str(WAIT))
    scenario = load_scenario(sc)
    n = reference_run(scenario)[3]
    loops, outcomes = {}, {}

    def node(r):
        loops[r] = RobotLoop(build_live_engine(scenario), r)
        outcomes[r] = run_robot(loops[r], LiveSettings(), n_samples=n, lockstep=True,
                                wait=WAIT, domain_id=ros.domain)

    threads = [threading.Thread(target=node, args=(r,)) for r in ("r2", "r3", "r4", "r5")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(2 * WAIT)
    assert node1.wait(WAIT) == 0, node1.communicate()[1]
    fake.send_signal(signal.SIGTERM)
    assert fake.wait(WAIT) == 0
    assert {r: o.stop.reason for r, o in outcomes.items()} == dict.fromkeys(loops, "complete")
    eng, X, Y, n = reference_run(scenario)
    noise = eng.noise(n)
    _samples_agree(_read(tmp_path / "r1" / "live_samples.csv"), eng, X, Y, ["r1"], noise)
    from formation.live import samples_table

    for r, loop in loops.items():
        names, data = samples_table(loop)
        tab = np.rec.fromarrays(data.T, names=names)
        _samples_agree(tab, eng, X, Y, [r], noise)


def test_real_time_commands_at_the_rate_and_a_silent_robot_stops_everyone(ros, tmp_path):
    """50 Hz for a few seconds: an independent subscriber counts the commands. Then the
    fake robots are killed: live sends zero twists and exits 3 within odom_timeout plus one
    period, naming the robot."""
    sc = _scenario(tmp_path)
    fake = ros.start("fake-robots", sc, "--quiet")
    topics = [f"/r{i}/cmd_vel" for i in range(1, 6)]
    lis = Listener(ros.domain, topics)
    try:
        timeout = 0.4
        live = ros.start("live", sc, "--t-final", "60", "--odom-timeout", str(timeout),
                         "--out", "rt", "--no-plots", "--wait", str(WAIT))
        lis.wait(lambda: all(lis.got[t] for t in topics))
        t0 = time.monotonic()
        time.sleep(2.0)
        counts = [sum(1 for at, _ in lis.got[t] if t0 <= at < t0 + 2.0) for t in topics]
        assert min(counts) >= 80 and max(counts) <= 105, counts  # 100 at 50 Hz
        assert live.poll() is None
        fake.send_signal(signal.SIGTERM)  # killed: it sends nothing more
        killed = time.monotonic()
        fake.wait(WAIT)
        assert live.wait(WAIT) == 3
        lis.wait(lambda: all(lis.got[t][-1][1].linear.x == 0.0 for t in topics), 5)
        _, err = live.communicate(timeout=WAIT)
    finally:
        lis.close()
    assert "went silent" in err and "zero twists sent to every robot" in err, err
    # the zeros arrive within odom_timeout + one period of the kill, with 0.3 s for the
    # processes to be scheduled on a loaded machine
    took = max(lis.got[t][-1][0] for t in topics) - killed
    assert took < timeout + 0.02 + 0.3, took
    for t in topics:
        last = lis.got[t][-1][1]
        assert last.linear.x == 0.0 and last.angular.z == 0.0
        assert any(m.linear.x != 0.0 for _, m in lis.got[t])  # it did drive before
    import json

    m = json.loads((tmp_path / "rt" / "metrics.json").read_text())
    st = m["live"]
    assert st["stop"]["reason"] == "stale" and st["stop"]["robot"] in {f"r{i}" for i in range(1, 6)}
    assert st["mode"] == "real time" and st["samples"] > 100 and not m["complete"]
    assert {"p50", "p99", "max"} <= set(st["jitter_ms"]) and set(st["odom_age_ms"]) == \
        {f"r{i}" for i in range(1, 6)}


def test_twist_stamped_namespaces_and_sigint(ros, tmp_path):
    sc = _scenario(tmp_path)
    ns = ["--namespace", "fleet", "--cmd-vel", "twist_stamped"]
    fake = ros.start("fake-robots", sc, *ns, "--quiet")
    topics = [f"/fleet/r{i}/cmd_vel" for i in (1, 4)]
    lis = Listener(ros.domain, topics, stamped=True)
    try:
        live = ros.start("live", sc, *ns, "--t-final", "60", "--odom-timeout", "0.5",
                         "--wait", str(WAIT))
        lis.wait(lambda: all(len(lis.got[t]) > 20 for t in topics))
        live.send_signal(signal.SIGINT)
        assert live.wait(WAIT) == 0
        lis.wait(lambda: all(lis.got[t][-1][1].twist.linear.x == 0.0 for t in topics), 5)
        out, err = live.communicate(timeout=WAIT)
    finally:
        lis.close()
        fake.send_signal(signal.SIGTERM)
    assert fake.wait(WAIT) == 0
    assert "stopped by SIGINT" in err and "zero twists sent to every robot" in err, err
    for t in topics:
        msgs = [m for _, m in lis.got[t]]
        stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs]
        assert np.all(np.diff(stamps) >= 0) and stamps[-1] > 1e9  # ROS time, in order
        assert any(m.twist.linear.x != 0.0 for m in msgs)
        assert msgs[-1].twist.linear.x == 0.0 and msgs[-1].twist.angular.z == 0.0


# ---------------------------------------------------------------------------- refusals


def _refused(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and err.startswith("formation-sim: "), err
    return err


def test_refusals_in_one_line(tmp_path, capsys):
    sc = _scenario(tmp_path)
    assert "needs a sampled scenario" in _refused(capsys, ["live", str(ROOT / "graphs" /
                                                                       "scenarios" / "paper.toml")])
    assert "'r9' is not a robot" in _refused(capsys, ["live", sc, "--robot", "r9", "--lockstep"])
    assert "--robot in real time needs --start" in _refused(capsys, ["live", sc, "--robot", "r1"])
    err = _refused(capsys, ["live", sc, "--namespace", "my fleet"])
    assert "live.namespace" in err and "'/my fleet/r1/odom'" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(five_toml() + '\n[live]\ncmd_vell = "twist"\n')
    assert "live.cmd_vell: unknown key" in _refused(capsys, ["live", str(bad)])
    assert "did you mean `cmd_vel`" in _refused(capsys, ["fake-robots", str(bad)])
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        try:
            import foxglove  # noqa: F401
        except ImportError:  # the [live] extra: its refusal names it instead
            assert "[live] extra" in _refused(capsys, ["live", sc, "--foxglove", str(port)])
        else:
            assert f"port {port} is in use" in _refused(capsys, ["live", sc, "--foxglove",
                                                                 str(port)])
    assert not (tmp_path / "out").exists()


def test_live_without_rclpy_is_refused_naming_the_extra_and_system_ros(tmp_path):
    """rclpy made unimportable in a fresh interpreter: one line, exit 2."""
    sc = _scenario(tmp_path)
    code = ("import sys\n"
            "class B:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.partition('.')[0] in ('rclpy', 'geometry_msgs', 'nav_msgs'):\n"
            "            raise ModuleNotFoundError(name, name=name)\n"
            "sys.meta_path.insert(0, B())\n"
            "from formation.cli import main\n"
            f"raise SystemExit(main(['live', {sc!r}]))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=WAIT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2
    assert p.stderr.splitlines() == [
        "formation-sim: formation-sim live needs rclpy: pip install 'formation-tf[ros]' (rclpy "
        "wheels, Linux x86_64) or source a system ROS 2 (Humble or later) before running"]
