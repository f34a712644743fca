"""README's figures of the paper's run as a ROS 2 bag ("ROS 2 bags", size and time), pinned.

The paper's 100 s run (the default scenario, two obstacles) written by
``formation-sim run`` and exported with ``formation-sim export --bag``: its rows, the
messages in the bag and the bag's size. Print them, with the export's time, by
``.venv/bin/python -m pytest -s -q tests/test_formation/test_published_bag.py``.
"""

import time
from collections import Counter

import pytest

from formation.cli import main

rosbag2 = pytest.importorskip("rosbags.rosbag2")  # the [ros] extra; make test installs it

#: One message per row on each robot's odom, wheel_speeds and target (2 robots), on /tf,
#: /formation/reference, /formation/error and /formation/graph; /obstacles once.
PER_ROW, ONCE = 2 * 3 + 4, 1


def _size(folder):
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper") / "run"
    assert main(["run", "--out", str(out), "--engine", "fused", "--quiet", "--no-plots"]) == 0
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_the_paper_run_as_a_bag(paper_run, tmp_path, storage):
    t0 = time.perf_counter()
    assert main(["export", str(paper_run), "--bag", "--storage", storage,
                 "--out", str(tmp_path)]) == 0
    seconds = time.perf_counter() - t0
    rows = sum(1 for _ in open(paper_run / "trajectory.csv")) - 1
    with rosbag2.Reader(tmp_path / "rosbag2") as reader:
        topics = Counter(conn.topic for conn, _, _ in reader.messages())
    size = _size(tmp_path / "rosbag2")
    print(f"{storage}: {rows:,} rows, {sum(topics.values()):,} messages, "
          f"{size / 1e6:.1f} MB, exported in {seconds:.1f} s")
    assert rows == 2001  # 100 s every 0.05 s
    assert topics["/obstacles"] == ONCE and len(topics) == PER_ROW + 1
    assert all(n == rows for t, n in topics.items() if t != "/obstacles")
    assert sum(topics.values()) == 20_011
    # measured 6.93 MB (MCAP) and 6.99 MB (sqlite3); the README rounds to one decimal
    assert 6.6e6 < size < 7.3e6
