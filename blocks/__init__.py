"""blocks: the paper's equations, each written once, and its python-control blocks.

Every equation is a pure function that works on one robot (Python floats)
or on arrays over robots (:mod:`blocks.numerics` picks ``math`` or numpy).
The python-control blocks wrap them for one robot; the fused engine of
:mod:`formation.engines` applies them to arrays. One block per module, each
with a ``make_<block>`` factory:

=====================  ===============  ======================  ==========================
module                 paper equations  factory                 the equations
=====================  ===============  ======================  ==========================
``robot``              (1)-(2)          :func:`make_robot`      ``unicycle_rates``
``transformer``        (3)-(6)          :func:`make_transformer`  ``transverse_function``,
                                                                ``transformed_pose``,
                                                                ``input_matrix_entries``
``obstacle_field``     (7)-(8)          :func:`make_obstacle_field`  ``potential``,
                                                                ``field_sums``
``reference``          (9)              :func:`make_reference`  ``reference_tuple``,
                                                                ``heading``
``controller``         (13), (14)       :func:`make_controller`  ``consensus_error``,
                                                                ``control_law``,
                                                                ``actuation``
``estimator``          (15)             :func:`make_estimator`  ``adaptive_law``,
                                                                ``estimated_reference``
``lyapunov``           (16)                                     ``lyapunov``
``safety``             §16 (CBF)        :func:`make_safety_filter`  ``obstacle_barriers``,
                                                                ``robot_barriers``,
                                                                ``wall_barriers`` (§20),
                                                                ``filter_velocity``
``barriers``           §16 rows         :func:`make_barriers`   (``safety``'s barriers)
``actuation``          (13) after §16   :func:`make_actuation`  ``law_actuation``
``expressions``        rho(t) of (9)    :func:`parse_expression`
``waypoints``          rho(t) of (9),   :class:`WaypointPath`  the spline through
                       §22                                     waypoints
=====================  ===============  ======================  ==========================

python-control is imported where a block is made and nowhere else: each
``make_<block>`` factory (and :func:`graphs.builder.build_formation`) starts
with ``import control as ct``, no module imports it at its top. The
equations, the fused and sampled engines and their kernels never use it, and
importing it (with the scipy.signal and matplotlib it imports) was most of a
run's start (docs/speed.md, "Start-up").

docs/departures.md records where the paper is corrected and why.
"""

from .controller import ControllerGains, FaultCode, control_law, make_controller
from .estimator import adaptive_law, make_estimator
from .expressions import ExpressionError, parse_expression
from .obstacle_field import Obstacles, field_sums, make_obstacle_field
from .reference import basis, make_reference
from .robot import make_robot, unicycle_rates
from .transformer import make_transformer, transverse_function

__all__ = [
    "ControllerGains", "FaultCode", "control_law", "make_controller", "adaptive_law",
    "make_estimator", "ExpressionError", "parse_expression", "Obstacles", "field_sums",
    "make_obstacle_field", "basis", "make_reference", "make_robot", "unicycle_rates",
    "make_transformer", "transverse_function",
]
