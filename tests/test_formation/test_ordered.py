"""The ordered single-pass interconnect equals python-control's own iteration."""

import control as ct
import numpy as np
import pytest

from conftest import robot, scenario
from graphs import build_formation, initial_state
from formation.engines.ordered import OrderedInterconnectedSystem, check_python_control, ordered


def _cases():
    yield "paper", None
    robots = [robot(f"r{k}", (k, -k, 0.4 * k), (k, 2 - k), gamma=1.5, a_hat=[0.7, 8.0])
              for k in range(1, 5)]
    edges = [("leader", "r1"), ("r1", "r2"), ("r2", "r3"), ("r3", "r1"), ("r2", "r4", 2.5),
             ("r4", "r3", 0.5)]
    obstacles = [{"center": [3.0, 2.0], "inner_radius": 0.4, "outer_radius": 3.0, "strength": 1.3}]
    yield "cycle+obstacle", scenario(robots, edges, obstacles=obstacles)


@pytest.mark.filterwarnings("ignore::graphs.lemma1.Lemma1Warning")  # the cycle case fails Lemma 1
@pytest.mark.parametrize("name,sc", list(_cases()), ids=lambda v: v if isinstance(v, str) else "")
def test_same_rhs_and_outputs_as_plain_iteration(name, sc):
    plain = build_formation(None, sc)
    fast = ordered(plain)
    assert isinstance(fast, OrderedInterconnectedSystem) and isinstance(fast, ct.InterconnectedSystem)
    assert type(plain) is ct.InterconnectedSystem
    assert fast.order is not None
    assert fast.state_labels == plain.state_labels and fast.output_labels == plain.output_labels
    rng = np.random.default_rng(7)
    x0 = initial_state(plain)
    for t in (0.0, 3.7, 41.0):
        x = x0 + rng.normal(scale=0.7, size=x0.size)
        np.testing.assert_allclose(fast.dynamics(t, x, []), plain.dynamics(t, x, []), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(fast.output(t, x, []), plain.output(t, x, []), rtol=1e-13, atol=1e-13)


def test_evaluates_each_block_once():
    sys_ = ordered(build_formation())
    calls = {}
    for s in sys_.syslist:
        orig = s._out

        def counted(t, x, u, _orig=orig, _name=s.name):
            calls[_name] = calls.get(_name, 0) + 1
            return _orig(t, x, u)

        s._out = counted
    sys_._rhs(1.0, initial_state(sys_), np.zeros(0))
    assert calls and set(calls.values()) == {1}
    # controllers come after the transformer and field they read
    order = sys_.order
    for r in ("r1", "r2"):
        assert order.index(f"transformer_{r}") < order.index(f"field_{r}") < order.index(f"controller_{r}")
    assert order.index("field_r1") < order.index("controller_r2")  # r2 reads m_1 from field_r1


def test_cycle_through_feedthrough_falls_back_to_iteration():
    a = ct.nlsys(None, lambda t, x, u, p: 0.5 * u, inputs=["u"], outputs=["y"], name="a")
    b = ct.nlsys(None, lambda t, x, u, p: 0.5 * u, inputs=["u"], outputs=["y"], name="b")
    c = ct.nlsys(lambda t, x, u, p: -x + u, lambda t, x, u, p: x, inputs=["u"], outputs=["y"],
                 states=["x"], name="c")
    loop = ct.interconnect([a, b, c], connections=[["a.u", "b.y"], ["b.u", "a.y"], ["c.u", "a.y"]],
                           inplist=[], outlist=["c.y"], check_unused=False)
    fast = ordered(loop)
    assert fast.order is None  # a <-> b is a feed-through cycle
    np.testing.assert_allclose(fast.dynamics(0.0, [1.0], []), loop.dynamics(0.0, [1.0], []))


def test_python_control_private_interface_is_checked(monkeypatch):
    # ordered() overrides private methods of control.InterconnectedSystem: a release
    # that changes them must fail loudly, naming what changed, not compute garbage
    check_python_control(build_formation())
    monkeypatch.setattr(ct.InterconnectedSystem, "_compute_static_io",
                        lambda self, t, x: None, raising=True)
    with pytest.raises(RuntimeError, match=r"_compute_static_io\(t, x\) no longer takes \(t, x, u\)"):
        ordered(build_formation())
    monkeypatch.delattr(ct.InterconnectedSystem, "_compute_static_io")
    with pytest.raises(RuntimeError, match="_compute_static_io is gone"):
        check_python_control()
