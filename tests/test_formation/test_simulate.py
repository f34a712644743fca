"""The simulate driver against control.input_output_response, output grid, faults."""

import control as ct
import numpy as np
import pytest

from formation import simulate
from graphs import build_formation, initial_state
from formation.engines.ordered import ordered
from formation.simulate import output_times


@pytest.mark.parametrize("ordered_", [True, False])
def test_simulate_equals_input_output_response(ordered_):
    sys_ = build_formation()
    if ordered_:
        sys_ = ordered(sys_)  # what the blocks engine evaluates
    T = output_times(8.0, 0.1)
    ref = ct.input_output_response(sys_, T, X0=initial_state(sys_), solve_ivp_method="LSODA",
                                   solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12))
    res = simulate(sys_, 8.0, output_step=0.1, rtol=1e-10, atol=1e-12)
    assert res.complete and res.nfev > 0 and res.wall_seconds > 0
    np.testing.assert_allclose(res.response.time, ref.time)
    np.testing.assert_allclose(res.response.states, ref.states, atol=1e-6, rtol=0)
    np.testing.assert_allclose(res.response.outputs, ref.outputs, atol=1e-5, rtol=1e-6)


def test_output_grid_ends_at_t_final():
    res = simulate(build_formation(), 1.03, output_step=0.25)
    assert res.response.time.tolist() == pytest.approx([0, 0.25, 0.5, 0.75, 1.0, 1.03])


def test_initial_state_by_name_and_overrides():
    sys_ = build_formation()
    res = simulate(sys_, 0.2, output_step=0.1, x0={"robot_r2_y": -4.0})
    assert res.signal("r2_y")[0] == -4.0
    assert res.signal("r1_x")[0] == 1.0
    with pytest.raises(KeyError, match="unknown state"):
        initial_state(sys_, {"robot_r9_x": 0.0})


def test_rk45_is_accepted_but_lsoda_is_the_default():
    sys_ = build_formation()
    assert sys_.formation.scenario.simulation.method == "LSODA"
    res = simulate(sys_, 0.5, method="RK45")
    assert res.method == "RK45" and res.complete
    with pytest.raises(ValueError, match="unknown solve_ivp method"):
        simulate(sys_, 0.5, method="Euler")


# ---------------------------------------------------------------------------- scipy's BDF


def _bdf(**kw):
    import scipy.integrate
    import scipy.sparse

    return scipy.integrate.BDF(lambda t, y: -y, 0.0, np.ones(3), 1.0,
                               jac=scipy.sparse.eye(3, format="csc"), **kw)


def test_the_bdf_internals_replaced_are_there():
    from formation.simulate import check_scipy_bdf

    check_scipy_bdf()
    check_scipy_bdf(_bdf())


def _step_without_solve_lu(self):  # a BDF step that factors but solves some other way
    LU = self.lu(self.I - self.J)
    return LU


@pytest.mark.parametrize("change, named", [
    ("step", r"BDF._step_impl no longer calls self.solve_lu"),
    ("nlu", "BDF has no attribute nlu"),
    ("lu", r"BDF.lu\(M\) no longer takes \(A\)"),
    ("solve_lu", r"BDF.solve_lu\(LU, b, trans\) no longer takes \(LU, b\)"),
])
def test_a_changed_bdf_internal_fails_loudly_naming_it(change, named, monkeypatch):
    import scipy.integrate

    from formation.engines import build_system
    from formation.simulate import check_scipy_bdf

    solver = _bdf()
    if change == "step":
        monkeypatch.setattr(scipy.integrate.BDF, "_step_impl", _step_without_solve_lu)
    elif change == "nlu":
        del solver.nlu
    elif change == "lu":
        solver.lu = lambda M: M
    else:
        solver.solve_lu = lambda LU, b, trans: b
    with pytest.raises(RuntimeError, match=f"scipy .*: {named}; formation.simulate replaces it"):
        check_scipy_bdf(solver)
    if change == "step":  # simulate checks before it hands BDF the engine's solver
        with pytest.raises(RuntimeError, match=named):
            simulate(build_system("fused"), 0.1, method="BDF")
