"""``live --foxglove [PORT]``: watch a live run in Foxglove, and retune it while it runs.

``formation-sim run --foxglove`` streams a sampled run the same way, as it
is computed (:class:`FoxglovePlant`).

The adapter to ``foxglove-sdk`` (the ``[live]`` extra, import
``foxglove``). It starts Foxglove's WebSocket server on
``ws://127.0.0.1:PORT`` (default 8765; open it from Foxglove with
"Open connection") and, after each sample, logs:

- ``/scene`` (``foxglove.SceneUpdate``, frame ``world``): each robot (a
  sphere of its body radius and an arrow along its heading), its slot
  s_r - q_i (a small sphere), the obstacles where they are at the sample
  time (a cylinder of the inner radius and a ring at the outer one), the
  walls (line strips) and the graph's edges (lines from each robot to the
  robots it hears, and from the pinned ones to the reference point);
- ``/errors`` (JSON): ``t`` and each robot's formation error
  ``|s_i - s_r + q_i|`` and its law error ``e = (e_x, e_y)``, for a Plot panel.

Parameters (``Capability.Parameters``): ``k1``, ``k2`` and, with the safety
filter, ``alpha``. A change from Foxglove's Parameters panel is checked as a
scenario value is (a refused one keeps the old value and says why on
stderr), applied from the next sample on (the controller is rebuilt with
it: that sample may be late) and logged (:attr:`FoxgloveView.changes`, in
``metrics.json``).
"""

import dataclasses
import math
import socket
import sys
import threading

import numpy as np

from .refusal import MissingExtra, require, warn_line

__all__ = ["foxglove_refusal", "load_foxglove", "FoxgloveView", "FoxglovePlant", "PARAMETERS"]

#: The parameters a Foxglove client may change while the run goes on.
PARAMETERS = ("k1", "k2", "alpha")


def load_foxglove():
    """The ``foxglove`` module, or :class:`formation.refusal.MissingExtra` naming ``[live]``."""
    return require("foxglove", "live", "--foxglove (the Foxglove live view)")


def foxglove_refusal(port):
    """Why ``--foxglove PORT`` cannot start (one line), or None."""
    if not (0 < port < 65536):
        return f"--foxglove: port must be in 1..65535, got {port}"
    try:
        load_foxglove()
    except MissingExtra as exc:
        return str(exc)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            return f"--foxglove: port {port} is in use ({exc.strerror or exc})"
    return None


class FoxgloveView:
    """The Foxglove server of a live run: an observer of its loop (``view(k, loop, sig)``).

    Parameters
    ----------
    eng : formation.engines.sampled.SampledFormation
        The live engine (its scenario, layout and reference).
    port : int
    robot : str, optional
        A distributed node's robot: only it is drawn (the node knows no
        other pose).
    """

    def __init__(self, eng, port, robot=None):
        foxglove = load_foxglove()
        from foxglove.channels import SceneUpdateChannel
        from foxglove.websocket import Capability

        self.fg = foxglove
        self.eng = eng
        self.scenario = eng.formation.scenario
        self.robot = robot
        self.changes = []
        self._lock = threading.Lock()
        self._pending = {}
        self._values = {"k1": float(self.scenario.k1), "k2": float(self.scenario.k2)}
        if self.scenario.safety.cbf:
            self._values["alpha"] = float(self.scenario.safety.alpha)
        from foxglove.websocket import ServerListener

        view = self

        class Listener(ServerListener):  # the protocol's defaults, and the parameters
            def on_get_parameters(self, client, param_names, request_id=None):
                return view.on_get_parameters(client, param_names, request_id)

            def on_set_parameters(self, client, parameters, request_id=None):
                return view.on_set_parameters(client, parameters, request_id)

        self.context = foxglove.Context()
        self.server = foxglove.start_server(name="formation-tf live", host="127.0.0.1",
                                            port=int(port), capabilities=[Capability.Parameters],
                                            server_listener=Listener(), context=self.context)
        self.scene = SceneUpdateChannel("/scene", context=self.context)
        self.errors = foxglove.Channel("/errors", message_encoding="json", context=self.context,
                                       schema={"type": "object"})
        self.loop = None

    def attach(self, loop):
        """The loop this view draws and retunes."""
        self.loop = loop

    # ------------------------------------------------------------ the server's callbacks

    def on_get_parameters(self, client, param_names, request_id=None):
        from foxglove.websocket import Parameter

        with self._lock:
            vals = dict(self._values, **self._pending)
        names = param_names or list(vals)
        return [Parameter(n, value=float(vals[n])) for n in names if n in vals]

    def on_set_parameters(self, client, parameters, request_id=None):
        from foxglove.websocket import Parameter

        with self._lock:
            for p in parameters:
                if p.name in self._values and p.value is not None:
                    try:
                        v = float(p.get_value() if hasattr(p, "get_value") else p.value)
                    except (TypeError, ValueError):
                        continue
                    self._pending[p.name] = v
            vals = dict(self._values, **self._pending)
        return [Parameter(n, value=float(v)) for n, v in vals.items()]

    # ------------------------------------------------------------ each sample

    def __call__(self, k, loop, sig):
        t = k * loop.period
        self._draw(k, t, loop, sig)
        with self._lock:
            pending, self._pending = self._pending, {}
        if pending:
            self._retune(k + 1, pending)

    def _retune(self, k, pending):
        """Rebuild the controller with the changed parameters, each checked on its own: a
        refused value keeps the old one and says why."""
        from graphs.scenario import ScenarioError

        from .live import build_live_engine

        sc, new = self.scenario, {}
        for name in PARAMETERS:
            v = pending.get(name)
            if v is None or v == self._values.get(name):
                continue
            try:
                cand = (sc.replace(safety=dataclasses.replace(sc.safety, alpha=v))
                        if name == "alpha" else sc.replace(**{name: v}))
            except (ScenarioError, ValueError) as exc:
                warn_line(f"--foxglove: {name} = {v:g} refused: {exc}")
                continue
            sc, new[name] = cand, v
        if new:
            self.loop.retune(build_live_engine(sc))
            self.eng, self.scenario = self.loop.eng, sc
            self._values.update(new)
            self.changes.append({"sample": k, "t": k * self.loop.period, **new})
            sys.stderr.write(f"formation-sim: --foxglove: from sample {k} (t = "
                             f"{k * self.loop.period:g} s): "
                             + ", ".join(f"{n} = {v:g}" for n, v in new.items()) + "\n")
        self.server.publish_parameter_values(self._parameters())

    def _parameters(self):
        from foxglove.websocket import Parameter

        return [Parameter(n, value=float(v)) for n, v in self._values.items()]

    def _draw(self, k, t, loop, sig):
        from foxglove.messages import (ArrowPrimitive, Color, CylinderPrimitive, LinePrimitive,
                                       LinePrimitiveLineType, Point3, Pose, Quaternion,
                                       SceneEntity, SceneUpdate, SpherePrimitive, Timestamp,
                                       Vector3)

        from .engines.sample_step import SAMPLE_SIGNALS
        from .metrics import formation_error

        sc, lay = self.scenario, loop.eng.layout
        X = loop.states[-1]
        ix = lay.index
        ref = loop.eng.reference(t)
        stamp = Timestamp(sec=int(t), nsec=int(round((t - int(t)) * 1e9)) % 1_000_000_000)
        names = list(loop.names)
        draw = [names.index(self.robot)] if self.robot else list(range(len(names)))

        def pose(x, y, yaw=0.0):
            return Pose(position=Vector3(x=float(x), y=float(y), z=0.0),
                        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2),
                                               w=math.cos(yaw / 2)))

        blue, grey, red = (Color(r=0.2, g=0.4, b=0.9, a=1.0), Color(r=0.5, g=0.5, b=0.5, a=0.6),
                           Color(r=0.85, g=0.2, b=0.2, a=0.8))
        entities = []
        sx, sy = sig[SAMPLE_SIGNALS.index("sx")], sig[SAMPLE_SIGNALS.index("sy")]
        for i in draw:
            spec = sc.robot(names[i])
            x, y, th = X[ix["x"][i]], X[ix["y"][i]], X[ix["theta"][i]]
            body = spec.body_radius if spec.body_radius > 0 else 0.1
            qx, qy = spec.offset
            entities.append(SceneEntity(
                id=f"robot/{names[i]}", frame_id="world", timestamp=stamp,
                spheres=[SpherePrimitive(pose=pose(x, y), size=Vector3(x=2 * body, y=2 * body,
                                                                        z=0.05), color=blue),
                         SpherePrimitive(pose=pose(ref[0] - qx, ref[1] - qy),
                                         size=Vector3(x=0.1, y=0.1, z=0.1), color=grey)],
                arrows=[ArrowPrimitive(pose=pose(x, y, th), shaft_length=2 * body,
                                       shaft_diameter=0.03, head_length=0.08,
                                       head_diameter=0.08, color=blue)]))
        obs = sc.obstacle_set().at(t) if sc.moving_obstacles else sc.obstacle_set()
        for j, o in enumerate(sc.obstacles):
            cx, cy = obs.centers[j]
            entities.append(SceneEntity(
                id=f"obstacle/{j}", frame_id="world", timestamp=stamp,
                cylinders=[CylinderPrimitive(pose=pose(cx, cy), size=Vector3(
                    x=2 * o.inner_radius, y=2 * o.inner_radius, z=0.3), bottom_scale=1.0,
                    top_scale=1.0, color=red),
                    CylinderPrimitive(pose=pose(cx, cy), size=Vector3(
                        x=2 * o.outer_radius, y=2 * o.outer_radius, z=0.01), bottom_scale=1.0,
                        top_scale=1.0, color=Color(r=0.85, g=0.2, b=0.2, a=0.15))]))
        lines = []
        for w, wall in enumerate(getattr(sc, "walls", ())):
            pts = [Point3(x=float(px), y=float(py), z=0.0) for px, py in wall.points]
            if wall.closed:
                pts.append(pts[0])
            lines.append(LinePrimitive(type=LinePrimitiveLineType.LineStrip, points=pts,
                                       thickness=0.05, color=grey))
        edges = []
        for i in draw:  # each robot's in-neighbours, as it hears them (s_bar) ...
            for j, wgt in lay.lu_rows[i]:
                if j != i:
                    h = loop.heard_point(j) if self.robot else (sx[j], sy[j])
                    if h is None:
                        continue
                    edges += [Point3(x=float(h[0]), y=float(h[1]), z=0.0),
                              Point3(x=float(sx[i]), y=float(sy[i]), z=0.0)]
            if lay.robots[i].gains.pinned:  # ... and the leader's point for a pinned robot
                edges += [Point3(x=float(ref[0]), y=float(ref[1]), z=0.0),
                          Point3(x=float(sx[i]), y=float(sy[i]), z=0.0)]
        if edges:
            lines.append(LinePrimitive(type=LinePrimitiveLineType.LineList, points=edges,
                                       thickness=0.02, color=Color(r=0.1, g=0.6, b=0.2, a=0.8)))
        entities.append(SceneEntity(id="world", frame_id="world", timestamp=stamp, lines=lines,
                                    spheres=[SpherePrimitive(pose=pose(ref[0], ref[1]),
                                                             size=Vector3(x=0.15, y=0.15, z=0.15),
                                                             color=Color(r=0, g=0, b=0, a=1))]))
        self.scene.log(SceneUpdate(entities=entities), log_time=None)
        ex, ey = sig[SAMPLE_SIGNALS.index("e_x")], sig[SAMPLE_SIGNALS.index("e_y")]
        doc = {"t": t, "sample": k}
        for i in draw:
            err = formation_error(X[ix["x"][i]], X[ix["y"][i]], ref[0], ref[1],
                                  sc.robot(names[i]).offset)
            doc[names[i]] = {"error": float(err), "e_x": float(ex[i]), "e_y": float(ey[i])}
        self.errors.log(doc)

    def close(self):
        """Stop the server."""
        self.server.stop()


class FoxglovePlant:
    """``formation-sim run --foxglove``: the built-in plant, with each sample streamed.

    A :class:`formation.plant.Plant` for a sampled loop (the fused engine
    on a scenario with ``[control] rate``): the loop's own controller step
    (:class:`formation.live.CentralLoop` of the run's engine, its sensor
    noise included) on robots that move along the exact arcs
    (:class:`formation.live_fake.FakeRobots`, the sampled engine's plant),
    and a :class:`FoxgloveView` after each sample, as it is computed. The
    result is the sampled run's (``tests/test_formation/test_live_loops.py``
    checks the loop against the engine to 1e-9); ``extra["plant_metrics"]``
    holds the parameter changes made from Foxglove.
    """

    name = "exact"

    def __init__(self, port):
        self.port = int(port)

    def refusal(self, system):
        sc = system.formation.scenario
        if not hasattr(system, "controller_step"):
            return (f"{sc.source}: run --foxglove: streams the sampled loop sample by sample: "
                    "needs [control] rate and the fused engine (--engine fused)")
        return foxglove_refusal(self.port)

    def simulate(self, system, *, progress=False):
        import time

        from .live import CentralLoop
        from .live_fake import FakeRobots
        from .simulate import sample_count, sampled_result

        sc = system.formation.scenario
        t0 = time.perf_counter()
        loop, fake = CentralLoop(system), FakeRobots(system)
        view = FoxgloveView(system, self.port)
        view.attach(loop)
        kf = None
        try:
            for k in range(sample_count(sc.simulation.t_final, system.period)):
                sig = loop.sample(k, fake.pose)
                if loop.faults(sig).any():
                    kf = k
                    break
                v, w = loop.commands(sig)
                fake.t[:] = 0.0
                fake.twist[:] = np.stack([v, w], axis=1)
                fake.advance(system.period)
                view(k, loop, sig)
        finally:
            view.close()
        _, X, Y = loop.record()  # the states at the samples, as eng.run gives them
        return sampled_result(system, sc.simulation.t_final, sc.simulation.output_step, X, Y,
                              kf, t0, extra={"plant_metrics": {"foxglove_parameter_changes":
                                                               view.changes}})
