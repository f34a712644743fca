"""blocks: the paper's system as python-control NonlinearIOSystem blocks.

One block per module, each with a ``make_<block>`` factory and pure,
module-level update/output functions:

=====================  ===============  =====================================
module                 paper equations  factory
=====================  ===============  =====================================
``robot``              (1)-(2)          :func:`make_robot`
``transformer``        (3)-(6)          :func:`make_transformer`
``obstacle_field``     (7)-(8)          :func:`make_obstacle_field`
``reference``          (9)              :func:`make_reference`
``controller``         (13), (14)       :func:`make_controller`
``estimator``          (15)             :func:`make_estimator`
``expressions``        rho(t) of (9)    :func:`parse_expression`
=====================  ===============  =====================================

MATH-NOTES (shared/MATH-NOTES.md) is followed where it corrects the paper.
"""

from .controller import ControllerGains, make_controller
from .estimator import make_estimator
from .expressions import ExpressionError, parse_expression
from .obstacle_field import Obstacles, make_obstacle_field
from .reference import basis, make_reference
from .robot import make_robot
from .transformer import make_transformer

__all__ = [
    "ControllerGains", "make_controller", "make_estimator", "ExpressionError",
    "parse_expression", "Obstacles", "make_obstacle_field", "basis", "make_reference",
    "make_robot", "make_transformer",
]
