"""blocks.expressions: values, exact derivatives (second-order jets), refusals, and fuzzing."""

import math
import os
import pickle
import sys
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from blocks.expressions import FUNCTIONS, MAX_DEPTH, MAX_LENGTH, Expression, ExpressionError, parse_expression

TS = np.array([0.3, 1.7, 4.2, 12.5, 31.0])
ALLOWED = "sin, cos, exp, sqrt, tan, tanh, atan, log, abs"

# text -> numpy reference
REFERENCE = {
    "t": lambda t: t,
    "sin(0.1*t)": lambda t: np.sin(0.1 * t),
    "10*cos(2*pi*t/50) + t**2": lambda t: 10 * np.cos(2 * np.pi * t / 50) + t**2,
    "exp(-t/3)*sqrt(t+1)": lambda t: np.exp(-t / 3) * np.sqrt(t + 1),
    "(t+1)**(t/10)": lambda t: (t + 1) ** (t / 10),
    "-t**2/(1+t)": lambda t: -(t**2) / (1 + t),
    "2**t": lambda t: 2.0**t,
    "3": lambda t: np.full_like(t, 3.0),
    "+t - -2.5e-1": lambda t: t + 0.25,
}


def fd1(f, t, h):
    return (f(t + h) - f(t - h)) / (2 * h)


def fd2(f, t, h):
    return (f(t + h) - 2 * f(t) + f(t - h)) / h**2


# --------------------------------------------------------------------------
# Values
# --------------------------------------------------------------------------


@pytest.mark.parametrize("text", list(REFERENCE))
def test_values_match_numpy(text):
    rho, ref = parse_expression(text), REFERENCE[text]
    np.testing.assert_allclose(rho(TS), ref(TS), rtol=1e-13)
    for t in TS:
        value = rho(float(t))
        assert type(value) is float
        assert value == pytest.approx(float(ref(np.array(t))), rel=1e-13)


def test_shapes_and_types():
    rho = parse_expression("sin(t) + t")
    t2 = np.linspace(0, 1, 6).reshape(2, 3)
    assert rho(t2).shape == (2, 3)
    assert rho(np.array(2.0)).shape == ()
    assert type(rho(np.float32(2.0))) is float
    assert type(rho(np.int64(2))) is float
    assert type(rho(2)) is float
    np.testing.assert_array_equal(rho([0.0, 1.0]), rho(np.array([0.0, 1.0])))
    const = parse_expression("3")
    assert const(t2).shape == (2, 3) and np.all(const(t2) == 3.0)
    assert const.d1(t2).shape == (2, 3) and np.all(const.d1(t2) == 0.0)
    assert const.d2(t2).shape == (2, 3) and np.all(const.d2(t2) == 0.0)
    assert const.d1(5.0) == 0.0 and type(const.d1(5.0)) is float
    assert parse_expression("t").d2(np.zeros(4)).shape == (4,)


def test_text_repr_and_pickle():
    rho = parse_expression("sin(0.1*t)")
    assert rho.text == "sin(0.1*t)"
    assert repr(rho) == "Expression('sin(0.1*t)')"
    assert str(rho) == "sin(0.1*t)"
    assert isinstance(rho, Expression)
    assert Expression("sin(0.1*t)")(3.0) == rho(3.0)
    back = pickle.loads(pickle.dumps(rho))
    assert back.text == rho.text and back(3.0) == rho(3.0) and back.d2(3.0) == rho.d2(3.0)
    err = pickle.loads(pickle.dumps(_refusal("sin(foo)")))
    assert (err.reason, err.text, err.column) == ("unsupported name 'foo'", "sin(foo)", 4)


# --------------------------------------------------------------------------
# Derivatives
# --------------------------------------------------------------------------


@pytest.mark.parametrize("text", list(REFERENCE))
@pytest.mark.parametrize("t", [0.5, 2.0, 7.3, 20.0])
def test_derivatives_match_finite_differences(text, t):
    rho = parse_expression(text)
    d1, d2 = rho.d1(t), rho.d2(t)
    scale = max(1.0, abs(rho(t)))
    assert abs(d1 - fd1(rho, t, 1e-4 * max(1.0, t))) < 1e-6 * max(scale, abs(d1))
    assert abs(d2 - fd2(rho, t, 1e-3 * max(1.0, t))) < 1e-5 * max(scale, abs(d2))
    # d2 is also the derivative of d1
    assert abs(d2 - fd1(rho.d1, t, 1e-4 * max(1.0, t))) < 1e-6 * max(1.0, abs(rho.d1(t)), abs(d2))
    np.testing.assert_allclose(rho.d1(TS), [rho.d1(float(s)) for s in TS], rtol=1e-12)
    np.testing.assert_allclose(rho.d2(TS), [rho.d2(float(s)) for s in TS], rtol=1e-12)


@pytest.mark.parametrize(
    "text, d1, d2",
    [
        ("sin(0.1*t)", lambda t: 0.1 * np.cos(0.1 * t), lambda t: -0.01 * np.sin(0.1 * t)),
        (
            "10*cos(2*pi*t/50) + t**2",
            lambda t: -10 * (2 * np.pi / 50) * np.sin(2 * np.pi * t / 50) + 2 * t,
            lambda t: -10 * (2 * np.pi / 50) ** 2 * np.cos(2 * np.pi * t / 50) + 2,
        ),
        ("2**t", lambda t: np.log(2) * 2**t, lambda t: np.log(2) ** 2 * 2**t),
        (
            "(t+1)**(t/10)",
            lambda t: (t + 1) ** (t / 10) * (np.log(t + 1) / 10 + t / (10 * (t + 1))),
            lambda t: (t + 1) ** (t / 10)
            * ((np.log(t + 1) / 10 + t / (10 * (t + 1))) ** 2 + 1 / (5 * (t + 1)) - t / (10 * (t + 1) ** 2)),
        ),
        ("t**3", lambda t: 3 * t**2, lambda t: 6 * t),
        ("sqrt(t)", lambda t: 0.5 / np.sqrt(t), lambda t: -0.25 * t**-1.5),
        ("exp(-t/3)", lambda t: -np.exp(-t / 3) / 3, lambda t: np.exp(-t / 3) / 9),
    ],
)
def test_derivatives_match_hand_formulas(text, d1, d2):
    rho = parse_expression(text)
    np.testing.assert_allclose(rho.d1(TS), d1(TS), rtol=1e-12)
    np.testing.assert_allclose(rho.d2(TS), d2(TS), rtol=1e-12)


# --------------------------------------------------------------------------
# The jet rules of each function, against math
# --------------------------------------------------------------------------

# name -> (value, closed-form d/dt, closed-form d2/dt2) of name(t), from math only, and where it is defined
FUNCTION_MATH = {
    "sin": (math.sin, math.cos, lambda t: -math.sin(t)),
    "cos": (math.cos, lambda t: -math.sin(t), lambda t: -math.cos(t)),
    "exp": (math.exp, math.exp, math.exp),
    "sqrt": (math.sqrt, lambda t: 0.5 / math.sqrt(t), lambda t: -0.25 * t**-1.5),
    "tan": (math.tan, lambda t: 1 / math.cos(t) ** 2, lambda t: 2 * math.sin(t) / math.cos(t) ** 3),
    "tanh": (math.tanh, lambda t: 1 / math.cosh(t) ** 2, lambda t: -2 * math.sinh(t) / math.cosh(t) ** 3),
    "atan": (math.atan, lambda t: 1 / (1 + t * t), lambda t: -2 * t / (1 + t * t) ** 2),
    "log": (math.log, lambda t: 1 / t, lambda t: -1 / t**2),
    "abs": (abs, lambda t: math.copysign(1.0, t), lambda t: 0.0),
}
FUNCTION_TS = {name: [0.37, 1.3, 2.9] if name in ("sqrt", "log") else [0.37, 1.3, -2.1] for name in FUNCTION_MATH}


def fd5(f, t, h):
    """Fourth-order central differences (d1, d2) of a plain math function: error O(h^4), rounding ~eps/h^2."""
    m2, m1, z, p1, p2 = (f(t + k * h) for k in (-2, -1, 0, 1, 2))
    return (m2 - 8 * m1 + 8 * p1 - p2) / (12 * h), (-m2 + 16 * m1 - 30 * z + 16 * p1 - p2) / (12 * h * h)


def test_function_table_is_the_grammar():
    assert set(FUNCTION_MATH) == set(FUNCTIONS) and len(FUNCTIONS) == 9


@pytest.mark.parametrize("name, t", [(n, t) for n, ts in FUNCTION_TS.items() for t in ts])
def test_function_jets_match_finite_differences_and_closed_forms(name, t):
    value, d1, d2 = FUNCTION_MATH[name]
    fd1_, fd2_ = fd5(value, t, 1e-3)
    rho = parse_expression(f"{name}(t)")
    jet = rho.jet(t)
    assert all(type(v) is float for v in jet)
    assert jet[0] == pytest.approx(value(t), rel=1e-15, abs=1e-300)
    assert jet[1] == pytest.approx(fd1_, rel=1e-8, abs=1e-10)
    assert jet[2] == pytest.approx(fd2_, rel=1e-6, abs=1e-6)
    assert jet[1] == pytest.approx(d1(t), rel=1e-14, abs=1e-300)
    assert jet[2] == pytest.approx(d2(t), rel=1e-13, abs=1e-300)
    assert jet == (rho(t), rho.d1(t), rho.d2(t))


@pytest.mark.parametrize("name", list(FUNCTION_MATH))
def test_function_jets_through_the_chain_rule(name):
    # name(u) with u = 0.8*t + 0.1*t**2 (+1 where the domain needs it): u' = 0.8 + 0.2 t, u'' = 0.2
    shift = 1.0 if name in ("sqrt", "log") else 0.0
    value = FUNCTION_MATH[name][0]
    ref = lambda t: value(0.8 * t + 0.1 * t**2 + shift)  # noqa: E731
    rho = parse_expression(f"{name}(0.8*t + 0.1*t**2 + {shift})")
    for t in [0.37, 1.3, 2.2] if shift else [0.37, 1.3, -2.1]:
        fd1_, fd2_ = fd5(ref, t, 1e-3)
        v, d1, d2 = rho.jet(t)
        assert v == pytest.approx(ref(t), rel=1e-14)
        assert d1 == pytest.approx(fd1_, rel=1e-8, abs=1e-9), (name, t)
        assert d2 == pytest.approx(fd2_, rel=1e-6, abs=1e-6), (name, t)
        u, du, ddu = 0.8 * t + 0.1 * t**2 + shift, 0.8 + 0.2 * t, 0.2
        f1, f2 = FUNCTION_MATH[name][1](u), FUNCTION_MATH[name][2](u)
        assert d1 == pytest.approx(f1 * du, rel=1e-13)  # chain rule: f'(u) u'
        assert d2 == pytest.approx(f2 * du * du + f1 * ddu, rel=1e-12)  # f''(u) u'^2 + f'(u) u''


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(sorted(FUNCTION_MATH)), st.floats(-3.0, 3.0))
def test_fuzz_function_jets_match_finite_differences(name, t):
    if name in ("sqrt", "log"):
        t = abs(t) + 0.2
    if name == "tan":
        assume(abs(math.cos(t)) > 0.2)  # away from the poles, where fd5 is well conditioned
    if name == "abs":
        assume(abs(t) > 0.01)  # the stencil must not straddle the kink
    value = FUNCTION_MATH[name][0]
    fd1_, fd2_ = fd5(value, t, 1e-3)
    _, d1, d2 = parse_expression(f"{name}(t)").jet(t)
    assert d1 == pytest.approx(fd1_, rel=1e-8, abs=1e-9)
    assert d2 == pytest.approx(fd2_, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize(
    "text, d1, d2",
    [
        (  # worked by hand: T = tan(0.3t), S = 1 + T^2, T' = 0.3 S, S' = 0.6 T S
            "tan(0.3*t)*exp(-t)",
            lambda t: (0.3 * (1 + np.tan(0.3 * t) ** 2) - np.tan(0.3 * t)) * np.exp(-t),
            lambda t: (0.18 * np.tan(0.3 * t) * (1 + np.tan(0.3 * t) ** 2) - 0.6 * (1 + np.tan(0.3 * t) ** 2)
                       + np.tan(0.3 * t)) * np.exp(-t),
        ),
        ("log(1 + t**2)", lambda t: 2 * t / (1 + t**2), lambda t: (2 - 2 * t**2) / (1 + t**2) ** 2),
        (
            "t*atan(2*t)",
            lambda t: np.arctan(2 * t) + 2 * t / (1 + 4 * t**2),
            lambda t: 2 / (1 + 4 * t**2) + (2 - 8 * t**2) / (1 + 4 * t**2) ** 2,
        ),
        (
            "tanh(t)**2",
            lambda t: 2 * np.tanh(t) / np.cosh(t) ** 2,
            lambda t: 2 / np.cosh(t) ** 4 - 4 * np.tanh(t) ** 2 / np.cosh(t) ** 2,
        ),
        ("abs(t - 1)*t", lambda t: np.where(t > 1, 2 * t - 1, 1 - 2 * t), lambda t: np.where(t > 1, 2.0, -2.0)),
        ("sqrt(log(t + 2))", lambda t: 0.5 / ((t + 2) * np.sqrt(np.log(t + 2))),
         lambda t: -(2 * np.log(t + 2) + 1) / (4 * (t + 2) ** 2 * np.log(t + 2) ** 1.5)),
    ],
)
def test_new_functions_in_compounds_match_hand_formulas(text, d1, d2):
    ts = np.array([0.37, 1.3, -0.9, 2.6])
    rho = parse_expression(text)
    np.testing.assert_allclose(rho.d1(ts), d1(ts), rtol=1e-12)
    np.testing.assert_allclose(rho.d2(ts), d2(ts), rtol=1e-12)
    values = rho(ts)
    for i, t in enumerate(ts):  # the scalar (math) path agrees with the array (numpy) path and the formulas
        np.testing.assert_allclose(rho.jet(float(t)), [values[i], d1(t), d2(t)], rtol=1e-12)


@pytest.mark.parametrize("text", ["tan(0.3*t)*exp(-t)", "abs(sin(t)) + log(t*t + 1)", "atan(t)/tanh(t + 5)", "t"])
def test_jet_of_arrays_is_elementwise(text):
    rho = parse_expression(text)
    ts = np.array([[0.37, 1.3, -2.1], [4.0, -0.5, 2.5]])
    jet = rho.jet(ts)
    assert len(jet) == 3 and all(type(j) is np.ndarray and j.shape == ts.shape for j in jet)
    for k, fn in enumerate((rho, rho.d1, rho.d2)):
        scalars = np.array([[fn(float(t)) for t in row] for row in ts])
        np.testing.assert_allclose(jet[k], scalars, rtol=1e-12, atol=1e-15)  # math and numpy differ by ulps
        np.testing.assert_array_equal(fn(ts), jet[k])
    assert rho.jet(np.array(1.3))[0].shape == ()
    assert parse_expression("2.5").jet(ts)[2].shape == ts.shape


def test_abs_kink_and_sign():
    rho = parse_expression("abs(t)")
    assert rho.jet(0.0) == (0.0, 0.0, 0.0)  # sign(0) = 0
    assert rho.jet(-2.1) == (2.1, -1.0, 0.0) and rho.jet(1.3) == (1.3, 1.0, 0.0)
    np.testing.assert_array_equal(rho.d1(np.array([-1.0, 0.0, 2.0])), [-1.0, 0.0, 1.0])


@pytest.mark.parametrize(
    "text, t, which, needle",
    [
        ("log(t)", 0.0, "value", "not finite at t=0.0"),
        ("log(t)", -1.0, "value", "not finite at t=-1.0"),
        ("log(t)", 0.0, "d1", "first derivative not finite at t=0.0"),
        ("log(t - 5)", 0.0, "jet", "not finite at t=0.0"),
        ("log(t)", np.array([1.0, 0.5, -2.0, 3.0]), "value", "not finite at t=-2.0"),
        ("log(0)", 1.0, "value", "not finite at t=1.0"),
        ("log(-1)", 1.0, "jet", "not finite at t=1.0"),
        ("tan(t)", math.pi / 2, "value", f"not finite at t={math.pi / 2!r}"),
        ("tan(t)", -math.pi / 2, "d1", "first derivative not finite"),
        ("tan(t)", 3 * math.pi / 2, "d2", "second derivative not finite"),
        ("tan(2*t)", math.pi / 4, "jet", f"not finite at t={math.pi / 4!r}"),
        ("tan(t)", np.array([0.0, 1.0, math.pi / 2]), "value", f"not finite at t={math.pi / 2!r}"),
        ("tan(pi/2)", 0.0, "value", "not finite at t=0.0"),
        ("tanh(t)*exp(t)", 1000.0, "value", "not finite at t=1000.0"),
        ("atan(t)/t", 0.0, "value", "not finite at t=0.0"),
        ("abs(t)**0.5", 0.0, "d1", "first derivative not finite"),
    ],
)
def test_new_functions_refuse_bad_domains_without_warnings(text, t, which, needle):
    rho = parse_expression(text)  # parsing is fine: the domain is a property of t
    fn = {"value": rho, "d1": rho.d1, "d2": rho.d2, "jet": rho.jet}[which]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ExpressionError) as info:
            fn(t)
    assert needle in str(info.value) and info.value.text == text and info.value.column is None


def test_tan_near_a_pole_is_finite():
    # only floats within an ulp of a pole are refused; a millionth away, tan is just large
    for t in (math.pi / 2 - 1e-6, math.pi / 2 + 1e-6, math.nextafter(math.pi / 2, 0.0) - 1e-12):
        v, d1, d2 = parse_expression("tan(t)").jet(t)
        assert v == pytest.approx(math.tan(t), rel=1e-9) and d1 == pytest.approx(1 + math.tan(t) ** 2, rel=1e-9)
        assert np.isfinite(d2)
    np.testing.assert_allclose(parse_expression("tan(t)")(np.array([1.0, 1.5])), np.tan([1.0, 1.5]), rtol=1e-15)


def test_long_products_are_accepted():
    # the symbolic engine refused this ("too complex": its d2 tree was too big); jets cost one pass per node
    rho = parse_expression("*".join(["t"] * 40))
    assert rho.jet(1.1) == pytest.approx((1.1**40, 40 * 1.1**39, 40 * 39 * 1.1**38), rel=1e-13)


# --------------------------------------------------------------------------
# Non-finite values
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, t, which, needle",
    [
        ("sqrt(t-5)", 0.0, "value", "not finite at t=0.0"),
        ("1/t", 0.0, "value", "not finite at t=0.0"),
        ("1/t", 0.0, "d1", "first derivative not finite at t=0.0"),
        ("sqrt(t)", 0.0, "d1", "first derivative not finite"),
        ("t**1.5", 0.0, "d2", "second derivative not finite"),
        ("exp(t)", 1000.0, "value", "not finite at t=1000.0"),
        ("t**0.5", -1.0, "value", "not finite at t=-1.0"),
        ("(-8)**(1/3)", 1.0, "value", "not finite"),
        ("10**400", 1.0, "value", "not finite"),
        ("sin(t)", math.inf, "value", "not finite at t=inf"),
        ("sqrt(t-5)", np.array([9.0, 6.0, 3.0, 0.0]), "value", "not finite at t=3.0"),
        ("1/t", np.array([[1.0, 2.0], [0.0, 3.0]]), "d2", "second derivative not finite at t=0.0"),
    ],
)
def test_not_finite_raises_without_warnings(text, t, which, needle):
    rho = parse_expression(text)
    fn = {"value": rho, "d1": rho.d1, "d2": rho.d2}[which]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ExpressionError) as info:
            fn(t)
    assert needle in str(info.value)
    assert info.value.text == text and info.value.column is None
    assert "\n" not in str(info.value)


def test_intermediate_overflow_is_ieee():
    # Only the final value is checked; math and numpy paths agree on it.
    assert parse_expression("1/(1/t)")(0.0) == 0.0
    assert parse_expression("exp(-exp(1000*t))")(1.0) == 0.0
    np.testing.assert_array_equal(parse_expression("exp(-exp(1000*t))")(np.array([1.0, 2.0])), [0.0, 0.0])


# --------------------------------------------------------------------------
# Refusals
# --------------------------------------------------------------------------


def _refusal(text):
    with pytest.raises(ExpressionError) as info:
        parse_expression(text)
    return info.value


REFUSED = [
    # text, expected column (None: not known), substring of the reason
    ("__import__('os').system('echo pwned')", 0, "'__import__' is not allowed"),
    ("t.__class__", 2, "'__class__' is not allowed"),
    ("t.real", 0, "attribute access"),
    ("[t]", 0, "lists are not allowed"),
    ("(t, 1)", 0, "tuples are not allowed"),
    ("t[0]", 0, "subscripts"),
    ("t if 1 else 2", 0, "conditional"),
    ("sin(t, 2)", 0, "exactly one argument (2 given)"),
    ("sin()", 0, "exactly one argument (0 given)"),
    ("sin(x=t)", 4, "keyword arguments"),
    ("sin(*t)", 4, "starred"),
    ("erf(t)", 0, f"function 'erf' is not allowed (allowed: {ALLOWED})"),
    ("max(t, 1)", 0, "function 'max' is not allowed"),
    ("log", 0, "'log' must be called"),
    ("tan(t, 1)", 0, "function 'tan' takes exactly one argument (2 given)"),
    ("foo", 0, "unsupported name 'foo'"),
    ("e", 0, "unsupported name 'e'"),
    ("2*x + t", 2, "unsupported name 'x'"),
    ("sin", 0, "must be called"),
    ("t(1)", 0, "'t' is not a function"),
    ("np.sin(t)", 0, "attribute access"),
    ("sin(t)(t)", 0, "only calls of"),
    ("'a'", 0, "string literals"),
    ("b'a'", 0, "string literals"),
    ("f'{t}'", 0, "f-strings"),
    ("1j", 0, "complex literals"),
    ("2 + 3j", 4, "complex literals"),
    ("True", 0, "True is not allowed"),
    ("None", 0, "None is not allowed"),
    ("...", 0, "Ellipsis is not allowed"),
    ("1e999", 0, "not finite"),
    ("sin(", 3, "syntax error"),
    ("sin(0.1*", 3, "syntax error"),
    ("t ** ** 2", 5, "syntax error"),
    ("t;1", 1, "syntax error"),
    ("t\nimport os", 2, "syntax error"),
    ("t +\n foo", 3, "syntax error"),
    ("", None, "empty"),
    ("   \t ", None, "empty"),
    ("t" + "+t" * 999, None, "too long"),
    ("(" * 500 + "t" + ")" * 500, None, "too long"),
    ("(" * 300 + "t" + ")" * 300, MAX_DEPTH, "nested too deeply"),
    ("sin(" * 150 + "t" + ")" * 150, None, "nested too deeply"),
    ("-" * 500 + "t", None, "nested too deeply"),
    ("t" + "+t" * 200, None, "nested too deeply"),
    ("lambda: 1", 0, "lambda"),
    ("(t := 1)", 1, "assignment"),
    ("t < 1", 0, "comparisons"),
    ("t and 1", 0, "'and'/'or'"),
    ("not t", 0, "unary operator 'not'"),
    ("~t", 0, "unary operator '~'"),
    ("t // 2", 0, "operator '//'"),
    ("t % 2", 0, "operator '%'"),
    ("t @ t", 0, "operator '@'"),
    ("[x for x in t]", 0, "comprehensions"),
    ("{}", 0, "dicts"),
    ("t\x00", 1, "control character"),
    ("t + \x1b[2J", 4, "control character"),
    ("  foo", 2, "unsupported name 'foo'"),
    ("é + foo", 0, "unsupported name 'é'"),
    ("t + (é * foo)", 5, "unsupported name 'é'"),
    ("t + yield", None, "syntax error"),
]


@pytest.mark.parametrize("text, column, needle", REFUSED, ids=lambda v: repr(v)[:30] if isinstance(v, str) else None)
def test_refused(text, column, needle):
    err = _refusal(text)
    msg = str(err)
    assert "\n" not in msg and "\r" not in msg
    assert needle in err.reason and needle in msg
    assert err.text == text
    assert len(msg) < 250
    if column is not None:
        assert err.column == column
        assert f"at column {column}" in msg
    else:
        assert err.column is None or f"at column {err.column}" in msg


def test_exact_messages():
    assert str(_refusal("sin(foo)")) == "unsupported name 'foo' at column 4 in 'sin(foo)'"
    assert str(_refusal("erf(t)")) == (
        "function 'erf' is not allowed (allowed: sin, cos, exp, sqrt, tan, tanh, atan, log, abs)"
        " at column 0 in 'erf(t)'"
    )
    assert str(_refusal("sin(0.1*")) == "syntax error: '(' was never closed at column 3 in 'sin(0.1*'"
    assert str(_refusal("t\nimport os")) == r"syntax error: invalid syntax at column 2 in 't\nimport os'"
    long_err = _refusal("t + " * 40 + "foo")
    assert "..." in str(long_err) and "foo'" in str(long_err) and long_err.column == 160


@pytest.mark.parametrize(
    "text, name",
    [("(t\r+ foo)", "foo"), ("(t\r\n+ foo)", "foo"), ("(t\n\n  + foo)", "foo"), ("(t # é\n+ 2*bar)", "bar"), ("'ééé' + __x__", "__x__"), ("ééé.__class__", "__class__")],
)
def test_columns_are_character_offsets(text, name):
    err = _refusal(text)
    assert text[err.column :].startswith(name)


def test_recursion_error_never_escapes():
    rho = parse_expression("(t*" * 90 + "t" + ")" * 90)  # accepted; its jet closures are ~90 calls deep
    depth, frame = 0, sys._getframe()
    while frame is not None:
        depth, frame = depth + 1, frame.f_back
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(depth + 40)
    try:
        with pytest.raises(ExpressionError, match="nested too deeply to evaluate"):
            rho.d2(0.5)
    finally:
        sys.setrecursionlimit(old)
    assert rho.d2(0.5) == pytest.approx(91 * 90 * 0.5**89)


def test_huge_int_t():
    with pytest.raises(ExpressionError, match="too large"):
        parse_expression("t")(10**400)


@pytest.mark.parametrize("value", [3, 2.5, None, b"t", ["t"], np.float64(1.0)])
def test_non_str_refused(value):
    with pytest.raises(ExpressionError) as info:
        parse_expression(value)
    assert "must be a str" in str(info.value) and "\n" not in str(info.value)


def test_accepted_edge_cases():
    assert parse_expression(" t ")(2.0) == 2.0
    assert parse_expression("(t\n + 1)")(2.0) == 3.0
    assert parse_expression("t  # linear")(2.0) == 2.0
    assert parse_expression("1_000*t + 0x10")(1.0) == 1016.0
    assert parse_expression("2**-t")(1.0) == 0.5
    assert parse_expression("-(-t)")(2.0) == 2.0
    assert parse_expression("pi")(0.0) == math.pi
    assert parse_expression("(" * MAX_DEPTH + "t" + ")" * MAX_DEPTH)(1.0) == 1.0
    assert parse_expression("-" * MAX_DEPTH + "t")(1.0) == 1.0
    assert parse_expression("t" + " " * (MAX_LENGTH - 1))(1.0) == 1.0


def test_import_injection_has_no_side_effect(monkeypatch, tmp_path):
    calls = []
    monkeypatch.setattr(os, "system", lambda cmd: calls.append(cmd) or 0)
    marker = tmp_path / "pwned"
    attacks = [
        "__import__('os').system('echo pwned')",
        f"__import__('pathlib').Path({str(marker)!r}).touch()",
        f"open({str(marker)!r}, 'w')",
        "().__class__.__base__.__subclasses__()",
        "t\nimport os; os.system('echo pwned')",
    ]
    for text in attacks:
        with pytest.raises(ExpressionError) as info:
            parse_expression(text)
        assert "\n" not in str(info.value)
    assert calls == []
    assert not marker.exists()


# --------------------------------------------------------------------------
# Fuzzing
# --------------------------------------------------------------------------

GRAMMAR_CHARS = "t pi sin cos exp sqrt tan tanh atan log abs ()+-*/.0123456789e_jx[],=:'\n"


def _parse_or_refuse(text):
    try:
        return parse_expression(text)
    except ExpressionError as err:
        assert "\n" not in str(err)
        assert isinstance(err.reason, str)
        assert err.column is None or (isinstance(err.column, int) and 0 <= err.column <= len(text))
        return None


def _eval_or_refuse(fn, t):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            value = fn(t)
        except ExpressionError as err:
            assert "not finite" in str(err) and "\n" not in str(err)
            return None
    assert np.all(np.isfinite(value))
    return value


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.text(max_size=60), st.text(alphabet=GRAMMAR_CHARS, max_size=40)))
def test_fuzz_text(text):
    rho = _parse_or_refuse(text)
    if rho is not None:
        for fn in (rho, rho.d1, rho.d2):
            value = _eval_or_refuse(fn, 1.3)
            assert value is None or type(value) is float
            _eval_or_refuse(fn, np.array([0.0, -2.0, 7.5]))


_LEAVES = st.one_of(
    st.just("t"),
    st.just("pi"),
    st.integers(0, 9).map(str),
    st.floats(0.05, 5.0).map(lambda x: repr(round(x, 3))),
)


def _join(parts):
    a, op, b, pa, pb = parts
    return f"{f'({a})' if pa else a}{op}{f'({b})' if pb else b}"


def _extend(children):
    return st.one_of(
        st.tuples(children, st.sampled_from(["+", "-", "*", "/", "**", " + ", " * "]), children, st.booleans(), st.booleans()).map(_join),
        children.map(lambda a: f"-({a})"),
        st.tuples(st.sampled_from(FUNCTIONS), children).map(lambda p: f"{p[0]}({p[1]})"),
    )


EXPRESSIONS = st.recursive(_LEAVES, _extend, max_leaves=8)


@settings(max_examples=200, deadline=None)
@given(EXPRESSIONS, st.sampled_from([0.0, -1.5, 0.7, 3.0, 40.0]))
def test_fuzz_grammar_parses_and_evaluates(text, t):
    rho = parse_expression(text)  # always valid grammar
    assert rho.text == text
    ts = np.array([t, t + 0.25])
    for fn in (rho, rho.d1, rho.d2):
        _eval_or_refuse(fn, t)
        value = _eval_or_refuse(fn, ts)
        assert value is None or value.shape == ts.shape
    jet = _eval_or_refuse(rho.jet, t)  # one pass gives exactly what the three separate calls give
    if jet is not None:
        assert jet == (rho(t), rho.d1(t), rho.d2(t)) and all(type(v) is float for v in jet)


def _fd_checked(f, t):
    """Central difference of f at t, or reject if f is not smooth/well-conditioned there."""
    h = 1e-4
    try:
        values = [f(t + k * h) for k in (-2, -1, 0, 1, 2)]
    except ExpressionError:
        assume(False)
    assume(all(abs(v) < 1e4 for v in values))
    fd_h = (values[3] - values[1]) / (2 * h)
    fd_2h = (values[4] - values[0]) / (4 * h)
    scale = max(1.0, abs(fd_h))
    assume(abs(fd_h - fd_2h) < 1e-7 * scale)  # truncation and rounding error both small
    return fd_h, scale


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(EXPRESSIONS, st.floats(0.2, 3.0))
def test_fuzz_derivatives_match_finite_differences(text, t):
    rho = parse_expression(text)
    fd, scale = _fd_checked(rho, t)
    try:
        d1 = rho.d1(t)
    except ExpressionError:
        assume(False)
    assert abs(d1 - fd) <= 1e-6 * scale, (text, t, d1, fd)
    fd2_, scale2 = _fd_checked(rho.d1, t)
    d2 = rho.d2(t)
    assert abs(d2 - fd2_) <= 1e-6 * scale2, (text, t, d2, fd2_)
