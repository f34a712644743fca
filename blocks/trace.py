"""The equations of :mod:`blocks` as straight-line code: trace once, compile, call many times.

Every equation is written once for floats or for arrays (:mod:`blocks.numerics`).
Called with :class:`Var` values it takes the array path, where no branch
depends on a value (``where`` selects, both sides are computed and each
division is guarded), and each operation is recorded on a :class:`Tape`
instead of computed. :meth:`Tape.source` writes what was recorded as one
Python function ``kernel(i, o)`` that reads its inputs from the float array
``i`` and writes its outputs into ``o``: a straight line of arithmetic, ``math``
calls and conditional expressions, with common subexpressions merged and
constants folded. :func:`compile_kernel` compiles that source with numba
(``cache=True``: a kernel is compiled once per machine and equation set).

Nothing is evaluated from a scenario: the tape holds numbers and the names
of :data:`OPS`, and the source is written from those alone.

Examples
--------
>>> from blocks.transformer import transverse_function
>>> tape = Tape()
>>> zeta = tape.input(0)
>>> h = transverse_function(zeta, 0.1, 1.0, TRACE)     # the equation itself, traced
>>> tape.output(h)
>>> f = tape.function()                                # plain Python, for checking
>>> o = [0.0] * 6
>>> f([0.3], o)
>>> o == list(transverse_function(0.3, 0.1, 1.0))
True
"""

import hashlib
import importlib.util
import math
import os
import sys
import tempfile
import threading
import types
from pathlib import Path

__all__ = ["Var", "Tape", "TRACE", "TraceError", "compile_kernel", "numba_available", "OPS",
           "KERNEL_SIGNATURE"]



class TraceError(TypeError):
    """A traced value was used where the code branches on it (``if``, ``and``, ``float()``)."""


#: The operations a tape records, with the Python they are written as ({0}, {1}, {2}: arguments).
OPS = {
    "add": "{0} + {1}", "sub": "{0} - {1}", "mul": "{0} * {1}", "div": "{0} / {1}",
    "pow": "{0} ** {1}", "neg": "-{0}", "abs": "abs({0})",
    "lt": "{0} < {1}", "le": "{0} <= {1}", "gt": "{0} > {1}", "ge": "{0} >= {1}",
    "eq": "{0} == {1}", "ne": "{0} != {1}",
    "and": "({0} and {1})", "or": "({0} or {1})", "not": "(not {0})",
    "where": "({1} if {0} else {2})", "float": "(1.0 if {0} else 0.0)",
    "sin": "math.sin({0})", "cos": "math.cos({0})", "exp": "math.exp({0})",
    "expm1": "math.expm1({0})", "sqrt": "math.sqrt({0})", "hypot": "math.hypot({0}, {1})",
    "atan2": "math.atan2({0}, {1})", "fmod": "np.fmod({0}, {1})",
    "isfinite": "math.isfinite({0})", "min": "min({0}, {1})", "max": "max({0}, {1})",
}
_BOOL_OPS = {"lt", "le", "gt", "ge", "eq", "ne", "and", "or", "not", "isfinite"}
_NUMBER = (int, float)


def _is_const(v):
    return not isinstance(v, Var)


class Var:
    """A traced float or bool: an entry of its :class:`Tape`."""

    __slots__ = ("tape", "i", "kind")

    def __init__(self, tape, i, kind):
        self.tape, self.i, self.kind = tape, i, kind

    def __bool__(self):
        raise TraceError("a traced value decides a branch (if / and / or / not): the equation "
                         "must select with where() for a namespace other than FLOATS")

    def __float__(self):
        raise TraceError("float() of a traced value")

    __index__ = __int__ = __float__
    __hash__ = None

    def _bin(self, op, other, swap=False):
        if not isinstance(other, (Var, *_NUMBER)):
            return NotImplemented
        a, b = (other, self) if swap else (self, other)
        return self.tape.op(op, a, b)

    def __add__(self, o): return self._bin("add", o)
    def __radd__(self, o): return self._bin("add", o, True)
    def __sub__(self, o): return self._bin("sub", o)
    def __rsub__(self, o): return self._bin("sub", o, True)
    def __mul__(self, o): return self._bin("mul", o)
    def __rmul__(self, o): return self._bin("mul", o, True)
    def __truediv__(self, o): return self._bin("div", o)
    def __rtruediv__(self, o): return self._bin("div", o, True)
    def __pow__(self, o): return self._bin("pow", o)
    def __rpow__(self, o): return self._bin("pow", o, True)
    def __lt__(self, o): return self._bin("lt", o)
    def __le__(self, o): return self._bin("le", o)
    def __gt__(self, o): return self._bin("gt", o)
    def __ge__(self, o): return self._bin("ge", o)
    def __eq__(self, o): return self._bin("eq", o)
    def __ne__(self, o): return self._bin("ne", o)
    def __and__(self, o): return self._logic("and", o)
    def __rand__(self, o): return self._logic("and", o)
    def __or__(self, o): return self._logic("or", o)
    def __ror__(self, o): return self._logic("or", o)
    def __neg__(self): return self.tape.op("neg", self)
    def __pos__(self): return self
    def __abs__(self): return self.tape.op("abs", self)

    def __invert__(self):
        if self.kind != "b":
            raise TraceError("~ of a traced float")
        return self.tape.op("not", self)

    def _logic(self, op, other):
        if isinstance(other, Var):
            return self.tape.op(op, self, other)
        if isinstance(other, bool):  # fold: True & v = v, False | v = v
            if op == "and":
                return self if other else False
            return True if other else self
        return NotImplemented

    def __repr__(self):
        return f"Var(v{self.i}, {'bool' if self.kind == 'b' else 'float'})"


class Tape:
    """A record of operations on :class:`Var` values, and the code that replays it.

    ``input(k)`` is entry ``k`` of the kernel's input array, ``output(values)``
    appends to its outputs (floats, bools or constants). Identical
    operations on identical arguments are recorded once.
    """

    def __init__(self):
        self.ops = []  # (op, args): args are Var indices or constants
        self.kinds = []
        self._memo = {}
        self.n_inputs = 0
        self.outputs = []

    def input(self, k):
        """Entry k of the input array, as a traced float."""
        self.n_inputs = max(self.n_inputs, k + 1)
        return self._new("in", (k,), "f")

    def inputs(self, start, count):
        """Entries ``start .. start + count - 1`` of the input array."""
        return [self.input(start + j) for j in range(count)]

    def _new(self, op, args, kind):
        key = (op, args)
        i = self._memo.get(key)
        if i is None:
            i = self._memo[key] = len(self.ops)
            self.ops.append(key)
            self.kinds.append(kind)
        return Var(self, i, kind)

    def op(self, name, *args):
        """Record ``name`` (one of :data:`OPS`) on ``args`` (Vars or numbers)."""
        for a in args:
            if isinstance(a, Var) and a.tape is not self:
                raise TraceError("values of two tapes mixed")
        enc = tuple(_enc(a) for a in args)
        kind = "b" if name in _BOOL_OPS else "f"
        return self._new(name, enc, kind)

    def where(self, c, a, b):
        """``a`` where ``c`` else ``b``: folded when ``c`` is a constant or a is b."""
        if _is_const(c):
            return a if c else b
        if a is b:
            return a
        return self._new("where", tuple(_enc(x) for x in (c, a, b)),
                         "b" if all(_kind(x) == "b" for x in (a, b)) else "f")

    def output(self, values):
        """Append ``values`` (a float, bool, Var or a sequence of them) to the outputs."""
        if isinstance(values, (Var, *_NUMBER)):
            values = (values,)
        for v in values:
            if isinstance(v, Var) and v.tape is not self:
                raise TraceError("an output of another tape")
            self.outputs.append(v)

    # ------------------------------------------------------------------ code

    def source(self, name="kernel"):
        """The recorded computation as Python source of ``def name(i, o)``."""
        live = [False] * len(self.ops)
        stack = [v.i for v in self.outputs if isinstance(v, Var)]
        while stack:
            k = stack.pop()
            if live[k]:
                continue
            live[k] = True
            op, args = self.ops[k]
            if op != "in":
                stack += [a[1] for a in args if a[0] == "v"]
        lines = [f"def {name}(i, o):"]
        for k, (op, args) in enumerate(self.ops):
            if not live[k]:
                continue
            if op == "in":
                lines.append(f"    v{k} = i[{args[0]}]")
                continue
            want_float = op not in ("and", "or", "not") and not (
                op == "where" and self.kinds[k] == "b")
            text = [_arg(a, self.kinds, want_float and not (op == "where" and j == 0))
                    for j, a in enumerate(args)]
            lines.append(f"    v{k} = " + OPS[op].format(*text))
        for j, v in enumerate(self.outputs):
            lines.append(f"    o[{j}] = {_arg(_enc(v), self.kinds, True)}")
        if len(lines) == 1:
            lines.append("    pass")
        return "\n".join(lines) + "\n"

    def function(self, name="kernel"):
        """:meth:`source` as a plain Python function (for tests and small checks)."""
        import numpy as np

        namespace = {"math": math, "np": np, "inf": math.inf, "nan": math.nan}
        exec(compile(self.source(name), f"<tape {name}>", "exec"), namespace)  # noqa: S102
        return namespace[name]


def _kind(x):
    if isinstance(x, Var):
        return x.kind
    return "b" if isinstance(x, bool) else "f"


def _enc(v):
    # constants keyed by their bits: 0.0 and -0.0 are equal as floats, not as constants
    return ("v", v.i) if isinstance(v, Var) else ("c", float(v).hex())


def _arg(a, kinds, want_float):
    tag, val = a
    if tag == "c":
        val = float.fromhex(val)
        if math.isnan(val):
            return "nan"
        if math.isinf(val):
            return "inf" if val > 0 else "(-inf)"
        return f"({val!r})" if math.copysign(1.0, val) < 0 else repr(val)
    if want_float and kinds[val] == "b":
        return f"(1.0 if v{val} else 0.0)"  # numba has no float(bool)
    return f"v{val}"


# ---------------------------------------------------------------------- the namespace


def _tape_of(args):
    for a in args:
        if isinstance(a, Var):
            return a.tape
    return None


def _unary(name, fn):
    def f(x):
        tape = _tape_of((x,))
        return fn(x) if tape is None else tape.op(name, x)
    f.__name__ = name
    return f


def _binary(name, fn):
    def f(x, y):
        tape = _tape_of((x, y))
        return fn(x, y) if tape is None else tape.op(name, x, y)
    f.__name__ = name
    return f


def _where(c, a, b):
    tape = _tape_of((c, a, b))
    if tape is None:
        return a if c else b
    return tape.where(c, a, b)


def _finite(*values):
    out = True
    for v in values:
        out = out & (TRACE.isfinite(v) if isinstance(v, Var) else math.isfinite(v))
    return out


def _wrap(a):
    from .numerics import wrap  # blocks.numerics imports this module: the one wrap, traced

    return wrap(a, TRACE)


_fmod = _binary("fmod", math.fmod)

#: The namespace of :mod:`blocks.numerics` for traced values: the array
#: semantics (``where`` selects, both sides computed) on :class:`Var`.
TRACE = types.SimpleNamespace(
    name="TRACE", sin=_unary("sin", math.sin), cos=_unary("cos", math.cos),
    exp=_unary("exp", math.exp), expm1=_unary("expm1", math.expm1),
    sqrt=_unary("sqrt", math.sqrt), abs=_unary("abs", abs), isfinite=_unary("isfinite",
                                                                           math.isfinite),
    hypot=_binary("hypot", math.hypot), atan2=_binary("atan2", math.atan2),
    minimum=_binary("min", min), maximum=_binary("max", max), fmod=_fmod, where=_where,
    finite=_finite, wrap=_wrap)


# ---------------------------------------------------------------------- compiling


def numba_available():
    """Whether numba can be imported (the compiled kernels need it)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def _cache_dir():
    """``$FORMATION_TF_CACHE/kernels``, else ``~/.cache/formation-tf/kernels``; a folder
    in the temporary directory where neither can be written."""
    roots = []
    try:
        roots.append(Path(os.environ.get("FORMATION_TF_CACHE") or os.path.join(
            os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache"),
            "formation-tf")) / "kernels")
    except (RuntimeError, KeyError, OSError):  # no home directory
        pass
    user = getattr(os, "getuid", lambda: "user")()
    roots.append(Path(tempfile.gettempdir()) / f"formation-tf-kernels-{user}")
    for path in roots:
        try:
            path.mkdir(parents=True, exist_ok=True)
            probe = path / f".probe-{os.getpid()}"
            probe.write_text("")
            probe.unlink()
            return path
        except OSError:
            continue
    raise OSError(f"no writable folder for compiled kernels (tried {', '.join(map(str, roots))})")


_LOADED = {}
_LOCK = threading.Lock()

#: The signature of a :meth:`Tape.source` kernel: two contiguous float arrays.
KERNEL_SIGNATURE = "void(float64[::1], float64[::1])"


def compile_kernel(functions):
    """Compile Python functions with numba (``cache=True``); a dict name -> dispatcher.

    ``functions`` is a sequence of ``(source, name, signature)``: each source
    one ``def`` (:meth:`Tape.source`, or a loop that calls the others by
    name), each signature a numba signature string, so that compilation
    happens here, eagerly. The sources are written to one module named after
    their hash in the kernel cache (``$FORMATION_TF_CACHE/kernels``, else
    ``~/.cache/formation-tf/kernels``) and imported from there, so that
    numba's cache finds them again in the next process: a new kernel
    compiles in seconds, a known one loads in a fraction of a second.
    """
    parts = ["import math", "from math import inf, nan", "", "import numba",
             "import numpy as np", ""]
    for source, name, signature in functions:
        parts += ["", f"@numba.njit({signature!r}, cache=True, error_model='numpy', nogil=True)",
                  source.rstrip("\n"), ""]
    text = "\n".join(parts) + "\n"
    digest = hashlib.sha256(text.encode()).hexdigest()[:24]
    with _LOCK:
        return _load(digest, text, functions)


def _load(digest, text, functions):
    mod = _LOADED.get(digest)
    if mod is None:
        module = f"formation_kernel_{digest}"
        path = _cache_dir() / f"{module}.py"
        if not path.exists() or path.read_text() != text:
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")  # unique per writer
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
            os.replace(tmp, path)  # atomic: a reader sees the old file or the new one
        spec = importlib.util.spec_from_file_location(module, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[module] = mod
        spec.loader.exec_module(mod)
        _LOADED[digest] = mod
    return {name: getattr(mod, name) for _, name, _ in functions}
