"""formation.animate and ``formation-sim animate``: GIF and MP4 files, pixels, refusals."""

import math
import os
import shutil
import sys

import matplotlib.colors
import numpy as np
import pytest
from PIL import Image

from formation.animate import (OBSTACLE_COLOR, AnimationError, Scene, animate, find_ffmpeg,
                               frame_rows, save_animation)
from formation.run_folder import read_run
from formation.cli import main
from graphs.scenario import default_scenario
from graphs.writer import write_scenario

T_FINAL = 2.0
STEP = 0.05  # the paper scenario's output_step
#: An obstacle in view at t = 0 and clear of the robots, the reference and the arrows:
#: the robots start at (1, 1) and (1, 1.2), s_r(0) = (0, 0), the slots at (-2, -3), (-3, 5).
OBSTACLE = {"center": [4.0, -3.5], "inner_radius": 0.6, "outer_radius": 1.5, "strength": 1.0}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    base = tmp_path_factory.mktemp("anim")
    sc = default_scenario()
    doc = sc.to_document()
    doc["obstacles"] = [OBSTACLE]
    from graphs.scenario import parse_scenario

    path = base / "near.toml"
    write_scenario(parse_scenario(doc, source="near"), str(path))
    out = base / "run"
    assert main(["run", str(path), "--out", str(out), "--t-final", str(T_FINAL), "--quiet",
                 "--no-plots", "--engine", "fused"]) == 0
    return out


def frames(path):
    """Every frame of a GIF as an RGB array."""
    im = Image.open(path)
    out = []
    for k in range(im.n_frames):
        im.seek(k)
        out.append(np.asarray(im.convert("RGB")))
    return out


def test_gif_frame_count_size_and_motion(run_dir, tmp_path):
    gif = tmp_path / "a.gif"
    assert main(["animate", str(run_dir), "--out", str(gif), "--max-frames", "12"]) == 0
    im = Image.open(gif)
    # 2 s at 20 fps would be 41 frames: thinned to --max-frames
    assert im.n_frames == 12
    assert im.size == (800, 450)  # the default figure, 8 x 4.5 in at 100 dpi
    seq = frames(gif)
    assert np.abs(seq[0].astype(int) - seq[-1].astype(int)).sum() > 0
    # at 5 fps and speed 1: one frame per 0.2 s of the 2 s run, both ends included
    gif5 = tmp_path / "b.gif"
    assert main(["animate", str(run_dir), "--out", str(gif5), "--fps", "5"]) == 0
    assert Image.open(gif5).n_frames == math.floor(T_FINAL * 5 / 1.0) + 1
    # and --speed 2 halves it
    gif_fast = tmp_path / "c.gif"
    assert main(["animate", str(run_dir), "--out", str(gif_fast), "--fps", "5", "--speed",
                 "2"]) == 0
    assert Image.open(gif_fast).n_frames == math.floor(T_FINAL * 5 / 2.0) + 1


def test_default_output_is_animation_gif_in_the_run_folder(run_dir, capsys):
    target = run_dir / "animation.gif"
    assert not target.exists()
    assert main(["animate", str(run_dir), "--max-frames", "3"]) == 0
    assert Image.open(target).n_frames == 3
    assert "animation.gif" in capsys.readouterr().out
    target.unlink()


def test_obstacle_fill_at_its_centre_in_frame_0(run_dir, tmp_path):
    gif = tmp_path / "a.gif"
    save_animation(run_dir, gif, max_frames=5)
    run = read_run(run_dir)
    scene = Scene(run, rows=frame_rows(run.time, max_frames=5))  # the GIF's frames, its transform
    scene.update(0)
    H = scene.fig.canvas.get_width_height()[1]
    want = np.array(matplotlib.colors.to_rgb(OBSTACLE_COLOR)) * 255
    first = frames(gif)[0].astype(float)

    def pixel(x, y):
        px, py = scene.ax.transData.transform((x, y))  # display: pixels from the bottom left
        return first[int(round(H - py)), int(round(px))]

    cx, cy = OBSTACLE["center"]
    assert np.abs(pixel(cx, cy) - want).max() <= 12
    # not the colour of the whole picture: outside r_o (inside R_o) it is not there
    assert np.abs(pixel(cx + 1.0, cy) - want).max() > 60
    assert np.abs(pixel(cx, cy + 2.5) - want).max() > 60


def test_mp4(run_dir, tmp_path):
    if find_ffmpeg() is None:
        pytest.skip("no ffmpeg: neither on PATH nor from imageio-ffmpeg (the [video] extra)")
    mp4 = tmp_path / "a.mp4"
    assert main(["animate", str(run_dir), "--out", str(mp4), "--max-frames", "10"]) == 0
    data = mp4.read_bytes()
    assert data[4:8] == b"ftyp"  # an ISO media file
    try:
        import imageio_ffmpeg
    except ImportError:
        return
    nframes, secs = imageio_ffmpeg.count_frames_and_secs(str(mp4))
    assert nframes == 10 and secs == pytest.approx(10 / 20, abs=0.06)


def test_no_ffmpeg_is_refused_with_the_remedy(run_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import raises ImportError
    assert find_ffmpeg() is None
    assert main(["animate", str(run_dir), "--out", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[video]" in err and "PATH" in err
    assert os.listdir(tmp_path) == []


def _listing(*dirs):
    return {str(d): sorted(os.listdir(d)) for d in dirs}


@pytest.mark.parametrize("args, needle", [
    (["--out", "{tmp}/a.avi"], "unknown extension"),
    (["--out", "{tmp}/a"], "unknown extension"),
    (["--fps", "0"], "--fps"),
    (["--fps", "-3"], "--fps"),
    (["--fps", "nan"], "--fps"),
    (["--speed", "0"], "--speed"),
    (["--max-frames", "1"], "--max-frames"),
    (["--out", "{tmp}/no/such/a.gif"], "does not exist"),
])
def test_refusals(run_dir, tmp_path, capsys, args, needle):
    before = _listing(run_dir, tmp_path)
    argv = ["animate", str(run_dir)] + [a.format(tmp=tmp_path) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err
    assert _listing(run_dir, tmp_path) == before


def test_incomplete_or_missing_run_folder(run_dir, tmp_path, capsys):
    part = tmp_path / "part"
    part.mkdir()
    shutil.copy(run_dir / "trajectory.csv", part / "trajectory.csv")
    shutil.copy(run_dir / "metrics.json", part / "metrics.json")
    assert main(["animate", str(part)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scenario.toml" in err
    assert sorted(os.listdir(part)) == ["metrics.json", "trajectory.csv"]
    assert main(["animate", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nowhere" in err and "no such folder" in err


def test_python_api_refusals(run_dir):
    for kw in ({"fps": 0}, {"speed": -1.0}, {"max_frames": 1}, {"max_frames": 2.5}):
        with pytest.raises(AnimationError):
            animate(run_dir, **kw)


def test_jshtml_for_notebooks(run_dir):
    html = animate(run_dir, max_frames=3, dpi=40).to_jshtml()
    assert html.count("data:image/png;base64") == 3


def test_run_animate_writes_the_gif(tmp_path):
    out = tmp_path / "r"
    assert main(["run", "--out", str(out), "--t-final", "1", "--quiet", "--no-plots",
                 "--animate"]) == 0
    assert Image.open(out / "animation.gif").n_frames == 21  # 1 s at 20 fps, both ends


def test_the_cbf_ring_is_the_fold_floor_with_field_and_cbf(tmp_path):
    """With field+cbf the obstacle's barrier keeps s_bar beyond the fold floor where that is
    larger than r_o + rho + delta (docs/departures.md §16): the ring drawn is that radius."""
    import math
    import sys
    from pathlib import Path

    import matplotlib.patches as mpatches

    from formation.animate import Scene
    from formation.cli import main
    from formation.run_folder import read_run
    from graphs.builder import barrier_floors
    from graphs.scenario import load_scenario
    from graphs.writer import dumps

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_safety_filter import _with_obstacle, crossing_doc

    path = tmp_path / "s.toml"
    path.write_text(dumps(_with_obstacle(crossing_doc("field+cbf", 50.0, t_final=0.5), 1.0)))
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet", "--no-plots",
                 "--engine", "fused"]) == 0
    floor = barrier_floors(load_scenario(path))[0]
    assert floor > 0.5 + 0.25 + math.sqrt(2.0) * 0.1  # r_o + rho + delta: the floor is larger
    scene = Scene(read_run(tmp_path / "o"))  # the figure every frame of the animation moves
    rings = {round(p.radius, 9) for p in scene.fig.axes[0].patches
             if isinstance(p, mpatches.Circle) and not p.get_fill() and p.get_linestyle() == ":"}
    assert rings == {round(floor, 9)}


def test_a_robot_with_body_radius_0_is_drawn_as_a_point(run_dir):
    """The paper's robots have body_radius 0: no disc (of the half axle or anything else) is
    drawn for them, a dot is, and the legend says what it is."""
    from matplotlib.patches import Circle

    from formation.animate import draw_frame

    fig = draw_frame(run_dir)
    scene = fig.scene
    assert all(r.body_radius == 0 for r in read_run(run_dir).scenario.robots)
    assert not any(isinstance(b, Circle) for b in scene.bodies)
    assert all(b.get_marker() == "o" for b in scene.bodies)
    x, y = scene.bodies[0].get_data()
    assert (x[0], y[0]) == (scene.X[0, -1], scene.Y[0, -1])
    assert any("body_radius 0" in s for s in scene.legend_labels)
