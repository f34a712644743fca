"""Why a run stopped: causes with stable short names, and the fault record.

The control law reports a :class:`blocks.controller.FaultCode` per robot;
the driver adds what only it can see (the solver failed or raised, a state
or an output became non-finite). Every cause has a stable short name, the
``cause`` written to metrics.json. Nothing here parses a message: the
driver builds the message from the cause, never the other way round.

Examples
--------
>>> Cause.from_code(2), Cause.FOLD == "fold"
(<Cause.FOLD: 'fold'>, True)
>>> f = first_fault([0.5, 1.0], [[0, 0], [0, 3]], ["r1", "r2"])
>>> f[0], f[1].robot, f[1].cause.value
(1, 'r2', 'singular_q')
"""

import enum
from dataclasses import dataclass, field

import numpy as np

from blocks.controller import FAULTS, FaultCode

__all__ = ["Cause", "Fault", "first_fault", "nearest_fold", "NEAR_FOLD", "NO_FAULT",
           "is_numerical_failure"]

#: det(I - J_E) below this (it is 1 away from obstacles) is "close to the fold".
NEAR_FOLD = 1e-3
#: ``fault`` and ``fault_message`` of a results.csv row (formation-sim sweep and compare)
#: whose run completed: a word, not an empty cell (pandas reads "" and "None" as NaN).
NO_FAULT = "none"


class Cause(str, enum.Enum):
    """Why a run stopped early; the value is the stable short name."""

    COLLISION = "collision"
    FOLD = "fold"
    SINGULAR_Q = "singular_q"
    NON_FINITE = "non_finite"
    NON_FINITE_STATE = "non_finite_state"
    NON_FINITE_OUTPUT = "non_finite_output"
    SOLVER_FAILURE = "solver_failure"
    SOLVER_ERROR = "solver_error"

    @classmethod
    def from_code(cls, code):
        """The cause of a controller fault code (1-4)."""
        return cls(FaultCode(int(code)).short)

    def __str__(self):
        return self.value


@dataclass(frozen=True)
class Fault:
    """Why a run stopped early: ``t`` (s), ``robot`` (a name, or None), ``cause``, ``message``.

    ``error`` is the exception behind a ``solver_error`` (None otherwise); it
    is not part of the record written to metrics.json.
    """

    t: float
    robot: object
    cause: Cause
    message: str
    error: BaseException = field(default=None, compare=False, repr=False)

    def __str__(self):
        return self.message

    def to_dict(self):
        """The record written to metrics.json."""
        return {"t": self.t, "robot": self.robot, "cause": self.cause.value,
                "message": self.message}


def first_fault(ts, codes, robots):
    """The first column of ``codes`` (robots x times) with a fault, as ``(index, Fault)``.

    Within one time, robots are taken in graph order. ``(None, None)`` when
    there is none.
    """
    codes = np.asarray(codes)
    if codes.size == 0:
        return None, None
    bad = np.flatnonzero((codes != FaultCode.OK).any(axis=0))
    if bad.size == 0:
        return None, None
    j = int(bad[0])
    k = int(np.flatnonzero(codes[:, j] != FaultCode.OK)[0])
    t, code = float(ts[j]), int(round(float(codes[k, j])))
    robot = robots[k]
    return j, Fault(t, robot, Cause.from_code(code),
                    f"robot {robot} at t = {t:.6g} s: {FAULTS[code]}")


def nearest_fold(det_ij, robots):
    """``(det, robot)`` of the robot closest to the fold, or None if all are far from it."""
    det_ij = np.asarray(det_ij, dtype=float).ravel()
    if det_ij.size == 0 or not np.isfinite(det_ij).any():
        return None
    k = int(np.nanargmin(det_ij))
    return (float(det_ij[k]), robots[k]) if det_ij[k] < 0.1 else None


#: Modules that only validate or wrap for the code that called them: an
#: exception raised inside them is attributed to their caller.
_HELPERS = ("numpy", "scipy._lib")
#: scipy's dense and sparse LU, which BDF and Radau call on every Newton matrix.
_LINEAR_ALGEBRA = ("scipy.linalg", "scipy.sparse.linalg")


def _raised_in(exc):
    """The module whose code raised ``exc``: the innermost frame of its traceback outside
    :data:`_HELPERS` (``""`` if there is none)."""
    names = []
    tb = exc.__traceback__
    while tb is not None:
        names.append(tb.tb_frame.f_globals.get("__name__", ""))
        tb = tb.tb_next
    return next((m for m in reversed(names) if not m.startswith(_HELPERS)), "")


def is_numerical_failure(exc):
    """Whether ``exc``, raised while a solver steps, is the numbers failing (a fault) and not
    the code (a bug, which must propagate).

    A numerical failure is

    - an :class:`ArithmeticError` anywhere (``ZeroDivisionError`` and
      ``OverflowError`` of a float equation or a reference of one's own,
      ``FloatingPointError`` under ``numpy.errstate``);
    - a :class:`numpy.linalg.LinAlgError` (``scipy.linalg.LinAlgError`` is the same class);
    - a plain ``ValueError`` or ``RuntimeError`` raised by scipy's LU: BDF and Radau
      factor every Newton matrix with ``scipy.linalg.lu_factor``, whose finite check
      raises ``ValueError: array must not contain infs or NaNs``, or with
      ``scipy.sparse.linalg.splu``: ``RuntimeError: Factor is exactly singular``;
    - a plain ``RuntimeError`` raised by python-control: its static outputs did not
      converge (``algebraic loop detected``; a NaN on the way).

    Anything else (``TypeError``, ``AttributeError``, ``KeyError``,
    ``IndexError``, ``NotImplementedError``, a ``ValueError`` of this
    library's code, ...) is a bug. LSODA raises nothing of its own: it
    returns a failed status, or passes on what the right-hand side raised.

    Examples
    --------
    >>> import scipy.sparse as sp, scipy.sparse.linalg as spla
    >>> try:
    ...     spla.splu(sp.csc_matrix((2, 2)))
    ... except RuntimeError as exc:
    ...     is_numerical_failure(exc), str(exc)
    (True, 'Factor is exactly singular')
    >>> is_numerical_failure(ZeroDivisionError("float division by zero"))
    True
    >>> is_numerical_failure(RuntimeError("raised here, by this library"))
    False
    >>> is_numerical_failure(TypeError("unsupported operand type(s)"))
    False
    """
    if isinstance(exc, (ArithmeticError, np.linalg.LinAlgError)):
        return True
    if type(exc) not in (ValueError, RuntimeError):  # not NotImplementedError, RecursionError, ...
        return False
    where = _raised_in(exc)
    if where.startswith(_LINEAR_ALGEBRA):
        return True
    return type(exc) is RuntimeError and (where == "control" or where.startswith("control."))
