"""Reference basis functions rho(t) given as text, parsed safely and differentiated exactly.

Scenario files give each rho(t) as a string such as ``"sin(0.1*t)"`` or
``"10*cos(2*pi*t/50) + t**2"``. :func:`parse_expression` turns it into an
:class:`Expression`: a callable that returns rho(t), with exact first and
second time derivatives (:meth:`Expression.d1`, :meth:`Expression.d2`).

Grammar
-------
Only this is accepted; anything else raises :class:`ExpressionError`:

* numeric literals (int or float; not complex, not bool, finite),
* the name ``t`` and the constant ``pi``,
* binary ``+ - * / **``, unary ``+ -`` and parentheses,
* calls of ``sin cos exp sqrt`` with exactly one positional argument.

Whitespace (including newlines inside parentheses) and ``#`` comments are
ignored as in Python.

Safety
------
The text is parsed with ``ast.parse(text, mode="eval")`` and the syntax tree
is walked with a whitelist into this module's own small node classes. No
text is ever evaluated: nothing here calls ``eval``, ``exec``, ``compile`` to
code objects or ``sympify``. Evaluation runs nested closures over ``math``
(Python floats) or ``numpy`` (arrays) functions built from the node tree.
Inputs that are empty, longer than :data:`MAX_LENGTH` characters, not a
``str``, or nested deeper than :data:`MAX_DEPTH` levels are refused, as are
expressions whose second derivative would exceed :data:`MAX_NODES` nodes.

Values
------
A value that is not finite (``sqrt(t-5)`` at ``t=0``, ``1/t`` at ``t=0``,
overflow) raises :class:`ExpressionError` instead of returning NaN or inf;
no numpy ``RuntimeWarning`` is emitted. Only the final result is checked: an
intermediate inf that the expression maps back to a finite number (``1/(1/t)``
at ``t=0`` gives 0) is accepted, as in IEEE arithmetic.

Examples
--------
>>> rho = parse_expression("10*cos(2*pi*t/50) + t**2")
>>> rho(0.0), rho.d1(0.0), rho.d2(0.0)
(10.0, 0.0, 1.842...)
>>> parse_expression("t**3").derivative().text
'3*t**2'
>>> parse_expression("sin(t, 2)")
Traceback (most recent call last):
...
blocks.expressions.ExpressionError: function 'sin' takes exactly one argument (2 given) at column 0 in 'sin(t, 2)'
"""

import ast
import math
import re
import unicodedata
import warnings

import numpy as np

__all__ = ["MAX_DEPTH", "MAX_LENGTH", "MAX_NODES", "Expression", "ExpressionError", "parse_expression"]

MAX_LENGTH = 1000  # characters of expression text
MAX_DEPTH = 100  # nesting levels of operators and calls in the text
MAX_NODES = 20_000  # nodes of the (expanded) second-derivative tree

FUNCTIONS = ("sin", "cos", "exp", "sqrt")  # what users may call
_SHOW = 80  # characters of text echoed in an error message


# --------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------


def _one_line(s):
    return " ".join(str(s).splitlines())


def _show(text, column):
    """The text as a one-line, repr-quoted snippet of at most ~_SHOW characters."""
    if len(text) <= _SHOW:
        return repr(text)
    width = _SHOW - 6
    start = 0 if column is None or column < width - 20 else column - 20
    snippet = text[start : start + width]
    head = "..." if start > 0 else ""
    tail = "..." if start + width < len(text) else ""
    return head + repr(snippet) + tail


class ExpressionError(ValueError):
    """An expression that is refused, or whose value is not finite; a one-line message.

    Parameters
    ----------
    reason : str
        What is wrong, e.g. ``"unsupported name 'foo'"``.
    text : str or None
        The expression text (None when the input was not a str).
    column : int or None
        0-based character index into `text` where the problem is, if known.

    Attributes
    ----------
    reason, text, column
        As given. ``str(err)`` is ``"<reason> at column <column> in '<text>'"``
        (the parts that are known), always on one line: the text is echoed
        repr-quoted (newlines escaped) and cut to about 80 characters.

    Examples
    --------
    >>> try:
    ...     parse_expression("sin(foo)")
    ... except ExpressionError as err:
    ...     print(err)
    ...     print(err.reason, err.column, err.text, isinstance(err, ValueError))
    unsupported name 'foo' at column 4 in 'sin(foo)'
    unsupported name 'foo' 4 sin(foo) True
    """

    def __init__(self, reason, text=None, column=None):
        self.reason = _one_line(reason)
        self.text = text
        self.column = column
        msg = self.reason
        if column is not None:
            msg += f" at column {column}"
        if text is not None:
            msg += f" in {_show(text, column)}"
        super().__init__(msg)

    def __reduce__(self):
        return (type(self), (self.reason, self.text, self.column))


class _Refused(Exception):
    """Internal: raised by the tree walker, turned into ExpressionError with a column."""

    def __init__(self, reason, node=None, lineno=None, col=None):
        super().__init__(reason)
        self.reason = reason
        if node is not None:
            lineno, col = getattr(node, "lineno", None), getattr(node, "col_offset", None)
        self.lineno, self.col = lineno, col


# --------------------------------------------------------------------------
# Node classes (immutable by convention; subtrees may be shared)
# --------------------------------------------------------------------------


class _Node:
    __slots__ = ("const",)  # True if the subtree does not depend on t
    prec = 9  # printing precedence: 1 + -, 2 * /, 3 unary -, 4 **, 9 atom


class Num(_Node):
    """A finite float constant."""

    __slots__ = ("value",)

    def __init__(self, value):
        self.value = float(value)
        self.const = True

    @property
    def prec(self):
        return 3 if (self.value < 0 or math.copysign(1.0, self.value) < 0) else 9


class T(_Node):
    """The time variable t."""

    __slots__ = ()

    def __init__(self):
        self.const = False


class Neg(_Node):
    """Unary minus."""

    __slots__ = ("a",)
    prec = 3

    def __init__(self, a):
        self.a = a
        self.const = a.const


class _Bin(_Node):
    __slots__ = ("a", "b")
    sym = "?"

    def __init__(self, a, b):
        self.a, self.b = a, b
        self.const = a.const and b.const


class Add(_Bin):
    __slots__ = ()
    sym, prec = "+", 1


class Sub(_Bin):
    __slots__ = ()
    sym, prec = "-", 1


class Mul(_Bin):
    __slots__ = ()
    sym, prec = "*", 2


class Div(_Bin):
    __slots__ = ()
    sym, prec = "/", 2


class Pow(_Bin):
    __slots__ = ()
    sym, prec = "**", 4


class Func(_Node):
    """``name(arg)`` for name in sin, cos, exp, sqrt and (internally) log."""

    __slots__ = ("name", "arg")

    def __init__(self, name, arg):
        self.name, self.arg = name, arg
        self.const = arg.const


_T = T()
_ZERO, _ONE = Num(0.0), Num(1.0)

_MATH_FUNCS = {"sin": math.sin, "cos": math.cos, "exp": math.exp, "sqrt": math.sqrt, "log": math.log}
_NP_FUNCS = {"sin": np.sin, "cos": np.cos, "exp": np.exp, "sqrt": np.sqrt, "log": np.log}
_PY_OPS = {
    Add: lambda x, y: x + y,
    Sub: lambda x, y: x - y,
    Mul: lambda x, y: x * y,
    Div: lambda x, y: x / y,
    Pow: math.pow,
}


def _fold(fn, *args):
    """fn(*args) on floats, or None if it raises or is not finite (then do not fold)."""
    try:
        v = fn(*args)
    except (ArithmeticError, ValueError):
        return None
    return Num(v) if math.isfinite(v) else None


# Smart constructors: Num-op-Num folding plus (for derivatives) a few identities.


def _is(node, value):
    return type(node) is Num and node.value == value


def _bin(cls, a, b, simplify=True):
    if type(a) is Num and type(b) is Num:
        folded = _fold(_PY_OPS[cls], a.value, b.value)
        if folded is not None:
            return folded
    if not simplify:
        return cls(a, b)
    if cls is Add:
        if _is(a, 0):
            return b
        if _is(b, 0):
            return a
        if type(b) is Neg:
            return _bin(Sub, a, b.a)
        if type(b) is Num and b.value < 0:  # a + -c == a - c exactly
            return Sub(a, Num(-b.value))
        if type(b) is Mul and type(b.a) is Num and b.a.value < 0:  # a + (-c)*y == a - c*y
            return Sub(a, Mul(Num(-b.a.value), b.b))
    elif cls is Sub:
        if _is(b, 0):
            return a
        if _is(a, 0):
            return _neg(b)
        if type(b) is Neg:
            return _bin(Add, a, b.a)
    elif cls is Mul:
        if _is(a, 0) or _is(b, 0):
            return _ZERO
        if type(b) is Num and type(a) is not Num:  # constant factor first
            a, b = b, a
        if _is(a, 1):
            return b
        if _is(a, -1):
            return _neg(b)
        if type(a) is Num and type(b) is Mul and type(b.a) is Num:
            return _bin(Mul, _bin(Mul, a, b.a), b.b)
        if type(a) is Num and type(b) is Neg:
            return _bin(Mul, _neg(a), b.a)
    elif cls is Div:
        if _is(a, 0):
            return _ZERO
        if _is(b, 1):
            return a
    elif cls is Pow:
        if _is(b, 1):
            return a
        if _is(b, 0):
            return _ONE
    return cls(a, b)


def _neg(a):
    if type(a) is Num:
        return Num(-a.value)
    if type(a) is Neg:
        return a.a
    if type(a) is Mul and type(a.a) is Num:
        return _bin(Mul, Num(-a.a.value), a.b)
    return Neg(a)


def _func(name, a):
    if type(a) is Num:
        folded = _fold(_MATH_FUNCS[name], a.value)
        if folded is not None:
            return folded
    return Func(name, a)


def _add(a, b):
    return _bin(Add, a, b)


def _sub(a, b):
    return _bin(Sub, a, b)


def _mul(a, b):
    return _bin(Mul, a, b)


def _div(a, b):
    return _bin(Div, a, b)


def _pow(a, b):
    return _bin(Pow, a, b)


# --------------------------------------------------------------------------
# Symbolic differentiation
# --------------------------------------------------------------------------


def _diff(node, memo):
    """d node / dt as a new tree; memo maps id(subtree) -> derivative (shared subtrees)."""
    key = id(node)
    if key in memo:
        return memo[key][1]
    if node.const:
        d = _ZERO
    elif type(node) is T:
        d = _ONE
    elif type(node) is Neg:
        d = _neg(_diff(node.a, memo))
    elif type(node) is Func:
        u = node.arg
        du = _diff(u, memo)
        name = node.name
        if name == "sin":
            d = _mul(du, _func("cos", u))
        elif name == "cos":
            d = _neg(_mul(du, _func("sin", u)))
        elif name == "exp":
            d = _mul(du, node)
        elif name == "sqrt":
            d = _div(du, _mul(Num(2.0), node))
        elif name == "log":
            d = _div(du, u)
        else:  # pragma: no cover - the parser only builds the names above
            raise AssertionError(name)
    else:
        u, v = node.a, node.b
        cls = type(node)
        if cls is Pow and v.const:  # c * u**(c-1) * u'
            d = _mul(_mul(v, _pow(u, _sub(v, _ONE))), _diff(u, memo))
        else:
            du, dv = _diff(u, memo), _diff(v, memo)
            if cls is Add:
                d = _add(du, dv)
            elif cls is Sub:
                d = _sub(du, dv)
            elif cls is Mul:
                d = _add(_mul(du, v), _mul(u, dv))
            elif cls is Div:
                if v.const:
                    d = _div(du, v)
                else:
                    d = _div(_sub(_mul(du, v), _mul(u, dv)), _pow(v, Num(2.0)))
            else:  # u**v * (v' * log(u) + v * u' / u)
                inner = _add(_mul(dv, _func("log", u)), _div(_mul(v, du), u))
                d = _mul(node, inner)
    memo[key] = (node, d)  # keep node alive so its id is not reused
    return d


def _size(node, memo):
    """Number of nodes of the tree with shared subtrees counted every time."""
    key = id(node)
    if key in memo:
        return memo[key]
    if isinstance(node, _Bin):
        n = 1 + _size(node.a, memo) + _size(node.b, memo)
    elif type(node) is Neg:
        n = 1 + _size(node.a, memo)
    elif type(node) is Func:
        n = 1 + _size(node.arg, memo)
    else:
        n = 1
    memo[key] = n
    return n


# --------------------------------------------------------------------------
# Printing
# --------------------------------------------------------------------------


def _num_text(v):
    if v == math.pi:
        return "pi"
    if v.is_integer() and abs(v) < 1e15:
        return str(int(v)) if v != 0 or math.copysign(1.0, v) > 0 else "-0.0"
    return repr(v)


def _render(node):
    """Python-syntax text for the tree, with only the parentheses it needs."""
    cls = type(node)
    if cls is Num:
        return _num_text(node.value)
    if cls is T:
        return "t"
    if cls is Func:
        return f"{node.name}({_render(node.arg)})"
    if cls is Neg:
        a = node.a
        inner = _render(a)
        return f"-({inner})" if a.prec <= 3 else f"-{inner}"
    a, b = node.a, node.b
    left, right = _render(a), _render(b)
    if cls is Pow:
        # ** binds tighter than unary minus on its left, and is right-associative.
        if a.prec <= 4:
            left = f"({left})"
        if b.prec < 9:
            right = f"({right})"
        return f"{left}**{right}"
    if a.prec < node.prec:
        left = f"({left})"
    if b.prec <= node.prec or b.prec == 3:  # also "t*(-2)", not "t*-2"
        right = f"({right})"
    return f"{left}{node.sym}{right}" if cls in (Mul, Div) else f"{left} {node.sym} {right}"


# --------------------------------------------------------------------------
# Compilation into closures (no code objects, no eval)
# --------------------------------------------------------------------------


def _compile_scalar(node, memo):
    """A closure computing the tree for a Python float t with math functions.

    It raises ZeroDivisionError / OverflowError / ValueError where numpy would
    return inf or NaN; the caller then falls back to the numpy closure.
    """
    key = id(node)
    if key in memo:
        return memo[key][1]
    cls = type(node)
    if cls is Num:
        c = node.value

        def f(t):
            return c

    elif cls is T:

        def f(t):
            return t

    elif cls is Neg:
        g = _compile_scalar(node.a, memo)

        def f(t):
            return -g(t)

    elif cls is Func:
        fn = _MATH_FUNCS[node.name]
        if type(node.arg) is T:
            f = fn
        else:
            g = _compile_scalar(node.arg, memo)

            def f(t):
                return fn(g(t))

    else:
        f = _compile_scalar_bin(node, memo)
    memo[key] = (node, f)
    return f


def _compile_scalar_bin(node, memo):
    cls = type(node)
    a, b = node.a, node.b
    pw = math.pow
    # Specialise the common shapes "c op x", "x op c", "t op x", "x op t".
    if type(a) is Num:
        c = a.value
        if type(b) is T:
            shapes = {
                Add: lambda t: c + t,
                Sub: lambda t: c - t,
                Mul: lambda t: c * t,
                Div: lambda t: c / t,
                Pow: lambda t: pw(c, t),
            }
        else:
            g = _compile_scalar(b, memo)
            shapes = {
                Add: lambda t: c + g(t),
                Sub: lambda t: c - g(t),
                Mul: lambda t: c * g(t),
                Div: lambda t: c / g(t),
                Pow: lambda t: pw(c, g(t)),
            }
    elif type(b) is Num:
        c = b.value
        if type(a) is T:
            shapes = {
                Add: lambda t: t + c,
                Sub: lambda t: t - c,
                Mul: lambda t: t * c,
                Div: lambda t: t / c,
                Pow: lambda t: pw(t, c),
            }
        else:
            g = _compile_scalar(a, memo)
            shapes = {
                Add: lambda t: g(t) + c,
                Sub: lambda t: g(t) - c,
                Mul: lambda t: g(t) * c,
                Div: lambda t: g(t) / c,
                Pow: lambda t: pw(g(t), c),
            }
    elif type(a) is T:
        g = _compile_scalar(b, memo)
        shapes = {
            Add: lambda t: t + g(t),
            Sub: lambda t: t - g(t),
            Mul: lambda t: t * g(t),
            Div: lambda t: t / g(t),
            Pow: lambda t: pw(t, g(t)),
        }
    elif type(b) is T:
        g = _compile_scalar(a, memo)
        shapes = {
            Add: lambda t: g(t) + t,
            Sub: lambda t: g(t) - t,
            Mul: lambda t: g(t) * t,
            Div: lambda t: g(t) / t,
            Pow: lambda t: pw(g(t), t),
        }
    else:
        g, h = _compile_scalar(a, memo), _compile_scalar(b, memo)
        shapes = {
            Add: lambda t: g(t) + h(t),
            Sub: lambda t: g(t) - h(t),
            Mul: lambda t: g(t) * h(t),
            Div: lambda t: g(t) / h(t),
            Pow: lambda t: pw(g(t), h(t)),
        }
    return shapes[cls]


_NP_OPS = {
    Add: np.add,
    Sub: np.subtract,
    Mul: np.multiply,
    Div: np.divide,
    Pow: np.power,
}


def _compile_array(node, memo):
    """A closure computing the tree with numpy ufuncs (arrays, or the scalar fallback).

    Call it inside ``np.errstate(all="ignore")``.
    """
    key = id(node)
    if key in memo:
        return memo[key][1]
    cls = type(node)
    if cls is Num:
        c = np.float64(node.value)

        def f(t):
            return c

    elif cls is T:

        def f(t):
            return t

    elif cls is Neg:
        g = _compile_array(node.a, memo)

        def f(t):
            return np.negative(g(t))

    elif cls is Func:
        fn = _NP_FUNCS[node.name]
        g = _compile_array(node.arg, memo)

        def f(t):
            return fn(g(t))

    else:
        op = _NP_OPS[cls]
        g, h = _compile_array(node.a, memo), _compile_array(node.b, memo)

        def f(t):
            return op(g(t), h(t))

    memo[key] = (node, f)
    return f


_SCALAR_TYPES = (float, int, np.floating, np.integer)


class _Compiled:
    """One tree compiled for Python floats (math) and for arrays (numpy)."""

    __slots__ = ("tree", "scalar", "array", "what", "owner")

    def __init__(self, tree, what, owner):
        self.tree = tree
        self.scalar = _compile_scalar(tree, {})
        self.array = _compile_array(tree, {})
        self.what = what  # "", "first derivative ", "second derivative "
        self.owner = owner  # the Expression, for its text in error messages

    def __call__(self, t):
        if type(t) is float or isinstance(t, _SCALAR_TYPES):
            if type(t) is not float:
                try:
                    t = float(t)
                except OverflowError:  # a huge Python int
                    raise ExpressionError(f"t is too large for a float ({self.what}evaluation)", self.owner.text) from None
            try:
                r = self.scalar(t)
            except (ArithmeticError, ValueError):
                r = self._scalar_numpy(t)
            except RecursionError:
                self._too_deep()
            if r - r == 0.0:  # finite (inf - inf and nan - nan are nan)
                return r
            self._not_finite(t)
        return self._eval_array(t)

    def _scalar_numpy(self, t):
        try:
            with np.errstate(all="ignore"):
                return float(self.array(np.float64(t)))
        except RecursionError:
            self._too_deep()

    def _eval_array(self, t):
        t = np.asarray(t, dtype=float)
        try:
            with np.errstate(all="ignore"):
                r = self.array(t)
        except RecursionError:
            self._too_deep()
        r = np.asarray(r, dtype=float)
        if r.shape != t.shape:
            r = np.broadcast_to(r, t.shape).copy()
        ok = np.isfinite(r)
        if not ok.all():
            self._not_finite(float(t.flat[int(np.argmin(ok.ravel()))]))
        return r

    def _not_finite(self, t):
        raise ExpressionError(f"{self.what}not finite at t={t!r}", self.owner.text)

    def _too_deep(self):
        raise ExpressionError(f"{self.what}is nested too deeply to evaluate", self.owner.text) from None


# --------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------

_BINOPS = {ast.Add: Add, ast.Sub: Sub, ast.Mult: Mul, ast.Div: Div, ast.Pow: Pow}
_OP_SYMBOLS = {
    ast.FloorDiv: "//",
    ast.Mod: "%",
    ast.MatMult: "@",
    ast.LShift: "<<",
    ast.RShift: ">>",
    ast.BitAnd: "&",
    ast.BitOr: "|",
    ast.BitXor: "^",
    ast.Not: "not",
    ast.Invert: "~",
}
_SYNTAX_NAMES = {
    ast.Attribute: "attribute access is not allowed",
    ast.Subscript: "subscripts are not allowed",
    ast.Slice: "slices are not allowed",
    ast.List: "lists are not allowed",
    ast.Tuple: "tuples are not allowed",
    ast.Set: "sets are not allowed",
    ast.Dict: "dicts are not allowed",
    ast.ListComp: "comprehensions are not allowed",
    ast.SetComp: "comprehensions are not allowed",
    ast.DictComp: "comprehensions are not allowed",
    ast.GeneratorExp: "comprehensions are not allowed",
    ast.Lambda: "lambda is not allowed",
    ast.IfExp: "conditional expressions are not allowed",
    ast.Compare: "comparisons are not allowed",
    ast.BoolOp: "'and'/'or' are not allowed",
    ast.JoinedStr: "f-strings are not allowed",
    ast.FormattedValue: "f-strings are not allowed",
    ast.NamedExpr: "assignment expressions (:=) are not allowed",
    ast.Starred: "starred expressions are not allowed",
    ast.Await: "'await' is not allowed",
    ast.Yield: "'yield' is not allowed",
    ast.YieldFrom: "'yield' is not allowed",
}
_ALLOWED = ", ".join(FUNCTIONS)
_PI = Num(math.pi)


def _constant(node):
    v = node.value
    if type(v) is bool:
        raise _Refused(f"{v!r} is not allowed (only numbers, t and pi)", node)
    if type(v) in (str, bytes):
        raise _Refused("string literals are not allowed", node)
    if type(v) is complex:
        raise _Refused("complex literals are not allowed", node)
    if type(v) not in (int, float):
        raise _Refused(f"{v!r} is not allowed (only numbers, t and pi)", node)
    try:
        x = float(v)
    except OverflowError:
        raise _Refused("numeric literal is too large", node) from None
    if not math.isfinite(x):
        raise _Refused("numeric literal is not finite", node)
    return Num(x)


def _convert(node, depth):
    """Whitelisted ast node -> our node tree (with Num-op-Num folding)."""
    if depth > MAX_DEPTH:
        raise _Refused(f"expression is nested too deeply (more than {MAX_DEPTH} levels)", node)
    depth += 1
    if isinstance(node, ast.Constant):
        return _constant(node)
    if isinstance(node, ast.Name):
        if node.id == "t":
            return _T
        if node.id == "pi":
            return _PI
        if node.id in FUNCTIONS:
            raise _Refused(f"function {node.id!r} must be called with one argument", node)
        raise _Refused(f"unsupported name {node.id!r}", node)
    if isinstance(node, ast.BinOp):
        cls = _BINOPS.get(type(node.op))
        if cls is None:
            raise _Refused(f"operator {_OP_SYMBOLS.get(type(node.op), '?')!r} is not allowed (allowed: + - * / **)", node)
        a, b = _convert(node.left, depth), _convert(node.right, depth)
        return _bin(cls, a, b, simplify=False)
    if isinstance(node, ast.UnaryOp):
        if isinstance(node.op, ast.UAdd):
            return _convert(node.operand, depth)
        if isinstance(node.op, ast.USub):
            a = _convert(node.operand, depth)
            return Num(-a.value) if type(a) is Num else Neg(a)
        raise _Refused(f"unary operator {_OP_SYMBOLS.get(type(node.op), '?')!r} is not allowed", node)
    if isinstance(node, ast.Call):
        func = node.func
        if not isinstance(func, ast.Name):
            if isinstance(func, ast.Attribute):
                raise _Refused(f"attribute access ('.{func.attr}') is not allowed", func)
            raise _Refused(f"only calls of {_ALLOWED} are allowed", func)
        name = func.id
        if name not in FUNCTIONS:
            if name in ("t", "pi"):
                raise _Refused(f"{name!r} is not a function", func)
            raise _Refused(f"function {name!r} is not allowed (allowed: {_ALLOWED})", func)
        if node.keywords:
            raise _Refused(f"keyword arguments are not allowed in {name}()", node.keywords[0])
        for arg in node.args:
            if isinstance(arg, ast.Starred):
                raise _Refused(f"starred arguments are not allowed in {name}()", arg)
        if len(node.args) != 1:
            raise _Refused(f"function {name!r} takes exactly one argument ({len(node.args)} given)", node)
        arg = _convert(node.args[0], depth)
        if type(arg) is Num:
            return _func(name, arg)
        return Func(name, arg)
    reason = _SYNTAX_NAMES.get(type(node), f"unsupported syntax ({type(node).__name__})")
    raise _Refused(reason, node)


def _dunder_check(tree):
    """Refuse any name or attribute containing '__' first: the clearest sign of abuse."""
    found = []
    for node in ast.walk(tree):  # iterative, safe for deep trees
        if isinstance(node, ast.Name) and "__" in node.id:
            found.append((node.lineno, node.col_offset, node.id))
        elif isinstance(node, ast.Attribute) and "__" in node.attr:
            col = node.end_col_offset - len(node.attr.encode("utf-8"))
            found.append((node.end_lineno, col, node.attr))
    if found:
        lineno, col, name = min(found)
        raise _Refused(f"{name!r} is not allowed", lineno=lineno, col=col)


def _char_column(src, lead, lineno, col, chars=False):
    """(1-based line, utf-8 byte or char offset in that line) -> 0-based index in the original text."""
    if lineno is None or col is None:
        return None
    try:
        starts = [0] + [m.end() for m in re.finditer(r"\r\n|\r|\n", src)]  # Python's line ends
        ends = [m.start() for m in re.finditer(r"\r\n|\r|\n", src)] + [len(src)]
        i = min(max(int(lineno), 1), len(starts)) - 1
        line = src[starts[i] : ends[i]]
        col = max(int(col), 0)
        if not chars:
            col = len(line.encode("utf-8")[:col].decode("utf-8", errors="ignore"))
        return lead + starts[i] + min(col, len(line))
    except (TypeError, ValueError, OverflowError):  # pragma: no cover - defensive
        return None


def _parse_tree(text):
    """Validate `text`; return (node tree, text as a plain str) or raise ExpressionError."""
    if not isinstance(text, str):
        hint = " (write a constant as a string, e.g. '3')" if isinstance(text, (int, float)) else ""
        raise ExpressionError(f"expression must be a str, not {type(text).__name__}{hint}")
    text = str.__str__(text)  # a plain str, whatever subclass came in
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression is too long ({len(text)} characters, limit {MAX_LENGTH})", text)
    if not text.strip():
        raise ExpressionError("expression is empty", text)
    for i, ch in enumerate(text):
        if ch not in "\t\n\r" and unicodedata.category(ch) in ("Cc", "Cs"):
            raise ExpressionError(f"control character {ch!r} is not allowed", text, i)
    src = text.strip()
    lead = len(text) - len(text.lstrip())
    depth = 0
    for i, ch in enumerate(src):  # parentheses make no ast nodes but count as nesting
        if ch == "(":
            depth += 1
            if depth > MAX_DEPTH:
                raise ExpressionError(f"expression is nested too deeply (more than {MAX_DEPTH} levels)", text, lead + i)
        elif ch == ")":
            depth -= 1
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            module = ast.parse(src, mode="eval")
    except SyntaxError as err:
        col = _char_column(src, lead, err.lineno, None if err.offset is None else err.offset - 1, chars=True)
        raise ExpressionError(f"syntax error: {err.msg}", text, col) from None
    except (ValueError, RecursionError, MemoryError) as err:
        raise ExpressionError(f"syntax error: {err}", text) from None
    try:
        _dunder_check(module)
        return _convert(module.body, 0), text
    except _Refused as err:
        raise ExpressionError(err.reason, text, _char_column(src, lead, err.lineno, err.col)) from None
    except RecursionError:  # pragma: no cover - the depth limit comes first
        raise ExpressionError("expression is nested too deeply", text) from None


# --------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------


class Expression:
    """A parsed rho(t): callable, with exact first and second time derivatives.

    Build it with :func:`parse_expression` (``Expression(text)`` is the same).

    Parameters
    ----------
    text : str
        The expression, in the grammar of this module's docstring.

    Attributes
    ----------
    text : str
        The original text; for an Expression made by :meth:`derivative`, a
        readable Python-syntax form of the derivative (which may contain
        ``log``, a name users cannot write).

    Raises
    ------
    ExpressionError
        If the text is refused (see the module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> rho = parse_expression("exp(-t/3)*sqrt(t+1)")
    >>> rho
    Expression('exp(-t/3)*sqrt(t+1)')
    >>> rho(0.0), rho.d1(0.0), rho.d2(0.0)
    (1.0, 0.1666..., -0.4722...)
    >>> rho(np.array([0.0, 3.0])).round(6)
    array([1.      , 0.735759])
    >>> parse_expression("3").d1(np.zeros((2, 2)))
    array([[0., 0.],
           [0., 0.]])
    """

    __slots__ = ("_text", "_tree", "_f", "_f1", "_f2", "_derivative")

    def __init__(self, text):
        self._setup(*_parse_tree(text))

    @classmethod
    def _from_tree(cls, tree, text=None, d1=None):
        self = object.__new__(cls)
        self._setup(tree, text, d1)
        return self

    def _setup(self, tree, text, d1=None):
        self._text = text
        self._tree = tree
        self._derivative = None
        try:
            if d1 is None:
                d1 = _diff(tree, {})
            d2 = _diff(d1, {})
            n = _size(d2, {})
            if n > MAX_NODES:
                raise ExpressionError(
                    f"expression is too complex (its second derivative has {n} nodes, limit {MAX_NODES})",
                    self.text,
                )
            self._f = _Compiled(tree, "", self)
            self._f1 = _Compiled(d1, "first derivative ", self)
            self._f2 = _Compiled(d2, "second derivative ", self)
        except RecursionError:
            raise ExpressionError("expression is nested too deeply to differentiate", self.text) from None

    @property
    def text(self):
        if self._text is None:
            self._text = _render(self._tree)
        return self._text

    def __call__(self, t):
        """rho(t).

        Parameters
        ----------
        t : float or array_like
            Time(s).

        Returns
        -------
        float or numpy.ndarray
            A float for a scalar `t` (Python or numpy), otherwise an array of
            the shape of `t`.

        Raises
        ------
        ExpressionError
            If the value is not finite at some t.

        Examples
        --------
        >>> rho = parse_expression("sqrt(t-5)")
        >>> rho(9.0)
        2.0
        >>> rho(0.0)
        Traceback (most recent call last):
        ...
        blocks.expressions.ExpressionError: not finite at t=0.0 in 'sqrt(t-5)'
        """
        return self._f(t)

    def d1(self, t):
        """Exact first time derivative d rho / dt at `t` (float or array, as :meth:`__call__`).

        Examples
        --------
        >>> parse_expression("t**2 + sin(t)").d1(0.0)
        1.0
        >>> parse_expression("1/t").d1(0.0)
        Traceback (most recent call last):
        ...
        blocks.expressions.ExpressionError: first derivative not finite at t=0.0 in '1/t'
        """
        return self._f1(t)

    def d2(self, t):
        """Exact second time derivative d^2 rho / dt^2 at `t` (float or array, as :meth:`__call__`).

        Examples
        --------
        >>> parse_expression("t**3").d2(2.0)
        12.0
        """
        return self._f2(t)

    def derivative(self):
        """The symbolic derivative as a new :class:`Expression` (cached).

        Its ``text`` is a readable Python-syntax form; it may contain ``log``
        (from ``u**v`` with t in the exponent), which :func:`parse_expression`
        does not accept.

        Raises
        ------
        ExpressionError
            If the derivative's own second derivative (the original's fourth)
            would exceed :data:`MAX_NODES` nodes.

        Examples
        --------
        >>> d = parse_expression("sin(0.1*t)").derivative()
        >>> d.text
        '0.1*cos(0.1*t)'
        >>> d.d1(0.0) == parse_expression("sin(0.1*t)").d2(0.0)
        True
        >>> parse_expression("2**t").derivative().text
        '0.6931471805599453*2**t'
        """
        if self._derivative is None:
            self._derivative = Expression._from_tree(self._f1.tree, d1=self._f2.tree)
        return self._derivative

    def __repr__(self):
        return f"Expression({self.text!r})"

    def __str__(self):
        return self.text

    def __reduce__(self):
        return (_rebuild, (self._tree, self._text))


def _rebuild(tree, text):
    return Expression._from_tree(tree, text)


def parse_expression(text):
    """Parse rho(t) from text, safely; see the module docstring for the grammar.

    Parameters
    ----------
    text : str
        E.g. ``"t"``, ``"sin(0.1*t)"``, ``"10*cos(2*pi*t/50) + t**2"``.

    Returns
    -------
    Expression

    Raises
    ------
    ExpressionError
        With a one-line message naming the problem and, where known, its
        0-based column.

    Examples
    --------
    >>> parse_expression("t")(2.5)
    2.5
    >>> parse_expression("log(t)")
    Traceback (most recent call last):
    ...
    blocks.expressions.ExpressionError: function 'log' is not allowed (allowed: sin, cos, exp, sqrt) at column 0 in 'log(t)'
    >>> parse_expression("__import__('os')")
    Traceback (most recent call last):
    ...
    blocks.expressions.ExpressionError: '__import__' is not allowed at column 0 in "__import__('os')"
    >>> parse_expression("t\\nimport os")
    Traceback (most recent call last):
    ...
    blocks.expressions.ExpressionError: syntax error: invalid syntax at column 2 in 't\\nimport os'
    """
    return Expression(text)
