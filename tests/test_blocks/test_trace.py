"""blocks.trace: the equations traced into straight-line code give the float path's values.

Each equation runs once on traced values (blocks.numerics namespace TRACE, the
array semantics) and the recorded code is replayed on inputs that take each
branch of the float path: below and above the series threshold of sinc_cosc,
inside, in the ring and beyond R_o of an obstacle, angles past pi.
"""

import ast
import math
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest

from blocks.numerics import FLOATS
from blocks.obstacle_field import Obstacles, field_sums, potential
from blocks.robot import exact_arc
from blocks.trace import OPS, TRACE, Tape, TraceError, compile_kernel
from blocks.transformer import sinc_cosc, transformed_pose, transverse_function


def replay(fn, n_inputs, *points):
    """Trace ``fn`` on n traced inputs; the replayed outputs at each point, and the float path's."""
    tape = Tape()
    args = tape.inputs(0, n_inputs)
    tape.output(fn(*args, TRACE))
    kern = tape.function()
    for p in points:
        want = [float(v) for v in fn(*p, None)]
        got = [0.0] * len(tape.outputs)
        kern(list(p), got)
        yield got, want


@pytest.mark.parametrize("u", [0.0, 1e-3, -0.049, 0.0501, 0.3, -2.0, 3.1])
def test_sinc_cosc_both_branches(u):
    for got, want in replay(lambda v, xp: sinc_cosc(v, xp), 1, (u,)):
        assert got == want  # bit for bit: the same operations in the same order


def test_transverse_and_pose_chain():
    def chain(x, y, theta, zeta, xp):
        h = transverse_function(zeta, 0.13, 1.1, xp)
        return transformed_pose(x, y, theta, h[0], h[1], h[2], xp) + h

    pts = [(1.0, -2.0, 0.7, 0.3), (-3.0, 4.0, -2.9, 5.0), (0.0, 0.0, 3.0, -1.2)]
    for got, want in replay(chain, 4, *pts):
        assert got == want


OBS = Obstacles([[0.0, 0.0], [3.0, 1.0], [-2.0, 2.0]], [0.5, 0.3, 0.4], [2.0, 1.5, 1.0],
                [1.0, 2.0, 0.5])


@pytest.mark.parametrize("p", [(1.0, 0.5), (0.2, 0.1), (2.6, 0.9), (9.0, 9.0), (-1.5, 1.4),
                               (0.0, 0.0)])
def test_field_sums_inside_ring_and_beyond(p):
    for got, want in replay(lambda x, y, xp: field_sums(x, y, OBS, xp), 2, p):
        assert got == pytest.approx(want, rel=0, abs=0)


@pytest.mark.parametrize("L", [0.4, 0.5, 0.5000001, 1.0, 1.999, 2.0, 5.0])
def test_potential_every_region(L):
    for got, want in replay(lambda v, xp: potential(v, 0.5, 2.0, 1.5, xp), 1, (L,)):
        assert got == want


def test_exact_arc_straight_and_turning():
    pts = [(1.0, 2.0, 0.3, 4.0, 4.0), (1.0, 2.0, 0.3, 5.0, -3.0), (0.0, 0.0, -3.0, 1e-9, 0.0)]
    for got, want in replay(lambda x, y, th, wr, wl, xp: exact_arc(x, y, th, wr, wl, 0.25,
                                                                   0.75, 0.02, xp), 5, *pts):
        assert got == want


def test_wrap_matches_math_remainder():
    tape = Tape()
    tape.output(TRACE.wrap(tape.input(0)))
    kern = tape.function()
    for a in (0.0, 3.2, -3.2, 7 * math.pi / 2, -100.0, math.pi, -math.pi):
        o = [0.0]
        kern([a], o)
        assert o[0] == math.remainder(a, 2 * math.pi)


def test_a_branch_on_a_traced_value_is_refused():
    tape = Tape()
    v = tape.input(0)
    with pytest.raises(TraceError):
        if v > 0.0:
            pass
    with pytest.raises(TraceError):
        float(v)
    # the float path of an equation branches on its values: traced, it must not be taken
    with pytest.raises(TraceError):
        sinc_cosc(v, FLOATS)


def test_common_subexpressions_are_recorded_once_and_constants_fold():
    tape = Tape()
    x = tape.input(0)
    a = math.sin(0.5) * 2.0 + x  # the constant part is computed, not recorded
    b = math.sin(0.5) * 2.0 + x
    assert a.i == b.i
    tape.output([a, TRACE.where(True, a, 0.0), TRACE.where(x > 1.0, a, a)])
    assert tape.source().count("math.sin") == 0
    assert sum(op != "in" for op, _ in tape.ops) == 2  # the add and the comparison


def test_the_source_holds_only_numbers_and_the_listed_operations():
    """Nothing but arithmetic on the inputs: the code written from a tape can run nothing else."""
    tape = Tape()
    zeta, x, y = tape.inputs(0, 3)
    h = transverse_function(zeta, 0.1, 1.0, TRACE)
    tape.output(field_sums(x + h[0], y + h[1], OBS, TRACE))
    tree = ast.parse(tape.source())
    allowed_calls = {"abs", "min", "max", "math.sin", "math.cos", "math.exp", "math.expm1",
                     "math.sqrt", "math.hypot", "math.atan2", "math.isfinite", "np.fmod"}
    assert {f.split("(")[0] for f in OPS.values() if "(" in f and not f.startswith("(")} \
        <= allowed_calls
    fn = tree.body[0]
    assert isinstance(fn, ast.FunctionDef) and len(tree.body) == 1
    for node in ast.walk(fn):
        if isinstance(node, ast.Call):
            assert ast.unparse(node.func) in allowed_calls, ast.unparse(node)
        assert not isinstance(node, (ast.Import, ast.ImportFrom, ast.Attribute)) or \
            ast.unparse(node).split(".")[0] in ("math", "np"), ast.unparse(node)
        if isinstance(node, ast.Name):
            assert node.id in ("i", "o", "math", "np", "abs", "min", "max", "inf", "nan") or \
                node.id.startswith("v"), node.id


def test_numba_compiles_the_same_values(tmp_path, monkeypatch):
    monkeypatch.setenv("FORMATION_TF_CACHE", str(tmp_path))
    tape = Tape()
    zeta, x, y, th = tape.inputs(0, 4)
    h = transverse_function(zeta, 0.1, 1.0, TRACE)
    s = transformed_pose(x, y, th, h[0], h[1], h[2], TRACE)
    tape.output(field_sums(s[0], s[1], OBS, TRACE) + s)
    fn = compile_kernel([(tape.source("k"), "k", "void(float64[::1], float64[::1])")])["k"]
    assert list(tmp_path.glob("kernels/formation_kernel_*.py"))
    plain = tape.function("k")
    rng = np.random.default_rng(4)
    for _ in range(50):
        p = rng.uniform(-3, 3, 4)
        a, b = np.empty(len(tape.outputs)), [0.0] * len(tape.outputs)
        fn(p, a)
        plain(p.tolist(), b)
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)


def test_signed_zeros_stay_apart():
    """0.0 == -0.0 as floats, but x * 0.0 and x * -0.0 differ in sign: two operations; and
    (-0.0) ** x is written with its parentheses (-0.0 ** x would be -(0.0 ** x))."""
    tape = Tape()
    x = tape.input(0)
    a, b = x * 0.0, x * -0.0
    assert a.i != b.i
    tape.output([a, b, (-0.0) ** x])
    o = [1.0, 1.0, 1.0]
    tape.function()([2.0], o)
    assert [math.copysign(1.0, v) for v in o] == [1.0, -1.0, 1.0]
    assert [math.copysign(1.0, v) for v in (2.0 * 0.0, 2.0 * -0.0, (-0.0) ** 2.0)] == \
        [1.0, -1.0, 1.0]


def test_one_wrap_in_every_namespace():
    """blocks.numerics.wrap is the wrap of FLOATS, ARRAYS and TRACE: the same numbers, bit
    for bit, also at the exact odd multiples of pi where math.remainder rounds to even."""
    from blocks.numerics import ARRAYS, wrap

    tape = Tape()
    tape.output(TRACE.wrap(tape.input(0)))
    traced = tape.function()
    angles = [0.0, 1.0, -1.0, 3.2, -3.2, 7 * math.pi / 2, -100.0, 1e6 + 0.3, math.pi, -math.pi,
              3 * math.pi, -3 * math.pi, 5 * math.pi, 2 * math.pi, -2 * math.pi]
    arrays = ARRAYS.wrap(np.array(angles))
    for a, w_array in zip(angles, arrays):
        o = [0.0]
        traced([a], o)
        got = {FLOATS.wrap(a), wrap(a), float(w_array), o[0]}
        assert len(got) == 1, (a, got)
        w = got.pop()
        assert -math.pi <= w <= math.pi
        k = (a - w) / (2 * math.pi)  # a - w is a whole number of turns
        assert k == pytest.approx(round(k), abs=1e-9)
        if abs(abs(w) - math.pi) > 1e-12:  # off the ties: the IEEE remainder
            assert w == math.remainder(a, 2 * math.pi)
        else:  # on a tie: the sign of a (fmod's), the same in every engine
            assert math.copysign(1.0, w) == math.copysign(1.0, a)


# ---------------------------------------------------------------------- the kernel folder


def _small_kernel(c):
    """A kernel of its own (the constant c makes its source, and so its module, new)."""
    tape = Tape()
    x = tape.input(0)
    tape.output([TRACE.sin(x) * c, TRACE.wrap(x + c)])
    return tape, [(tape.source("k"), "k", "void(float64[::1], float64[::1])")]


def _check_values(fn, tape):
    plain = tape.function("k")
    for a in (0.3, -2.0, 7.5):
        got, want = np.empty(2), [0.0, 0.0]
        fn(np.array([a]), got)
        plain([a], want)
        assert got.tolist() == want


def test_the_kernel_folder_is_made_for_this_user_alone(tmp_path, monkeypatch):
    import stat

    from blocks.trace import kernel_cache

    monkeypatch.setenv("FORMATION_TF_CACHE", str(tmp_path / "new" / "cache"))
    folder = kernel_cache()
    assert folder == tmp_path / "new" / "cache" / "kernels"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700 and folder.stat().st_uid == os.getuid()
    tape, fns = _small_kernel(1.25)
    _check_values(compile_kernel(fns)["k"], tape)
    assert len(list(folder.glob("formation_kernel_*.py"))) == 1


def test_the_kernel_folder_follows_xdg_cache_home_then_home(tmp_path, monkeypatch):
    from blocks.trace import kernel_cache

    monkeypatch.delenv("FORMATION_TF_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert kernel_cache() == tmp_path / "xdg" / "formation-tf" / "kernels"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert kernel_cache() == tmp_path / "home" / ".cache" / "formation-tf" / "kernels"


def _unsafe(tmp_path, monkeypatch, how):
    """A kernel folder that must not be used, and the reason it must give."""
    root = tmp_path / how
    folder = root / "kernels"
    folder.mkdir(parents=True, mode=0o700)
    if how == "mode-0755":
        folder.chmod(0o755)
        reason = "has mode 0755"
    elif how == "another-owner":  # the machine runs as root: chmod alone would not stop it
        me = os.getuid()
        monkeypatch.setattr(os, "getuid", lambda: me + 1)
        reason = f"is owned by uid {me}, not by this user"
    elif how == "open-parent":
        root.chmod(0o777)
        reason = "above it, may be written by others"
    else:  # a link to a folder elsewhere, which anyone could point anywhere
        target = tmp_path / "elsewhere"
        folder.rmdir()
        target.mkdir(mode=0o700)
        folder.symlink_to(target)
        reason = "symbolic link"
    monkeypatch.setenv("FORMATION_TF_CACHE", str(root))
    return folder, reason


@pytest.mark.parametrize("how", ["mode-0755", "another-owner", "open-parent", "symlink"])
def test_an_unsafe_kernel_folder_is_not_used(how, tmp_path, monkeypatch):
    from blocks.trace import KernelCacheWarning, kernel_cache

    folder, reason = _unsafe(tmp_path, monkeypatch, how)
    before = sorted(p.name for p in folder.iterdir())
    with pytest.warns(KernelCacheWarning, match=reason):
        assert kernel_cache() is None
    tape, fns = _small_kernel({"mode-0755": 2.5, "another-owner": 3.5, "open-parent": 4.5,
                               "symlink": 5.5}[how])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", KernelCacheWarning)  # said once above
        fn = compile_kernel(fns)["k"]
    _check_values(fn, tape)  # compiled in memory
    assert sorted(p.name for p in folder.iterdir()) == before  # nothing written, so none read
    assert fn.py_func.__code__.co_filename.startswith("<formation_kernel_")
    assert not list(Path(tempfile.gettempdir()).glob("formation-tf-kernels-*"))


def test_a_kernel_folder_that_cannot_be_made_compiles_in_memory(tmp_path, monkeypatch):
    from blocks.trace import KernelCacheWarning, kernel_cache

    (tmp_path / "a-file").write_text("")
    monkeypatch.setenv("FORMATION_TF_CACHE", str(tmp_path / "a-file"))
    with pytest.warns(KernelCacheWarning, match="cannot be created"):
        assert kernel_cache() is None
    tape, fns = _small_kernel(6.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", KernelCacheWarning)
        _check_values(compile_kernel(fns)["k"], tape)


def test_the_kernel_folder_and_the_folders_made_above_it_are_private_under_any_umask(
        tmp_path, monkeypatch):
    """Under umask 002 (the usual one on Debian and Ubuntu) mkdir(parents=True) would make
    the folders above 0775, which the check refuses: every missing level is made 0700."""
    import stat

    from blocks.trace import kernel_cache

    monkeypatch.delenv("FORMATION_TF_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "fresh" / "xdg"))
    old = os.umask(0o002)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a KernelCacheWarning would fail the test
            folder = kernel_cache()
    finally:
        os.umask(old)
    assert folder == tmp_path / "fresh" / "xdg" / "formation-tf" / "kernels"
    for level in (folder, folder.parent, folder.parent.parent, folder.parent.parent.parent):
        assert stat.S_IMODE(level.stat().st_mode) == 0o700, level


def test_numba_cache_dir_is_checked_like_the_kernel_folder(tmp_path, monkeypatch):
    """numba reads its pickled cache from $NUMBA_CACHE_DIR where it is set: an open one
    means no disk cache at all."""
    from blocks.trace import KernelCacheWarning, kernel_cache

    monkeypatch.setenv("FORMATION_TF_CACHE", str(tmp_path / "mine"))
    shared = tmp_path / "shared-numba"
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(shared))
    with pytest.warns(KernelCacheWarning, match="shared-numba has mode 0777"):
        assert kernel_cache() is None
    shared.chmod(0o700)
    assert kernel_cache() == tmp_path / "mine" / "kernels"
