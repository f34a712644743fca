"""One frame of the paper run's animation: the README's picture (docs/animation_frame.png).

The paper's Section 4 with its two obstacles (the built-in default), run through
``formation-sim run`` into a temporary run folder, and the frame at t = 20 s drawn by
``formation.animate.draw_frame``: robot 1 goes round obstacle 1 inside its field ring
R_o while its slot s_r - q_1 (the blue cross) passes through the obstacle, robot 2 sits in
its slot up the page, and the arrows are the graph leader -> r1 -> r2. The animation of the same run:

    formation-sim run --out out/paper
    formation-sim animate out/paper            # out/paper/animation.gif, 400 frames

Run: python examples/animation_frame.py [OUT_DIR]     (default: writes docs/animation_frame.png)
"""

import os
import pathlib
import sys
import tempfile

from _common import out_path

from formation.animate import draw_frame
from formation.cli import main as formation_sim

HERE = pathlib.Path(__file__).resolve().parent
FIGURE = "animation_frame.png"
T_FRAME = 20.0  # s: robot 1 at obstacle 1


def main(out_dir=None, t_final=None):
    """Run the paper scenario, draw its frame at t = 20 s; return (run folder path, numbers).

    ``out_dir`` None writes ``docs/animation_frame.png`` (the committed figure).
    ``t_final`` (default 100 s, the paper's) must reach T_FRAME.
    """
    t_final = 100.0 if t_final is None else float(t_final)
    with tempfile.TemporaryDirectory() as run_dir:
        code = formation_sim(["run", "--out", run_dir, "--t-final", f"{t_final:g}",
                              "--engine", "fused", "--quiet", "--no-plots"])
        if code != 0:
            raise RuntimeError(f"formation-sim run exited with {code}")
        fig = draw_frame(run_dir, t=T_FRAME)
        path = (os.path.join(HERE.parent, "docs", FIGURE) if out_dir is None
                else out_path(out_dir, FIGURE))
        fig.savefig(path)
        shown = float(fig.scene.t[fig.scene.rows[0]])
    return run_dir, {"figure": str(path), "t": shown}


if __name__ == "__main__":
    _, numbers = main(*sys.argv[1:2])
    print(f"wrote {numbers['figure']} (t = {numbers['t']:g} s)")
