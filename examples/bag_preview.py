"""A run as a ROS 2 bag, drawn back from the bag's own messages (what a 3D panel would show).

The paper's scenario (Section 4, two obstacles) runs with ``formation-sim run
--bag``, which writes ``rosbag2/`` beside the run (``formation/rosbag.py``).
This script then reads *only the bag* (rosbags' reader, the ROS 2 Humble
types) and draws, in the ``map`` frame seen from above:

- ``/obstacles``: each obstacle's opaque CYLINDER of r_o and the translucent
  one of R_o (the markers' own centres, radii and colours);
- ``/<robot>/odom``: the robots' paths, and their poses at the end (arrows
  from the odometry quaternions);
- ``/formation/reference``: the reference s_r, dashed; ``/<robot>/target``:
  s_r - q_i at the end, as crosses;
- ``/formation/graph``: the LINE_LIST arrows of the digraph at a few instants
  (robot to robot in blue, from the reference to the pinned robot in green);

and, on the right, ``/formation/error`` against the messages' time stamps
(Foxglove's Plot panel on ``/formation/error.data[i]``).

Run: python examples/bag_preview.py [OUT_DIR]     (default: writes docs/bag_preview.png)
"""

import math
import os
import pathlib
import sys
import tempfile

from _common import out_path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from formation.cli import main as formation_sim

HERE = pathlib.Path(__file__).resolve().parent
FIGURE = "bag_preview.png"
#: Long enough to pass both obstacles of the default scenario.
T_FINAL = 45.0
#: Instants (s) at which the graph markers are drawn.
GRAPH_AT = (0.0, 15.0, 30.0, 45.0)


def read_bag(path):
    """``{topic: [(seconds since the first message, message)]}`` of the bag at ``path``."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    out = {}
    with Reader(path) as reader:
        t0 = reader.start_time
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append(((stamp - t0) * 1e-9,
                                                   ts.deserialize_cdr(raw, conn.msgtype)))
    return out


def _yaw(q):
    return 2.0 * math.atan2(q.z, q.w)


def _rgba(c):
    return (c.r, c.g, c.b, c.a)


def figure(bag, path, graph_at=GRAPH_AT):
    """Draw the scene and the errors from ``bag`` (what :func:`read_bag` returns) into ``path``."""
    robots = sorted(t.split("/")[1] for t in bag if t.endswith("/odom"))
    fig, (ax, ax_err) = plt.subplots(1, 2, figsize=(13, 5.2), width_ratios=(1.6, 1))
    for _, msg in bag["/obstacles"]:
        for m in msg.markers:  # CYLINDER: scale.x is the diameter
            ax.add_patch(plt.Circle((m.pose.position.x, m.pose.position.y), 0.5 * m.scale.x,
                                    color=_rgba(m.color), lw=0, zorder=1))
    ref = np.array([(m.pose.position.x, m.pose.position.y) for _, m in bag["/formation/reference"]])
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.9, label="/formation/reference")
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colors = [cycle[k % len(cycle)] for k in (1, 3, 4, 5, 6, 7, 8, 9)]  # not the graph's blue, green
    for i, name in enumerate(robots):
        odom = [m for _, m in bag[f"/{name}/odom"]]
        xy = np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for m in odom])
        ax.plot(xy[:, 0], xy[:, 1], color=colors[i], lw=1.3, label=f"/{name}/odom")
        end = odom[-1].pose.pose
        th = _yaw(end.orientation)
        ax.annotate("", xy=(end.position.x + 1.5 * math.cos(th), end.position.y + 1.5 * math.sin(th)),
                    xytext=(end.position.x, end.position.y),
                    arrowprops={"arrowstyle": "-|>", "color": colors[i], "lw": 1.5})
        tgt = bag[f"/{name}/target"][-1][1].pose.position
        ax.plot(tgt.x, tgt.y, "x", color=colors[i], ms=8, mew=2)
    times = np.array([t for t, _ in bag["/formation/graph"]])
    for when in graph_at:
        k = int(np.argmin(np.abs(times - when)))
        for m in bag["/formation/graph"][k][1].markers:  # LINE_LIST: point pairs
            segs = [[(a.x, a.y), (b.x, b.y)] for a, b in zip(m.points[::2], m.points[1::2])]
            ax.add_collection(LineCollection(segs, colors=[_rgba(m.color)], lw=1.2, zorder=3))
    for m in bag["/formation/graph"][0][1].markers:
        ax.plot([], [], color=_rgba(m.color), label=f"/formation/graph, ns {m.ns}, at t = "
                + ", ".join(f"{g:g}" for g in graph_at) + " s")
    ax.set_aspect("equal")
    ax.set_xlabel("map x (m)")
    ax.set_ylabel("map y (m)")
    ax.set_title("the bag's markers and odometry, map frame from above")
    ax.legend(fontsize=7, loc="lower left")
    t_err = np.array([t for t, _ in bag["/formation/error"]])
    err = np.array([m.data for _, m in bag["/formation/error"]])
    for i, name in enumerate(robots):
        ax_err.plot(t_err, err[:, i], color=colors[i], label=f"/formation/error.data[{i}] ({name})")
    ax_err.set_yscale("log")
    ax_err.set_xlabel("t from the bag's start (s)")
    ax_err.set_ylabel("|s_i - s_r + q_i| (m)")
    ax_err.set_title("/formation/error")
    ax_err.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(out_dir=None, t_final=None):
    """Run the paper's scenario with ``--bag``, draw the figure from the bag; return (bag, numbers).

    ``out_dir`` None writes ``docs/bag_preview.png`` (the committed figure) and
    keeps the run in a temporary folder.
    """
    t_final = T_FINAL if t_final is None else float(t_final)
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = os.path.join(out_dir if out_dir is not None else tmp, "run")
        code = formation_sim(["run", "--out", run_dir, "--t-final", f"{t_final:g}", "--engine",
                              "fused", "--quiet", "--no-plots", "--bag"])
        if code != 0:
            raise RuntimeError(f"formation-sim run --bag exited with {code}")
        bag_dir = os.path.join(run_dir, "rosbag2")
        bag = read_bag(bag_dir)
    path = (os.path.join(HERE.parent, "docs", FIGURE) if out_dir is None
            else out_path(out_dir, FIGURE))
    figure(bag, path, graph_at=[g for g in GRAPH_AT if g <= t_final] or [t_final])
    numbers = {"figure": str(path), "messages": {t: len(v) for t, v in bag.items()},
               "obstacle_markers": len(bag["/obstacles"][0][1].markers)}
    return bag_dir, numbers


if __name__ == "__main__":
    _, numbers = main(*sys.argv[1:2])
    print(f"wrote {numbers['figure']} from {sum(numbers['messages'].values())} messages")
