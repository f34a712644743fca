"""README's V of (16) on the paper's run, pinned: where it starts and ends, and how far it may rise.

README ("Animation and figures"): on the 100 s paper run without obstacles V falls from
38.28 to 21.51, and no step of the output grid rises by more than a share of V the size of
the CSV's 10-digit rounding. V is what ``formation-sim run`` users get,
:func:`formation.metrics.run_lyapunov` on the run folder. Along the paper's law V does
not increase (docs/departures.md §5): an increase above :data:`RISE_BOUND` (a wrong sign
in (13), (15) or (16), a term left out) fails here, on either engine.

Print the figures with ``.venv/bin/python -m pytest -s -q
tests/test_formation/test_published_lyapunov.py``.
"""

import numpy as np
import pytest

from formation.cli import main
from formation.metrics import run_lyapunov
from formation.run_folder import read_run

#: The largest rise of V from one row of trajectory.csv to the next, as a share of V.
#: Measured 6.9e-11 (blocks engine) and 6.1e-11 (fused), each at one step of 2,000; a
#: rise of that size is the CSV's rounding (10 significant digits on e, the estimates and
#: theta_bar: about 5e-11 relative each). The bound is the larger with a margin of 1.5,
#: for the last bits the kernels and platforms may move; README quotes "7e-11·V".
RISE_BOUND = 1e-10


@pytest.fixture(scope="module", params=["blocks", "fused"])
def paper_V(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(request.param) / "free"
    assert main(["run", "--no-obstacles", "--out", str(out), "--engine", request.param,
                 "--quiet", "--no-plots"]) == 0
    run = read_run(out)
    assert run.time[-1] == 100.0 and run.scenario.obstacles == ()
    return request.param, run.time, run_lyapunov(run)


def test_V_falls_from_38_28_to_21_51(paper_V):
    engine, _, V = paper_V
    print(f"{engine}: V from {V[0]:.2f} to {V[-1]:.2f}")
    assert round(float(V[0]), 2) == 38.28 and round(float(V[-1]), 2) == 21.51


def test_no_step_of_V_rises_by_more_than_the_published_share(paper_V):
    engine, t, V = paper_V
    rise = np.diff(V) / V[1:]
    k = int(np.argmax(rise))
    print(f"{engine}: largest rise {rise[k]:.2e}·V at t = {t[k + 1]:g} s, "
          f"{int(np.sum(rise > 0))} of {rise.size} steps rise")
    assert rise[k] <= RISE_BOUND, f"V rises by {rise[k]:.3g}·V at t = {t[k + 1]:g} s ({engine})"
    assert np.sum(rise > 0) <= 0.01 * rise.size  # it falls, but for a rounding step here and there
