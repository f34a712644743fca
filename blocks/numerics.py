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
where(c,a,b)   ``a if c else b``       ``numpy.where``
finite(*v)     all ``math.isfinite``   elementwise ``&`` of ``isfinite``
wrap(a)        ``math.remainder``      the same IEEE remainder by 2 pi
=============  ======================  ==================================

``where`` evaluates both branches in either namespace, so each equation
guards its own divisions (a zero denominator is replaced before dividing,
never caught afterwards).

Examples
--------
>>> import numpy as np
>>> namespace(0.5) is FLOATS, namespace(np.zeros(3)) is ARRAYS
(True, True)
>>> bool(FLOATS.wrap(3 * math.pi / 2) == ARRAYS.wrap(np.array([3 * math.pi / 2]))[0])
True
"""

import math
import types

import numpy as np

from .trace import TRACE, Var

__all__ = ["FLOATS", "ARRAYS", "TRACE", "namespace"]

_TWO_PI = 2.0 * math.pi


def _where(c, a, b):
    return a if c else b


def _finite(*values, _isfinite=math.isfinite):
    # a plain loop: cheaper than all(map(...)) for the 3-7 floats of a call
    for v in values:
        if not _isfinite(v):
            return False
    return True


def _wrap(a):
    return math.remainder(a, _TWO_PI)


#: The ``math`` module for one robot's Python floats.
FLOATS = types.SimpleNamespace(
    name="FLOATS", sin=math.sin, cos=math.cos, exp=math.exp, expm1=math.expm1,
    hypot=math.hypot, atan2=math.atan2, sqrt=math.sqrt, abs=abs, where=_where, finite=_finite,
    minimum=min, maximum=max, wrap=_wrap)


def _finite_arrays(*values):
    out = np.isfinite(values[0])
    for v in values[1:]:
        out = out & np.isfinite(v)
    return out


def _wrap_arrays(a):
    # math.remainder(a, 2 pi) elementwise, bit for bit: fmod is exact, and so
    # are the corrections by 2 pi at the ends (|r| <= 2 pi).
    r = np.fmod(a, _TWO_PI)
    r = np.where(r > math.pi, r - _TWO_PI, r)
    return np.where(r < -math.pi, r + _TWO_PI, r)


#: numpy, for arrays over robots (any shape that broadcasts).
ARRAYS = types.SimpleNamespace(
    name="ARRAYS", sin=np.sin, cos=np.cos, exp=np.exp, expm1=np.expm1, hypot=np.hypot,
    atan2=np.arctan2, sqrt=np.sqrt, abs=np.abs, where=np.where, finite=_finite_arrays,
    minimum=np.minimum, maximum=np.maximum, wrap=_wrap_arrays)


def namespace(*values):
    """``ARRAYS`` if any value is a numpy array, ``TRACE`` if any is traced
    (:class:`blocks.trace.Var`), else ``FLOATS``."""
    kinds = tuple(map(type, values))
    if np.ndarray in kinds:
        return ARRAYS
    return TRACE if Var in kinds else FLOATS
