"""The equations of :mod:`blocks` as straight-line code: trace once, compile, call many times.

Every equation is written once for floats or for arrays (:mod:`blocks.numerics`).
Called with :class:`Var` values it takes the array path, where no branch
depends on a value (``where`` selects, both sides are computed and each
division is guarded), and each operation is recorded on a :class:`Tape`
instead of computed. :meth:`Tape.source` writes what was recorded as one
Python function ``kernel(i, o)`` that reads its inputs from the float array
``i`` and writes its outputs into ``o``: a straight line of arithmetic, ``math``
calls and conditional expressions, with common subexpressions merged and
constants folded. :func:`compile_kernel` compiles that source with numba,
cached on disk in the user's own kernel folder (:func:`kernel_cache`): a
kernel is compiled once per user, machine and equation set. Where no safe
folder can be had, kernels are compiled in memory for the process only.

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

import contextlib
import hashlib
import importlib.util
import math
import os
import stat
import sys
import tempfile
import threading
import types
import warnings
from pathlib import Path

__all__ = ["Var", "Tape", "TRACE", "TraceError", "compile_kernel", "numba_available", "OPS",
           "KERNEL_SIGNATURE", "kernel_cache", "KernelCacheWarning"]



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
    finite=_finite)  # wrap: set by blocks.numerics (the one wrap, on traced values)


# ---------------------------------------------------------------------- compiling


def numba_available():
    """Whether numba can be imported (the compiled kernels need it)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


class KernelCacheWarning(UserWarning):
    """The kernel folder is not safe to read code from (or cannot be made): kernels are
    compiled in memory, for this process only. The message names the folder and why."""


#: The permission bits the kernel folder is created with: its owner's alone.
CACHE_MODE = 0o700


def _cache_root():
    """``$FORMATION_TF_CACHE``, else ``$XDG_CACHE_HOME/formation-tf``, else
    ``~/.cache/formation-tf``; None without a home directory."""
    own = os.environ.get("FORMATION_TF_CACHE")
    if own:
        return Path(own)
    xdg = os.environ.get("XDG_CACHE_HOME")
    try:
        base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    except (RuntimeError, KeyError):  # no home directory
        return None
    return base / "formation-tf"


def _unsafe_folder(path, uid):
    """Why the existing folder ``path`` may not hold code this process runs, or None.

    The folder itself: a real folder (no symbolic link), owned by ``uid``, with
    no permission for group or others. Every folder above it, as written and
    as resolved: owned by ``uid`` or root, and writable by no one else unless
    sticky (as ``/tmp``: there no one can rename another's entries), so that no
    one else can swap the kernel folder for their own.
    """
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        return f"{path} is not a folder but a {'symbolic link' if stat.S_ISLNK(st.st_mode) else 'file'}"
    if st.st_uid != uid:
        return f"{path} is owned by uid {st.st_uid}, not by this user (uid {uid})"
    if stat.S_IMODE(st.st_mode) & 0o077:
        return (f"{path} has mode {stat.S_IMODE(st.st_mode):04o}: group or others may use it "
                f"(chmod 700 {path} to use it again)")
    absolute = Path(os.path.abspath(path))
    for parent in dict.fromkeys([*absolute.parents, *absolute.resolve().parents]):
        lst = os.lstat(parent)
        if stat.S_ISLNK(lst.st_mode) and lst.st_uid not in (uid, 0):
            return f"{parent} is a symbolic link owned by uid {lst.st_uid}"
        st = os.stat(parent)
        if st.st_uid not in (uid, 0):
            return f"{parent}, above it, is owned by uid {st.st_uid}"
        if st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
            return f"{parent}, above it, may be written by others (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


_WARNED = set()


def kernel_cache():
    """The folder compiled kernels are cached in, checked; None where there is no safe one.

    The folder is ``$FORMATION_TF_CACHE/kernels``, else
    ``$XDG_CACHE_HOME/formation-tf/kernels``, else
    ``~/.cache/formation-tf/kernels``. It is created with mode 0700 and,
    before anything in it is read, checked to be this user's alone (owned by
    the current uid, no permission for group or others; the folders above it
    writable by no one else). Where it cannot be created or fails the check,
    the result is None (:func:`compile_kernel` then compiles in memory) and a
    :class:`KernelCacheWarning` says why, once per folder and reason. Never a
    shared folder such as a fixed name in ``/tmp``.

    numba writes its own cache (the machine code, pickled) in ``__pycache__``
    inside this folder. Where ``$NUMBA_CACHE_DIR`` sends it elsewhere, that
    folder is checked the same way, and a folder that fails makes the result
    None too.
    """
    root = _cache_root()
    if root is None:
        return _no_cache("no home directory and no $FORMATION_TF_CACHE")
    path = root / "kernels"
    uid = os.getuid() if hasattr(os, "getuid") else None
    try:
        _make_private(path)
        problem = None if uid is None else _unsafe_folder(path, uid)
        numba_dir = os.environ.get("NUMBA_CACHE_DIR")
        if problem is None and numba_dir and uid is not None:
            _make_private(Path(numba_dir))
            problem = _unsafe_folder(Path(numba_dir), uid)
    except OSError as exc:
        problem = f"{path} cannot be created or read ({exc})"
    return path if problem is None else _no_cache(problem)


def _make_private(path):
    """Create ``path`` and every missing folder above it with mode 0700, whatever the umask.

    ``Path.mkdir(parents=True)`` makes the folders above with the umask's mode
    (0775 under umask 002), which the check of the folders above refuses.
    """
    missing = []
    p = Path(os.path.abspath(path))
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    for folder in reversed(missing):
        try:
            folder.mkdir(mode=CACHE_MODE)
        except FileExistsError:  # made meanwhile by another process: checked as found
            continue
        os.chmod(folder, CACHE_MODE)


def _no_cache(problem):
    if problem not in _WARNED:
        _WARNED.add(problem)
        warnings.warn(f"compiled kernels are not cached on disk: {problem}; compiling in memory",
                      KernelCacheWarning, stacklevel=4)
    return None


_LOADED = {}
_LOCK = threading.Lock()

#: The signature of a :meth:`Tape.source` kernel: two contiguous float arrays.
KERNEL_SIGNATURE = "void(float64[::1], float64[::1])"


def compile_kernel(functions):
    """Compile Python functions with numba; a dict name -> dispatcher.

    ``functions`` is a sequence of ``(source, name, signature)``: each source
    one ``def`` (:meth:`Tape.source`, or a loop that calls the others by
    name), each signature a numba signature string, so that compilation
    happens here, eagerly. The sources are written to one module named after
    their hash in the kernel folder (:func:`kernel_cache`) and imported from
    there with numba's ``cache=True``, so that numba finds them again in the
    next process: a new kernel compiles in seconds, a known one loads in a
    fraction of a second. Without a safe folder the module is built in memory
    and compiled with ``cache=False``: nothing is written or read on disk.
    """
    folder = kernel_cache()
    parts = ["import math", "from math import inf, nan", "", "import numba",
             "import numpy as np", ""]
    for source, name, signature in functions:
        parts += ["", f"@numba.njit({signature!r}, cache={folder is not None}, "
                      f"error_model='numpy', nogil=True)",
                  source.rstrip("\n"), ""]
    text = "\n".join(parts) + "\n"
    digest = hashlib.sha256(text.encode()).hexdigest()[:24]
    with _LOCK:
        return _load(digest, text, functions, folder)


def _load(digest, text, functions, folder):
    mod = _LOADED.get(digest)
    if mod is None:
        module = f"formation_kernel_{digest}"
        if folder is not None:
            try:
                mod = _from_file(module, folder / f"{module}.py", text)
            except OSError as exc:  # the folder was fine, the disk is not (full, ...)
                _no_cache(f"{folder} cannot be written ({exc})")
                text = text.replace(", cache=True, ", ", cache=False, ")
        if mod is None:
            mod = types.ModuleType(module)
            mod.__file__ = f"<{module}>"
            exec(compile(text, f"<{module}>", "exec"), mod.__dict__)  # noqa: S102 - Tape.source
        sys.modules[module] = mod
        _LOADED[digest] = mod
    return {name: getattr(mod, name) for _, name, _ in functions}


def _from_file(module, path, text):
    """The module of ``text`` from ``path`` in the checked kernel folder, written first
    unless it holds ``text`` already."""
    if not path.exists() or path.read_text() != text:
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")  # unique per writer, 0600
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
            os.replace(tmp, path)  # atomic: a reader sees the old file or the new one
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    spec = importlib.util.spec_from_file_location(module, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[module] = mod
    spec.loader.exec_module(mod)
    return mod
