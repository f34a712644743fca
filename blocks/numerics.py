"""Elementary functions for Python floats and for numpy arrays, behind one name.

Every equation in :mod:`blocks` is written once, as a function that works on
one robot (Python floats) or on arrays over robots. Only the elementary
functions differ: ``math`` is several times faster than numpy on a float,
numpy is the only choice on an array. :func:`namespace` picks one of two
namespaces with the same attributes:

=============  ======================  ==================================
name           floats (``FLOATS``)     arrays (``ARRAYS``)
=============  ======================  ==================================
sin, cos, ...  ``math``                numpy ufuncs
fmod(a, b)     ``math.fmod``           ``numpy.fmod``
where(c,a,b)   ``a if c else b``       ``numpy.where``
finite(*v)     all ``math.isfinite``   elementwise ``&`` of ``isfinite``
wrap(a)        :func:`wrap` on floats  :func:`wrap` on arrays
=============  ======================  ==================================

``where`` evaluates both branches in either namespace, so each equation
guards its own divisions (a zero denominator is replaced before dividing,
never caught afterwards). :func:`wrap` is the one angle wrap of the library:
each namespace's ``wrap`` (:data:`blocks.trace.TRACE`'s too) is it.

Examples
--------
>>> import numpy as np
>>> namespace(0.5) is FLOATS, namespace(np.zeros(3)) is ARRAYS
(True, True)
>>> bool(FLOATS.wrap(3 * math.pi / 2) == ARRAYS.wrap(np.array([3 * math.pi / 2]))[0])
True
"""

import functools
import math
import types

import numpy as np

from .trace import TRACE, Var

__all__ = ["FLOATS", "ARRAYS", "TRACE", "namespace", "wrap", "unwrap", "kept"]

_TWO_PI = 2.0 * math.pi


def _where(c, a, b):
    return a if c else b


def _finite(*values, _isfinite=math.isfinite):
    # a plain loop: cheaper than all(map(...)) for the 3-7 floats of a call
    for v in values:
        if not _isfinite(v):
            return False
    return True


def wrap(a, xp=None):
    """The angle ``a`` wrapped to [-pi, pi]: its remainder by 2 pi.

    fmod by 2 pi (exact), then one correction by 2 pi (exact too, as the
    remainder is at most 2 pi): ``math.remainder(a, 2 pi)`` bit for bit,
    except that an exact odd multiple of pi keeps the sign of ``a`` (3 pi
    gives pi, where ``math.remainder`` rounds the quotient to even and gives
    -pi). Floats, arrays or traced values, in the namespace ``xp`` (by
    default :func:`namespace` of ``a``); every namespace's ``wrap`` is this
    function, so the engines agree even there.

    Examples
    --------
    >>> wrap(3 * math.pi / 2) == -math.pi / 2, wrap(-7.0) == math.remainder(-7.0, 2 * math.pi)
    (True, True)
    >>> wrap(3 * math.pi), float(wrap(np.array([-3 * math.pi]))[0])
    (3.141592653589793, -3.141592653589793)
    """
    xp = namespace(a) if xp is None else xp
    r = xp.fmod(a, _TWO_PI)
    r = xp.where(r > math.pi, r - _TWO_PI, r)
    return xp.where(r < -math.pi, r + _TWO_PI, r)


def unwrap(theta, previous, xp=None):
    """The angle equal to ``theta`` modulo 2 pi that is closest to ``previous``:
    ``previous + wrap(theta - previous)``.

    A heading reported wrapped (ir-sim's state, a quaternion's yaw) made continuous
    against the last one, as the law's theta is. Floats or arrays, in the namespace ``xp``
    as for :func:`wrap`.

    Examples
    --------
    >>> round(unwrap(-3.1, 3.1), 6), round(unwrap(0.5, 2 * math.pi), 12)
    (3.183185, 6.78318530718)
    """
    return previous + wrap(theta - previous, xp)


def kept(cache, key, limit, compute):
    """``cache[key]``, made by ``compute(key)`` when it is missing; beyond ``limit``
    entries the oldest is forgotten first.

    The values an engine asks for again at one time (the solver's Newton iterations,
    its Jacobian, the kernels' time inputs): a dict in insertion order, so the oldest
    is the first key, and the solver's t moves on.

    Examples
    --------
    >>> cache = {}
    >>> [kept(cache, t, 2, lambda t: 10 * t) for t in (1.0, 2.0, 1.0, 3.0)], list(cache)
    ([10.0, 20.0, 10.0, 30.0], [2.0, 3.0])
    """
    val = cache.get(key)
    if val is None:
        if len(cache) >= limit:
            del cache[next(iter(cache))]
        val = cache[key] = compute(key)
    return val


#: The ``math`` module for one robot's Python floats.
FLOATS = types.SimpleNamespace(
    name="FLOATS", sin=math.sin, cos=math.cos, exp=math.exp, expm1=math.expm1,
    hypot=math.hypot, atan2=math.atan2, sqrt=math.sqrt, abs=abs, fmod=math.fmod, where=_where,
    finite=_finite, minimum=min, maximum=max)
FLOATS.wrap = functools.partial(wrap, xp=FLOATS)


def _finite_arrays(*values):
    out = np.isfinite(values[0])
    for v in values[1:]:
        out = out & np.isfinite(v)
    return out


#: numpy, for arrays over robots (any shape that broadcasts).
ARRAYS = types.SimpleNamespace(
    name="ARRAYS", sin=np.sin, cos=np.cos, exp=np.exp, expm1=np.expm1, hypot=np.hypot,
    atan2=np.arctan2, sqrt=np.sqrt, abs=np.abs, fmod=np.fmod, where=np.where,
    finite=_finite_arrays, minimum=np.minimum, maximum=np.maximum)
ARRAYS.wrap = functools.partial(wrap, xp=ARRAYS)
TRACE.wrap = functools.partial(wrap, xp=TRACE)


def namespace(*values):
    """``ARRAYS`` if any value is a numpy array, ``TRACE`` if any is traced
    (:class:`blocks.trace.Var`), else ``FLOATS``."""
    kinds = tuple(map(type, values))
    if np.ndarray in kinds:
        return ARRAYS
    return TRACE if Var in kinds else FLOATS
