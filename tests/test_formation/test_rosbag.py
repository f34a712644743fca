"""Runs as ROS 2 bags (formation.rosbag), read back with rosbags and with mcap + mcap-ros2-support.

The expected values are computed here from trajectory.csv (read with numpy, not
through the library) and scenario.toml, with the paper's formulas written out:
v = r (w_r + w_l) / 2, omega = r (w_r - w_l) / (2 b), the target s_r - q_i and
the error |s_i - s_r + q_i|.
"""

import csv
import hashlib
import math
import os
import sys
import tomllib
from collections import Counter

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML

from formation.cli import main
from formation.rosbag import BagError, write_bag
from formation.run_folder import RunFolder, read_run

START_NS = 1_700_000_000 * 10**9  # the default --start-time, 1.7e9 s
TS = get_typestore(Stores.ROS2_HUMBLE)


def _csv(run_dir):
    with open(run_dir / "trajectory.csv", newline="") as fh:
        header = next(csv.reader(fh))
    data = np.loadtxt(run_dir / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, k] for k, name in enumerate(header)}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A 2 s run of the paper's scenario (two obstacles), with --bag."""
    out = tmp_path_factory.mktemp("run")
    assert main(["run", "--out", str(out), "--t-final", "2", "--quiet", "--no-plots", "--bag"]) == 0
    return out


@pytest.fixture(scope="module")
def doc(run_dir):
    return tomllib.loads((run_dir / "scenario.toml").read_text())


@pytest.fixture(scope="module")
def rosbags_messages(run_dir):
    """{topic: [(log time, message)]}, read with rosbags."""
    out = {}
    with Reader(run_dir / "rosbag2") as reader:
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append((stamp, TS.deserialize_cdr(raw, conn.msgtype)))
    return out


@pytest.fixture(scope="module")
def mcap_messages(run_dir):
    """{topic: [(log time, message)]}, decoded by mcap_ros2 from the schemas in the file."""
    out, encodings = {}, set()
    with open(run_dir / "rosbag2" / "rosbag2.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            encodings.add((schema.encoding, channel.message_encoding))
            out.setdefault(channel.topic, []).append((message.log_time, msg))
    assert encodings == {("ros2msg", "cdr")}
    return out


def _robot_topics(names):
    return [f"/{n}/{s}" for n in names for s in ("odom", "wheel_speeds", "target")]


PER_ROW = ["/tf", "/formation/reference", "/formation/error", "/formation/graph"]


def test_metadata_is_what_ros2_bag_info_reads(run_dir, doc):
    meta = YAML(typ="safe").load((run_dir / "rosbag2" / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    rows = len(_csv(run_dir)["t"])
    names = [r["name"] for r in doc["robots"]]
    assert info["version"] == 8 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["rosbag2.mcap"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == START_NS
    assert info["duration"]["nanoseconds"] == 2 * 10**9
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    want = {t: rows for t in _robot_topics(names) + PER_ROW} | {"/obstacles": 1}
    assert counts == want
    assert info["message_count"] == sum(want.values())
    types = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"]
             for t in info["topics_with_message_count"]}
    assert types["/r1/odom"] == "nav_msgs/msg/Odometry" and types["/tf"] == "tf2_msgs/msg/TFMessage"
    assert types["/obstacles"] == "visualization_msgs/msg/MarkerArray"
    assert info["custom_data"]["formation.robots"] == ",".join(names)
    assert not [p for p in os.listdir(run_dir) if p.startswith(".")]  # no temporary folder left


@pytest.mark.parametrize("reader", ["rosbags_messages", "mcap_messages"])
def test_counts_and_stamps_equal_the_csv_rows(reader, request, run_dir, doc):
    msgs = request.getfixturevalue(reader)
    t = _csv(run_dir)["t"]
    want_ns = START_NS + np.rint(t * 1e9).astype(np.int64)
    for topic in _robot_topics([r["name"] for r in doc["robots"]]) + PER_ROW:
        assert len(msgs[topic]) == t.size, topic
        np.testing.assert_array_equal([s for s, _ in msgs[topic]], want_ns)
    assert len(msgs["/obstacles"]) == 1 and msgs["/obstacles"][0][0] == START_NS
    last = msgs["/r1/odom"][-1][1].header.stamp
    assert last.sec * 10**9 + last.nanosec == want_ns[-1]


@pytest.mark.parametrize("reader", ["rosbags_messages", "mcap_messages"])
def test_last_odom_pose_and_yaw_equal_the_csv(reader, request, run_dir, doc):
    msgs = request.getfixturevalue(reader)
    c = _csv(run_dir)
    for r in doc["robots"]:
        n = r["name"]
        odom = msgs[f"/{n}/odom"][-1][1]
        assert odom.header.frame_id == "map" and odom.child_frame_id == f"{n}/base_link"
        p, q = odom.pose.pose.position, odom.pose.pose.orientation
        assert abs(p.x - c[f"{n}.x"][-1]) <= 1e-9 and abs(p.y - c[f"{n}.y"][-1]) <= 1e-9
        assert p.z == 0.0 and q.x == 0.0 and q.y == 0.0
        assert abs(q.z**2 + q.w**2 - 1.0) < 1e-12
        yaw = 2.0 * math.atan2(q.z, q.w)
        d = math.remainder(yaw - c[f"{n}.theta"][-1], 2 * math.pi)
        assert abs(d) <= 1e-9
        assert len(odom.pose.covariance) == 36 and not np.any(odom.pose.covariance)
        assert len(odom.twist.covariance) == 36 and not np.any(odom.twist.covariance)


def test_twist_is_the_body_frame_velocity_of_the_wheels(rosbags_messages, run_dir, doc):
    """(2): v = r (w_r + w_l)/2 along the heading, omega = r (w_r - w_l)/(2 b)."""
    c = _csv(run_dir)
    for r in doc["robots"]:
        n, rad, b = r["name"], r["wheel_radius"], r["half_axle"]
        v = rad * (c[f"{n}.w_r"] + c[f"{n}.w_l"]) / 2
        w = rad * (c[f"{n}.w_r"] - c[f"{n}.w_l"]) / (2 * b)
        tw = [m.twist.twist for _, m in rosbags_messages[f"/{n}/odom"]]
        np.testing.assert_allclose([t.linear.x for t in tw], v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([t.angular.z for t in tw], w, rtol=1e-12, atol=1e-12)
        assert all(t.linear.y == 0 and t.linear.z == 0 and t.angular.x == 0 and t.angular.y == 0
                   for t in tw)
        assert np.ptp(v) > 0.1 and np.ptp(w) > 0.01  # not a trivial, constant motion
        js = [m for _, m in rosbags_messages[f"/{n}/wheel_speeds"]]
        assert all(list(m.name) == [f"{n}/wheel_right", f"{n}/wheel_left"] for m in js)
        np.testing.assert_array_equal([m.velocity for m in js],
                                      np.column_stack([c[f"{n}.w_r"], c[f"{n}.w_l"]]))


def test_reference_targets_errors_and_tf(mcap_messages, run_dir, doc):
    c = _csv(run_dir)
    leader = doc["graph"]["leader"]
    srx, sry, thr = c[f"{leader}.x"], c[f"{leader}.y"], c[f"{leader}.theta"]
    k = len(srx) // 2
    ref = mcap_messages["/formation/reference"][k][1]
    assert ref.header.frame_id == "map"
    assert ref.pose.position.x == srx[k] and ref.pose.position.y == sry[k]
    assert abs(2 * math.atan2(ref.pose.orientation.z, ref.pose.orientation.w) - thr[k]) < 1e-12
    err = mcap_messages["/formation/error"][k][1]
    assert [d.label for d in err.layout.dim] == ["robot"] and err.layout.dim[0].size == 2
    for i, r in enumerate(doc["robots"]):
        n, (qx, qy) = r["name"], r["offset"]
        tgt = mcap_messages[f"/{n}/target"][k][1].pose
        assert abs(tgt.position.x - (srx[k] - qx)) < 1e-12
        assert abs(tgt.position.y - (sry[k] - qy)) < 1e-12
        assert abs(2 * math.atan2(tgt.orientation.z, tgt.orientation.w) - thr[k]) < 1e-12
        e = math.sqrt((c[f"{n}.x"][k] - srx[k] + qx) ** 2 + (c[f"{n}.y"][k] - sry[k] + qy) ** 2)
        assert abs(err.data[i] - e) < 1e-12
    tf = mcap_messages["/tf"][k][1].transforms
    frames = {t.child_frame_id: t for t in tf}
    assert set(frames) == {"r1/base_link", "r2/base_link", leader}
    assert all(t.header.frame_id == "map" for t in tf)
    assert frames[leader].transform.translation.x == srx[k]
    assert frames["r2/base_link"].transform.translation.y == c["r2.y"][k]


def test_obstacle_markers_decode(mcap_messages, rosbags_messages, doc):
    for msgs in (mcap_messages, rosbags_messages):
        markers = msgs["/obstacles"][0][1].markers
        assert len(markers) == 2 * len(doc["obstacles"]) == 4
        for k, o in enumerate(doc["obstacles"]):
            inner = [m for m in markers if m.ns == "obstacles" and m.id == k]
            outer = [m for m in markers if m.ns == "influence" and m.id == k]
            assert len(inner) == len(outer) == 1
            for m, radius in ((inner[0], o["inner_radius"]), (outer[0], o["outer_radius"])):
                assert m.type == 3 and m.action == 0 and m.header.frame_id == "map"  # CYLINDER, ADD
                assert m.scale.x == m.scale.y == 2 * radius
                assert (m.pose.position.x, m.pose.position.y) == tuple(o["center"])
            assert inner[0].color.a == 1.0 and 0.0 < outer[0].color.a < 1.0


def test_graph_markers_are_the_digraph(mcap_messages, run_dir, doc):
    c = _csv(run_dir)
    leader = doc["graph"]["leader"]
    robot_edges = [(u, v) for u, v, *_ in doc["graph"]["edges"] if u != leader]
    pinned = [v for u, v, *_ in doc["graph"]["edges"] if u == leader]
    assert robot_edges and pinned
    k = -1
    markers = {m.ns: m for m in mcap_messages["/formation/graph"][k][1].markers}
    assert set(markers) == {"graph", "pinning"}
    for ns, edges in (("graph", [(f"{u}.x", f"{u}.y", f"{v}.x", f"{v}.y") for u, v in robot_edges]),
                      ("pinning", [(f"{leader}.x", f"{leader}.y", f"{v}.x", f"{v}.y")
                                   for v in pinned])):
        m = markers[ns]
        assert m.type == 5 and m.scale.x > 0  # LINE_LIST
        pts = [(p.x, p.y) for p in m.points]
        assert len(pts) == 6 * len(edges)  # the shaft and two head strokes per arrow
        for j, (ux, uy, vx, vy) in enumerate(edges):
            shaft = pts[6 * j: 6 * j + 2]
            assert shaft == [(c[ux][k], c[uy][k]), (c[vx][k], c[vy][k])]
            for a, b in (pts[6 * j + 2: 6 * j + 4], pts[6 * j + 4: 6 * j + 6]):
                assert a == (c[vx][k], c[vy][k])  # the head sits at the receiver ...
                back = np.subtract(b, a) @ np.subtract((c[ux][k], c[uy][k]), a)
                assert back > 0  # ... and points back along the shaft


def test_sqlite3_storage(run_dir, tmp_path, capsys):
    out = tmp_path / "sq"
    assert main(["export", str(run_dir), "--bag", "--storage", "sqlite3", "--out", str(out),
                 "--start-time", "1234.5"]) == 0
    assert sorted(os.listdir(out / "rosbag2")) == ["metadata.yaml", "rosbag2.db3"]
    rows = len(_csv(run_dir)["t"])
    counts, first = Counter(), {}
    meta = YAML(typ="safe").load((out / "rosbag2" / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["storage_identifier"] == "sqlite3"
    with Reader(out / "rosbag2") as reader:
        for conn, stamp, raw in reader.messages():
            counts[conn.topic] += 1
            msg = TS.deserialize_cdr(raw, conn.msgtype)
            first.setdefault(conn.topic, (stamp, msg))
    assert counts["/r2/odom"] == counts["/formation/graph"] == rows and counts["/obstacles"] == 1
    stamp, odom = first["/r1/odom"]
    assert stamp == 1234 * 10**9 + 500_000_000
    assert (odom.header.stamp.sec, odom.header.stamp.nanosec) == (1234, 500_000_000)
    assert "wrote" in capsys.readouterr().out


def _tree(path):
    return {os.path.relpath(os.path.join(d, f), path):
            hashlib.sha256(open(os.path.join(d, f), "rb").read()).hexdigest()
            for d, _, files in os.walk(path) for f in files}


def test_existing_output_is_refused(run_dir, capsys):
    before = _tree(run_dir)
    capsys.readouterr()
    assert main(["export", str(run_dir), "--bag"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "rosbag2" in err and "exists" in err
    assert _tree(run_dir) == before  # nothing overwritten, nothing added


def test_run_bag_refused_before_the_run(tmp_path, capsys):
    (tmp_path / "rosbag2").mkdir()
    assert main(["run", "--out", str(tmp_path), "--t-final", "1", "--quiet", "--no-plots",
                 "--bag"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--bag" in err and "exists" in err
    assert os.listdir(tmp_path) == ["rosbag2"] and not os.listdir(tmp_path / "rosbag2")


@pytest.mark.parametrize("argv,needle", [
    (["--start-time", "-1"], "--start-time"),
    (["--start-time", "nan"], "--start-time"),
    (["--start-time", "2147483647"], "int32"),  # + 2 s of run: past ROS time's int32 seconds
    ([], "--bag"),  # no format asked for
])
def test_bad_export_options_are_refused(run_dir, tmp_path, capsys, argv, needle):
    out = tmp_path / "x"
    flags = ["--bag"] if argv else []
    assert main(["export", str(run_dir), *flags, *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err
    assert not out.exists()


@pytest.mark.parametrize("missing", ["scenario.toml", "trajectory.csv"])
def test_incomplete_run_folder_is_refused(run_dir, tmp_path, capsys, missing):
    for f in ("trajectory.csv", "metrics.json", "scenario.toml"):
        if f != missing:
            (tmp_path / f).write_bytes((run_dir / f).read_bytes())
    assert main(["export", str(tmp_path), "--bag"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and missing in err
    assert not (tmp_path / "rosbag2").exists()


def test_missing_column_is_refused(run_dir, tmp_path, capsys):
    """A CSV without the wheel speeds cannot give the twist: refused, naming the column."""
    c = _csv(run_dir)
    keep = [k for k in c if k != "r2.w_l"]
    for f in ("metrics.json", "scenario.toml"):
        (tmp_path / f).write_bytes((run_dir / f).read_bytes())
    np.savetxt(tmp_path / "trajectory.csv", np.column_stack([c[k] for k in keep]), delimiter=",",
               header=",".join(keep), comments="", fmt="%.10g")
    assert main(["export", str(tmp_path), "--bag"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "r2.w_l" in err and "trajectory.csv" in err
    assert sorted(os.listdir(tmp_path)) == ["metrics.json", "scenario.toml", "trajectory.csv"]


def test_a_failure_midway_leaves_nothing(run_dir, tmp_path):
    """A run whose last column is cut short fails at that row: no bag, no partial folder."""
    run = read_run(run_dir)
    cols = dict(run.columns)
    cols["r2.theta"] = cols["r2.theta"][:10]  # read at each row: fails at row 10
    broken = RunFolder(run.path, run.scenario, cols, run.metrics)
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(IndexError):
        write_bag(broken, tmp_path)
    assert os.listdir(tmp_path) == ["keep.txt"]
    with pytest.raises(IndexError):
        write_bag(broken, tmp_path / "new")  # a folder the writer created goes too
    assert os.listdir(tmp_path) == ["keep.txt"]


def test_rosbags_missing_is_one_line(run_dir, tmp_path, monkeypatch):
    from formation.refusal import MissingExtra

    monkeypatch.setitem(sys.modules, "rosbags.rosbag2", None)  # import raises ImportError
    with pytest.raises(MissingExtra) as exc:
        write_bag(read_run(run_dir), tmp_path)
    assert "\n" not in str(exc.value) and "pip install 'formation-tf[ros]'" in str(exc.value)
    assert os.listdir(tmp_path) == []


def test_run_bag_without_rosbags_is_refused_before_the_run(tmp_path, monkeypatch, capsys):
    """formation-sim run --bag on an install without the [ros] extra: one line, exit 2, nothing
    written."""
    monkeypatch.setitem(sys.modules, "rosbags.rosbag2", None)
    out = tmp_path / "run"
    assert main(["run", "--out", str(out), "--t-final", "1", "--quiet", "--no-plots",
                 "--bag"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "formation-tf[ros]" in err
    assert not out.exists()


def test_mcap_summary_indexes_every_message(run_dir):
    """The summary section (what Foxglove seeks with) counts the messages per channel."""
    rows = len(_csv(run_dir)["t"])
    with open(run_dir / "rosbag2" / "rosbag2.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = {summary.channels[c].topic: n
              for c, n in summary.statistics.channel_message_counts.items()}
    assert counts["/r2/target"] == counts["/tf"] == rows and counts["/obstacles"] == 1
    assert summary.statistics.message_start_time == START_NS
    assert summary.statistics.message_end_time == START_NS + 2 * 10**9
    assert {s.name for s in summary.schemas.values()} >= {"visualization_msgs/msg/MarkerArray",
                                                          "nav_msgs/msg/Odometry"}
