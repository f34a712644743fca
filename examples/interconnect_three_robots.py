"""Wiring three robots by hand with control.interconnect, block by block.

What ``graphs.build_formation`` does, spelled out for a 3-robot digraph:

    leader --> r1 --> r2
                \\      |
                 \\     v
                  +--> r3          (r3 receives from r1 and r2; only r1 hears the leader)

Per robot i the blocks are

    robot_i       states x, y, theta          inputs w_r, w_l            (1)-(2)
    transformer_i state zeta                  inputs x, y, theta, zeta_dot (3)-(6)
    field_i       static                      inputs px, py = s_bar      (7)-(8)
    controller_i  static                      own, field, reference, estimates, m_j  (13)
    estimator_i   states a_hat, d_hat          inputs z, rho   (robots with mu_i = 0) (15)

plus one ``reference`` (9). Every connection below comes from ONE list of
(destination, source) pairs, so the names cannot drift from the wiring.

Run: python examples/interconnect_three_robots.py [OUT_DIR]
"""

import sys

from _common import out_path

import control as ct
import matplotlib.pyplot as plt
import networkx as nx
import numpy as np

from blocks import (
    ControllerGains,
    Obstacles,
    make_controller,
    make_estimator,
    make_obstacle_field,
    make_reference,
    make_robot,
    make_transformer,
    parse_expression,
)
from blocks.controller import ESTIMATE_INPUTS, FIELD_INPUTS, OWN_INPUTS, REFERENCE_INPUTS
from graphs import lemma1_report, topology

ROBOTS = {  # name: (pose, offset, a_hat0, d_hat0)
    "r1": ((0.0, 1.0, 0.5), (2.0, 3.0), None, None),
    "r2": ((0.5, -1.0, 0.2), (3.0, -3.0), (0.8, 1.2), (0.5, 0.5)),
    "r3": ((-1.0, 0.0, 0.0), (5.0, 0.0), (1.5, 5.0), (0.0, 0.0)),
}
R_WHEEL, B_HALF, W1, W2, K1, K2, GAMMA = 0.25, 0.75, 0.1, 1.0, 2.0, 2.0, 4.0


def build():
    G = nx.DiGraph([("leader", "r1"), ("r1", "r2"), ("r1", "r3"), ("r2", "r3")])
    topo = topology(G, "leader")
    P = lemma1_report(topo).P_used  # paper's P if Lemma 1 holds, else the valid one
    rho = (parse_expression("t"), parse_expression("sin(0.1*t)"))
    syslist = [make_reference("reference", rho, a=(1.0, 10.0), d=(0.0, 0.0))]
    wires, x0 = [], {}
    obstacles = Obstacles.none()
    for name, (pose, q, a0, d0) in ROBOTS.items():
        i = topo.index[name]
        gains = ControllerGains(K1, K2, P[i], topo.mu[i], q, R_WHEEL, B_HALF, GAMMA)
        syslist += [make_robot(f"robot_{name}", R_WHEEL, B_HALF),
                    make_transformer(f"transformer_{name}", W1, W2),
                    make_obstacle_field(f"field_{name}", obstacles, q),
                    make_controller(f"controller_{name}", gains, topo.neighbors[name],
                                    lu_row=topo.lu_row(name))]
        rb, tf, fd, ct_ = (f"{k}_{name}" for k in ("robot", "transformer", "field", "controller"))
        wires += [(f"{rb}.w_r", f"{ct_}.w_r"), (f"{rb}.w_l", f"{ct_}.w_l")]
        wires += [(f"{tf}.{s}", f"{rb}.{s}") for s in ("x", "y", "theta")]
        wires += [(f"{tf}.zeta_dot", f"{ct_}.zeta_dot"), (f"{fd}.px", f"{tf}.sx"), (f"{fd}.py", f"{tf}.sy")]
        wires += [(f"{ct_}.theta", f"{rb}.theta")]
        wires += [(f"{ct_}.{s}", f"{tf}.{s}") for s in OWN_INPUTS if s != "theta"]
        wires += [(f"{ct_}.{s}", f"{fd}.{s}") for s in FIELD_INPUTS]
        wires += [(f"{ct_}.{s}", f"reference.{s}") for s in REFERENCE_INPUTS]
        for j, _w in topo.neighbors[name]:  # graph row i: whom robot i hears
            wires += [(f"{ct_}.m_x_{j}", f"field_{j}.m_x"), (f"{ct_}.m_y_{j}", f"field_{j}.m_y")]
        x0.update({f"{rb}_x": pose[0], f"{rb}_y": pose[1], f"{rb}_theta": pose[2], f"{tf}_zeta": 0.1})
        if not gains.pinned:
            es = f"estimator_{name}"
            syslist.append(make_estimator(es, GAMMA))
            wires += [(f"{ct_}.{s}", f"{es}.{s}") for s in ESTIMATE_INPUTS]
            wires += [(f"{es}.z_x", f"{ct_}.z_x"), (f"{es}.z_y", f"{ct_}.z_y"),
                      (f"{es}.rho_x", "reference.rho_x"), (f"{es}.rho_y", "reference.rho_y")]
            x0.update({f"{es}_a_hat_x": a0[0], f"{es}_a_hat_y": a0[1],
                       f"{es}_d_hat_x": d0[0], f"{es}_d_hat_y": d0[1]})
    outs = [(f"{n}_{s}", f"robot_{n}.{s}") for n in ROBOTS for s in ("x", "y")]
    outs += [("sr_x", "reference.sr_x"), ("sr_y", "reference.sr_y")]
    sys_ = ct.interconnect(syslist, connections=[[d, s] for d, s in wires], inplist=[], inputs=[],
                           outlist=[s for _, s in outs], outputs=[lbl for lbl, _ in outs],
                           name="three_robots", check_unused=False)
    X0 = np.array([x0[s] for s in sys_.state_labels])  # assembled by name
    return sys_, X0


def main(out_dir="out/examples", t_final=40.0):
    sys_, X0 = build()
    T = np.linspace(0.0, t_final, int(10 * t_final) + 1)
    resp = ct.input_output_response(sys_, T, X0=X0, solve_ivp_method="LSODA",
                                    solve_ivp_kwargs=dict(rtol=1e-7, atol=1e-9))
    y = dict(zip(resp.output_labels, np.asarray(resp.outputs)))
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(y["sr_x"], y["sr_y"], "k--", lw=1, label="reference")
    errors = {}
    for n, (_, q, _, _) in ROBOTS.items():
        ax.plot(y[f"{n}_x"], y[f"{n}_y"], label=n)
        errors[n] = np.hypot(y[f"{n}_x"] - y["sr_x"] + q[0], y[f"{n}_y"] - y["sr_y"] + q[1])
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend()
    ax.set_title("three robots wired by hand with control.interconnect")
    fig.savefig(out_path(out_dir, "interconnect_three_robots.png"), dpi=110, bbox_inches="tight")
    plt.close(fig)
    return resp, errors


if __name__ == "__main__":
    resp, errors = main(*sys.argv[1:2])
    for n, e in errors.items():
        print(f"{n}: final |s - s_r + q| = {e[-1]:.4f}")
