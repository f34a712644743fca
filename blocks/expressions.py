"""Basis functions rho(t) given as text, parsed safely and evaluated with second-order forward-mode jets.

Each node maps the jets ``(u, u', u'')`` of its operands to its own by the chain rule: one pass gives rho(t) and
its exact first and second derivatives. Grammar: numeric literals (int or float; not complex or bool; finite),
``t``, ``pi``, binary ``+ - * / **``, unary ``+ -``, parentheses, calls of ``sin cos exp sqrt tan tanh atan log
abs`` with one positional argument (``abs(u)'`` is ``sign(u) u'``, ``abs(u)''`` is ``sign(u) u''``), whitespace,
``#`` comments. Anything else raises :class:`ExpressionError`, as does text that is empty, not a ``str``, longer
than :data:`MAX_LENGTH` characters or nested deeper than :data:`MAX_DEPTH` levels. The text goes through
``ast.parse`` and a whitelist into closures over ``math`` (floats) or ``numpy`` (arrays); it is never evaluated.
A requested result that is not finite (``log(t-5)`` or ``1/t`` at ``t=0``, ``tan(u)`` within an ulp of a pole,
overflow) raises ExpressionError, without numpy warnings; an intermediate inf that maps back to a finite number
(``1/(1/t)`` at ``t=0`` gives 0) is accepted, as in IEEE arithmetic.
"""

import ast
import itertools
import math
import re
import unicodedata
import warnings
from types import SimpleNamespace

import numpy as np

__all__ = ["MAX_DEPTH", "MAX_LENGTH", "Expression", "ExpressionError", "parse_expression"]
MAX_LENGTH = 1000  # characters of expression text
MAX_DEPTH = 100  # nesting levels of operators and calls in the text
FUNCTIONS = ("sin", "cos", "exp", "sqrt", "tan", "tanh", "atan", "log", "abs")  # what users may call

class ExpressionError(ValueError):
    """An expression that is refused, or whose value is not finite; a one-line message.

    Parameters
    ----------
    reason, text, column : str, str or None, int or None
        What is wrong; the expression (None if the input was not a str), echoed repr-quoted and cut to ~80
        characters; the 0-based character index of the problem in it, if known. All kept as attributes.
    """

    def __init__(self, reason, text=None, column=None):
        self.reason, self.text, self.column = " ".join(str(reason).splitlines()), text, column
        msg = self.reason + ("" if column is None else f" at column {column}")
        if text is not None:  # a text over 80 characters is cut to a window around the column
            start = 0 if column is None or column < 54 or len(text) <= 80 else column - 20
            cut = text if len(text) <= 80 else text[start : start + 74]
            msg += f" in {'...' * (start > 0)}{cut!r}{'...' * (start + len(cut) < len(text))}"
        super().__init__(msg)

    def __reduce__(self):
        return (type(self), (self.reason, self.text, self.column))

class _Refused(Exception):
    """Internal: ``(reason, lineno, col_offset)`` of a refusal; :func:`_parse` makes it an ExpressionError."""

def _no(reason, node):
    raise _Refused(reason, node.lineno, node.col_offset)

# A jet function f(t, L) returns (u, u', u'') of its subexpression; L = _MATH for a Python float t (math raises
# where IEEE gives inf or NaN: _jet_at retries with numpy), _NUMPY for arrays. tan is inf within an ulp of a pole.
_MATH = SimpleNamespace(
    sin=math.sin, cos=math.cos, exp=math.exp, sqrt=math.sqrt, tanh=math.tanh, atan=math.atan, log=math.log,
    pow=math.pow, num=float, tan=lambda u: math.tan(u) if abs(math.cos(u)) > math.ulp(u) else math.inf)
_NUMPY = SimpleNamespace(
    sin=np.sin, cos=np.cos, exp=np.exp, sqrt=np.sqrt, tanh=np.tanh, atan=np.arctan, log=np.log, pow=np.power,
    num=np.float64, tan=lambda u: np.where(np.abs(np.cos(u)) > np.spacing(np.abs(u)), np.tan(u), np.inf))
_RULES = {  # name -> (L, u, u', u'') -> jet of name(u)
    "sin": lambda L, u, a, b: (s := L.sin(u), (c := L.cos(u)) * a, c * b - s * a * a),
    "cos": lambda L, u, a, b: (c := L.cos(u), -(s := L.sin(u)) * a, -s * b - c * a * a),
    "exp": lambda L, u, a, b: (e := L.exp(u), e * a, e * (b + a * a)),
    "sqrt": lambda L, u, a, b: (s := L.sqrt(u), (r := a / (2 * s)), (b - 2 * r * r) / (2 * s)),
    "tan": lambda L, u, a, b: (v := L.tan(u), (q := 1 + v * v) * a, q * (b + 2 * v * a * a)),
    "tanh": lambda L, u, a, b: (v := L.tanh(u), (q := 1 - v * v) * a, q * (b - 2 * v * a * a)),
    "atan": lambda L, u, a, b: (L.atan(u), (r := a / (q := 1 + u * u)), b / q - 2 * u * r * r),
    "log": lambda L, u, a, b: (L.log(u), (r := a / u), b / u - r * r),
    "abs": lambda L, u, a, b: (abs(u), (s := (u > 0) * 1.0 - (u < 0)) * a, s * b),
}

def _pow(L, x, y):
    """Jet of u**v = exp(v log u): with g = (v log u)' and h = (v log u)'', it is (w, w g, w (g^2 + h))."""
    (u, a, b), (v, c, d) = x, y
    w, lu, r = L.pow(u, v), L.log(u), a / u
    g, h = c * lu + v * r, d * lu + 2 * c * r + v * (b / u - r * r)
    return w, w * g, w * (g * g + h)

def _pown(L, x, y):
    """Jet of u**n for a constant n: (u^n, n u^(n-1) u', n (n-1) u^(n-2) u'^2 + n u^(n-1) u'')."""
    (u, a, b), n = x, y[0]
    p1, p2 = n * L.pow(u, n - 1) if n else 0.0, n * (n - 1) * L.pow(u, n - 2) if n * (n - 1) else 0.0
    return L.pow(u, n), p1 * a, p2 * a * a + p1 * b

_BINARY = {  # ast operator -> (L, jet, jet) -> jet
    ast.Add: lambda L, x, y: (x[0] + y[0], x[1] + y[1], x[2] + y[2]),
    ast.Sub: lambda L, x, y: (x[0] - y[0], x[1] - y[1], x[2] - y[2]),
    ast.Mult: lambda L, x, y: (x[0] * y[0], x[1] * y[0] + x[0] * y[1], x[2] * y[0] + 2 * x[1] * y[1] + x[0] * y[2]),
    ast.Div: lambda L, x, y: (q := x[0] / y[0], r := (x[1] - q * y[1]) / y[0], (x[2] - 2 * r * y[1] - q * y[2]) / y[0]),
    ast.Pow: _pow,
}

def _jet_at(f, t):  # f(t) for a Python float t: with math, or where math raises (1/0, sqrt(-1)) with IEEE numpy
    try:
        return f(t, _MATH)
    except (ArithmeticError, ValueError):
        with np.errstate(all="ignore"):
            return tuple(map(float, f(np.float64(t), _NUMPY)))

def _lift(x):  # a float constant as a jet function; a jet function unchanged
    return (lambda t, L: (L.num(x), 0.0, 0.0)) if type(x) is float else x

def _binop(op, a, b):
    """The jet function of ``a op b`` for floats or jet functions a, b; a float if both are floats."""
    fa, fb, s = type(a) is float, type(b) is float, -1.0 if op is ast.Sub else 1.0
    if fa != fb and op in (ast.Add, ast.Sub, ast.Mult):  # k*g + c for floats k, c: the common fast path
        g, k, c = ((b, a, 0.0) if fa else (a, b, 0.0)) if op is ast.Mult else (b, s, a) if fa else (a, 1.0, s * b)
        def f(t, L):
            u, du, ddu = g(t, L)
            return k * u + c, k * du, k * ddu
        return f
    g, h, rule = _lift(a), _lift(b), _pown if op is ast.Pow and fb else _BINARY[op]
    f = lambda t, L: rule(L, g(t, L), h(t, L))  # noqa: E731
    return float(_jet_at(f, 0.0)[0]) if fa and fb else f

_OPS = {ast.FloorDiv: "//", ast.Mod: "%", ast.MatMult: "@", ast.LShift: "<<", ast.RShift: ">>", ast.BitAnd: "&",
        ast.BitOr: "|", ast.BitXor: "^", ast.Not: "not", ast.Invert: "~"}
_SYNTAX = {getattr(ast, name): f"{what} not allowed" for what, names in [
    ("attribute access is", "Attribute"), ("subscripts are", "Subscript"), ("f-strings are", "JoinedStr"),
    ("assignment expressions (:=) are", "NamedExpr"), ("lambda is", "Lambda"), ("dicts are", "Dict"),
    ("tuples are", "Tuple"), ("comprehensions are", "ListComp SetComp DictComp GeneratorExp"), ("'await' is", "Await"),
    ("'and'/'or' are", "BoolOp"), ("sets are", "Set"), ("comparisons are", "Compare"), ("lists are", "List"),
    ("conditional expressions are", "IfExp"), ("'yield' is", "Yield YieldFrom")] for name in names.split()}
_ALLOWED = ", ".join(FUNCTIONS)

def _convert(node, depth):
    """Whitelisted ast node -> a float constant (folded) or a jet function; anything else raises _Refused."""
    if depth > MAX_DEPTH:
        _no(f"expression is nested too deeply (more than {MAX_DEPTH} levels)", node)
    if isinstance(node, ast.Constant):
        v = node.value
        if type(v) not in (int, float):  # also bool, None, Ellipsis
            _no(f"{'complex' if type(v) is complex else 'string'} literals are not allowed"
                if type(v) in (str, bytes, complex) else f"{v!r} is not allowed (only numbers, t and pi)", node)
        if type(v) is int and abs(v) >= 2**1024 - 2**970:  # the ints that float() cannot round to a finite value
            _no("numeric literal is too large", node)
        return float(v) if math.isfinite(v) else _no("numeric literal is not finite", node)
    if isinstance(node, ast.Name):
        if node.id in ("t", "pi"):
            return (lambda t, L: (t, 1.0, 0.0)) if node.id == "t" else math.pi
        _no(f"function {node.id!r} must be called with one argument" if node.id in FUNCTIONS
            else f"unsupported name {node.id!r}", node)
    if isinstance(node, ast.BinOp):
        if type(node.op) not in _BINARY:
            _no(f"operator {_OPS.get(type(node.op), '?')!r} is not allowed (allowed: + - * / **)", node)
        return _binop(type(node.op), _convert(node.left, depth + 1), _convert(node.right, depth + 1))
    if isinstance(node, ast.UnaryOp):
        if type(node.op) not in (ast.UAdd, ast.USub):
            _no(f"unary operator {_OPS.get(type(node.op), '?')!r} is not allowed", node)
        return _binop(ast.Mult, 1.0 if type(node.op) is ast.UAdd else -1.0, _convert(node.operand, depth + 1))
    if not isinstance(node, ast.Call):
        _no(_SYNTAX.get(type(node), f"unsupported syntax ({type(node).__name__})"), node)
    func, args = node.func, node.args
    if not isinstance(func, ast.Name):
        _no(f"attribute access ('.{func.attr}') is not allowed" if isinstance(func, ast.Attribute)
            else f"only calls of {_ALLOWED} are allowed", func)
    if func.id not in FUNCTIONS:
        _no(f"{func.id!r} is not a function" if func.id in ("t", "pi")
            else f"function {func.id!r} is not allowed (allowed: {_ALLOWED})", func)
    if node.keywords:
        _no(f"keyword arguments are not allowed in {func.id}()", node.keywords[0])
    for arg in (a for a in args if isinstance(a, ast.Starred)):
        _no(f"starred arguments are not allowed in {func.id}()", arg)
    if len(args) != 1:
        _no(f"function {func.id!r} takes exactly one argument ({len(args)} given)", node)
    g, rule = _lift(a := _convert(args[0], depth + 1)), _RULES[func.id]
    f = lambda t, L: rule(L, *g(t, L))  # noqa: E731
    return float(_jet_at(f, 0.0)[0]) if type(a) is float else f

def _column(src, lead, lineno, col, chars=False):
    """(1-based line, utf-8 byte or char offset in that line) -> 0-based index in the original text."""
    lines, starts = re.split(r"\r\n|\r|\n", src), [0] + [m.end() for m in re.finditer(r"\r\n|\r|\n", src)]
    i, col = min(max(lineno, 1), len(lines)) - 1, max(col, 0)
    col = col if chars else len(lines[i].encode("utf-8")[:col].decode("utf-8", errors="ignore"))
    return lead + starts[i] + min(col, len(lines[i]))

def _parse(text):
    """Validate `text`; return (its jet function, text as a plain str) or raise ExpressionError."""
    if not isinstance(text, str):
        hint = " (write a constant as a string, e.g. '3')" if isinstance(text, (int, float)) else ""
        raise ExpressionError(f"expression must be a str, not {type(text).__name__}{hint}")
    text = str.__str__(text)  # a plain str, whatever subclass came in
    src, lead = text.strip(), len(text) - len(text.lstrip())
    if len(text) > MAX_LENGTH or not src:
        too_long = f"expression is too long ({len(text)} characters, limit {MAX_LENGTH})"
        raise ExpressionError(too_long if src else "expression is empty", text)
    if ctrl := [i for i, ch in enumerate(text) if ch not in "\t\n\r" and unicodedata.category(ch) in ("Cc", "Cs")]:
        raise ExpressionError(f"control character {text[ctrl[0]]!r} is not allowed", text, ctrl[0])
    # parentheses make no ast nodes but count as nesting
    if deep := [i for i, d in enumerate(itertools.accumulate((c == "(") - (c == ")") for c in src)) if d > MAX_DEPTH]:
        raise ExpressionError(f"expression is nested too deeply (more than {MAX_DEPTH} levels)", text, lead + deep[0])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            module = ast.parse(src, mode="eval")
    except SyntaxError as err:
        col = None if None in (err.lineno, err.offset) else _column(src, lead, err.lineno, err.offset - 1, True)
        raise ExpressionError(f"syntax error: {err.msg}", text, col) from None
    except (ValueError, RecursionError, MemoryError) as err:
        raise ExpressionError(f"syntax error: {err}", text) from None
    dunder = [(n.lineno, n.col_offset, n.id) for n in ast.walk(module) if isinstance(n, ast.Name) and "__" in n.id]
    dunder += [(n.end_lineno, n.end_col_offset - len(n.attr.encode("utf-8")), n.attr)
               for n in ast.walk(module) if isinstance(n, ast.Attribute) and "__" in n.attr]
    try:
        if dunder:  # refused first, whatever else is wrong: the clearest sign of abuse
            raise _Refused(f"{min(dunder)[2]!r} is not allowed", *min(dunder)[:2])
        return _lift(_convert(module.body, 0)), text
    except _Refused as err:
        raise ExpressionError(err.args[0], text, _column(src, lead, *err.args[1:])) from None

class Expression:
    """A parsed rho(t): callable, with exact first and second derivatives, all three from one jet pass.

    ``Expression(text)`` is :func:`parse_expression`; attribute ``text`` is the source. The methods take `t` as a
    float (Python or numpy; they return floats) or array_like (arrays of its shape) and refuse non-finite results.

    Examples
    --------
    >>> rho = parse_expression("exp(-t/3)*sqrt(t+1)")
    >>> rho, rho(0.0), rho.d1(0.0), rho.d2(0.0), rho([[0.0, 3.0]]).round(6)
    (Expression('exp(-t/3)*sqrt(t+1)'), 1.0, 0.1666..., -0.4722..., array([[1.      , 0.735759]]))
    """

    def __init__(self, text):
        self._jet, self.text = _parse(text)

    def jet(self, t):
        """``(rho(t), rho'(t), rho''(t))``, from one evaluation of the jet arithmetic.

        Examples
        --------
        >>> parse_expression("t**3").jet(2.0)
        (8.0, 12.0, 12.0)
        >>> parse_expression("1/t").jet(0.0)
        Traceback (most recent call last):
        ...
        blocks.expressions.ExpressionError: not finite at t=0.0 in '1/t'
        """
        return self._eval(t, (0, 1, 2))

    def __call__(self, t):
        """rho(t); see :meth:`jet`."""
        return self._eval(t, (0,))[0]

    def d1(self, t):
        """d rho / dt; see :meth:`jet`."""
        return self._eval(t, (1,))[1]

    def d2(self, t):
        """d^2 rho / dt^2; see :meth:`jet`."""
        return self._eval(t, (2,))[2]

    def _eval(self, t, check):
        """The jet at `t`, after checking that its entries listed in `check` are finite."""
        scalar = type(t) is float or isinstance(t, (int, np.floating, np.integer))
        try:
            if scalar:
                r = _jet_at(self._jet, t := float(t))
            else:
                with np.errstate(all="ignore"):
                    t = np.asarray(t, dtype=float)
                    r = tuple(np.broadcast_to(x, t.shape).astype(float) for x in self._jet(t, _NUMPY))
        except OverflowError:  # float() of a huge int
            raise ExpressionError("t is too large for a float", self.text) from None
        except RecursionError:
            raise ExpressionError("expression is nested too deeply to evaluate", self.text) from None
        for i in check:
            ok = r[i] - r[i] == 0.0 if scalar else np.isfinite(r[i])  # inf - inf and nan - nan are nan
            if not (ok if scalar else ok.all()):
                at = t if scalar else float(t.flat[np.argmin(ok)])
                what = ("", "first derivative ", "second derivative ")[i]
                raise ExpressionError(f"{what}not finite at t={at!r}", self.text)
        return r

    def __repr__(self):
        return f"Expression({self.text!r})"

    def __str__(self):
        return self.text

    def __reduce__(self):
        return (Expression, (self.text,))

def parse_expression(text):
    """Parse rho(t) from `text` (grammar: module docstring) into an :class:`Expression`, or raise ExpressionError.

    Examples
    --------
    >>> parse_expression("sin(t, 2)")
    Traceback (most recent call last):
    ...
    blocks.expressions.ExpressionError: function 'sin' takes exactly one argument (2 given) at column 0 in 'sin(t, 2)'
    """
    return Expression(text)
