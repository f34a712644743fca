"""The live loop's own cost per sample at N = 5, 50 and 500 robots, against the period.

``formation-sim live --lockstep`` (centralized: one node for every robot) against
``formation-sim fake-robots --lockstep`` in another process, over loopback DDS in a ROS 2
domain of their own, for a few seconds of scenario time. The scenarios are the benchmark's
binary-tree grid (:func:`benchmarks.cases.grid_scenario`) sampled at 50 Hz (period 20 ms),
with the CBF safety filter of benchmarks/run.py's CBF cases (1.8 m spacing, bodies of 0.3 m,
alpha = 5/s, sensing range 2 m: each robot's grid neighbours are in its QP) and without it
(``avoidance = "none"``, the same grid). Per sample, p50 and p99:

- **compute** (the node's ``compute_ms``, from its run folder's ``metrics.json``): from the
  moment sample k's odometry of every robot is in hand until its N commands are published:
  the controller step plus the node's own work around it (the N poses into the state, N
  twists published);
- **lockstep cycle** (the node's ``interval_ms``): from one sample's start to the next:
  compute, plus the fake robots' process taking the N commands, moving its robots one period
  and publishing N odometry messages, plus the node taking them in. It is the rate the
  lockstep exchange reaches, not the controller's own cost;
- **controller step**: the law alone (``CentralLoop.sample`` and the twists), replayed in this
  process without ROS on the poses the node read (``live_samples.csv``); the replay sends
  the node's twists again (the largest difference is printed), so it is the same
  computation, timed apart from the node's ROS work;
- **compute p50 / period**: below 1, the node's work per sample fits in the 20 ms period on
  this machine, with the rest of the period left to the network and the robots.

Each run is one pair of processes; its start-up (imports, build, DDS discovery of 2 N
topics each way) is outside the figures. N = 500 runs fewer samples, with the CBF only
(``CASES``): its lockstep cycle is about a second here.

Usage::

    .venv/bin/python benchmarks/live_bench.py           # N = 5, 50, 500 (about 3 minutes)
    .venv/bin/python benchmarks/live_bench.py --quick   # N = 5 and 50 with the CBF, shorter
    .venv/bin/python benchmarks/live_bench.py --n500-without-cbf   # N = 500 without it too

Needs rclpy (the ``[ros]`` extra); without it the script says so and exits 0. Both
processes get ``ROS_DOMAIN_ID`` (the environment's, or one of 97-101 from the process id,
outside the tests' 12-96), ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a writable
``ROS_LOG_DIR`` in a temporary folder.
"""

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

__all__ = ["CASES", "QUICK_CASES", "N500_WITHOUT_CBF", "PERIOD_MS", "available", "write_case",
           "run_pair", "replay", "measure", "table", "notes", "main"]

#: (robots, scenario seconds, with the CBF) of the full run. N = 500 runs 31 samples, with
#: the CBF only: its lockstep cycle is 0.7-1.3 s here, and each of its runs took 40-75 s,
#: start-up included (``--n500-without-cbf`` adds the run without the CBF).
CASES = ((5, 4.0, True), (5, 4.0, False), (50, 2.0, True), (50, 2.0, False), (500, 0.6, True))
#: The run at N = 500 without the CBF (``--n500-without-cbf``).
N500_WITHOUT_CBF = (500, 0.6, False)
#: The smaller variant (``--quick``).
QUICK_CASES = ((5, 2.0, True), (50, 1.0, True))
#: The scenarios' control rate (Hz) and period (ms).
RATE = 50.0
PERIOD_MS = 1e3 / RATE
#: The CBF of benchmarks/run.py's CBF cases.
CBF = dict(avoidance="cbf", alpha=5.0, sensing_range=2.0)
SPACING, BODY = 1.8, 0.3


def available():
    """None if rclpy and the message packages import, else why not (one line, naming the
    ``[ros]`` extra and the system-ROS alternative)."""
    from formation.live_ros import load_rclpy
    from formation.refusal import MissingExtra

    try:
        load_rclpy("benchmarks/live_bench.py")
    except MissingExtra as exc:
        return str(exc)
    return None


def write_case(n, folder, t_final, cbf=True):
    """The N-robot case as ``folder/live_<n>[_cbf].toml``; its path."""
    from benchmarks.cases import grid_scenario
    from graphs.writer import write_scenario

    safety = CBF if cbf else dict(avoidance="none")
    _, sc = grid_scenario(n, "binary_tree", 0, t_final, rate=RATE, max_wheel_speed=40.0,
                          P="paper", spacing=SPACING, body_radius=BODY, safety=safety)
    path = os.path.join(folder, f"live_{n}{'_cbf' if cbf else ''}.toml")
    write_scenario(sc, path)
    return path


def _domain():
    if os.environ.get("ROS_DOMAIN_ID"):
        return int(os.environ["ROS_DOMAIN_ID"])
    return 97 + os.getpid() % 5


def _env(folder, domain):
    return dict(os.environ, ROS_DOMAIN_ID=str(domain),
                ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                ROS_LOG_DIR=os.path.join(folder, "roslog"), PYTHONPATH=str(ROOT),
                MPLBACKEND="Agg", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                MKL_NUM_THREADS="1")


def _last_line(text, default):
    lines = [ln for ln in text.strip().splitlines() if "warning:" not in ln]
    return lines[-1] if lines else default


def run_pair(path, out, env, timeout=300.0, wait=120.0):
    """``fake-robots --lockstep`` and ``live --lockstep --out out`` of ``path``; the ``live``
    section of the run folder's ``metrics.json`` plus ``seconds`` (the live process's wall
    time) and ``code`` (its exit code), or ``{"error": ...}``. ``wait`` (s): how long the
    node waits for the robots' first odometry (``live --wait``); ``timeout`` (s): for the
    whole live process."""
    cli = [sys.executable, "-m", "formation.cli"]
    err = open(out + ".fake.err", "w+")
    fake = subprocess.Popen(cli + ["fake-robots", path, "--lockstep", "--quiet"], env=env,
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err, text=True)
    try:
        t0 = time.perf_counter()
        live = subprocess.run(cli + ["live", path, "--lockstep", "--out", out, "--quiet",
                                     "--no-plots", "--wait", str(wait)], env=env, cwd=ROOT,
                              capture_output=True, text=True, timeout=timeout)
        seconds = time.perf_counter() - t0
    except subprocess.TimeoutExpired:
        return {"error": f"live did not finish within {timeout:g} s"}
    finally:
        if fake.poll() is None:
            fake.send_signal(signal.SIGTERM)
        try:
            fake.wait(timeout=30)
        except subprocess.TimeoutExpired:
            fake.kill()
            fake.wait()
        err.seek(0)
        fake_err = err.read()
        err.close()
    metrics = os.path.join(out, "metrics.json")
    if not os.path.exists(metrics):
        why = _last_line(live.stderr, f"exit {live.returncode}")
        fake_why = _last_line(fake_err, "")
        return {"error": f"no run folder (live exit {live.returncode}): {why}"
                         + (f"; fake-robots: {fake_why}" if fake_why else "")}
    with open(metrics) as fh:
        doc = json.load(fh)["live"]
    doc.update(seconds=seconds, code=live.returncode)
    return doc


def replay(path, out):
    """The controller step alone, sample by sample, on the poses the live run read.

    A new :class:`formation.live.CentralLoop` of the scenario at ``path`` (warmed up as the
    node warms its own) runs every sample of ``out/live_samples.csv`` on the poses recorded
    there, in this process and without ROS: ``{"step_ms": percentiles, "agree": the largest
    difference from the twists the node sent}``. The step is deterministic, so it computes
    what the node computed (``agree`` shows it), and its time is the law's own share of the
    node's compute time.
    """
    import numpy as np

    from formation.live import CentralLoop, build_live_engine, percentiles
    from graphs.scenario import load_scenario

    with warnings.catch_warnings():  # the Lemma 1 warning: the live node has printed it
        warnings.simplefilter("ignore")
        eng = build_live_engine(load_scenario(path))
    loop = CentralLoop(eng)
    loop.warm_up()
    csv = os.path.join(out, "live_samples.csv")
    with open(csv) as fh:
        names = fh.readline().strip().split(",")
    data = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2)
    col = {c: j for j, c in enumerate(names)}
    cols = lambda leaf: [col[f"{r}.{leaf}"] for r in loop.names]  # noqa: E731
    poses = np.stack([data[:, cols(c)] for c in ("x", "y", "theta")], axis=2)  # (K, N, 3)
    sent = np.stack([data[:, cols("v")], data[:, cols("omega")]], axis=2)
    times, agree = [], 0.0
    for k in range(data.shape[0]):
        t0 = time.perf_counter()
        v, w = loop.commands(loop.sample(k, poses[k]))
        times.append(time.perf_counter() - t0)
        agree = max(agree, float(np.abs(np.stack([v, w], axis=1) - sent[k]).max()))
    return {"step_ms": percentiles(times, 1e3), "agree": agree}


def measure(cases=CASES, folder=None):
    """Run every case once: ``[(n, t_final, cbf, result of run_pair)]``."""
    own = folder is None
    folder = tempfile.mkdtemp(prefix="live_bench_") if own else folder
    env = _env(folder, _domain())
    rows = []
    try:
        for n, t_final, cbf in cases:
            path = write_case(n, folder, t_final, cbf)
            out = os.path.join(folder, f"out_{n}{'_cbf' if cbf else ''}")
            r = run_pair(path, out, env)
            if "error" not in r:
                r.update(replay(path, out))
            rows.append((n, t_final, cbf, r))
    finally:
        if own:
            shutil.rmtree(folder, ignore_errors=True)
    return rows


def _ms(d):
    return "-" if not d else f"{d['p50']:.1f} / {d['p99']:.1f}"


def table(rows):
    """The Markdown table of :func:`measure`'s rows (ms, p50 / p99)."""
    lines = ["| N | CBF | samples | controller step (ms) | compute: odometry in to commands out "
             "(ms) | lockstep cycle (ms) | compute p50 / period |",
             "|---|---|---|---|---|---|---|"]
    for n, t_final, cbf, r in rows:
        head = f"| {n} | {'yes' if cbf else 'no'} |"
        if "error" in r:
            lines.append(f"{head} - | error: {r['error']} | | | |")
            continue
        c = r["compute_ms"]
        ratio = "-" if not c else f"{c['p50'] / r['period_ms']:.2f}"
        lines.append(f"{head} {r['samples']} ({t_final:g} s) | {_ms(r.get('step_ms'))} | "
                     f"{_ms(c)} | {_ms(r['interval_ms'])} | {ratio} |")
    return "\n".join(lines)


def notes(rows):
    """One line per run: how it ended, its process's wall time, the replay's agreement."""
    out = []
    for n, t_final, cbf, r in rows:
        what = f"N = {n}, {'CBF' if cbf else 'no CBF'}"
        if "error" in r:
            out.append(f"- {what}: {r['error']}")
            continue
        out.append(f"- {what}: {r['stop']['message']} (exit {r['code']}), live process "
                   f"{r['seconds']:.0f} s in all; the replayed step's twists differ from the "
                   f"node's by {r['agree']:.1e} at most")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 5 and 50 only, shorter")
    ap.add_argument("--n500-without-cbf", action="store_true",
                    help="also N = 500 without the CBF (about a minute more)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    why = available()
    if why:
        print(f"live_bench: skipped: {why}")
        return 0
    t0 = time.perf_counter()
    cases = QUICK_CASES if args.quick else CASES
    rows = measure(cases + ((N500_WITHOUT_CBF,) if args.n500_without_cbf else ()))
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(table(rows))
        print("\n".join(notes(rows)))
    print(f"\nperiod {PERIOD_MS:g} ms ({RATE:g} Hz); measured under load (load average "
          f"{os.getloadavg()[0]:.2f}); {time.perf_counter() - t0:.0f} s in all")
    return 0 if all("error" not in r for *_, r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
