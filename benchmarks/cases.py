"""Benchmark scenarios: the paper's, and N robots on a chain, a binary tree or a random rooted digraph.

:func:`paper_scenario` is the built-in default (the paper's Section 4),
optionally sampled (``[control] rate``, adaptation, wheel limits) or with a
``[safety]`` table. :func:`grid_scenario` is the N-robot case below, with the
same options.

The formation is a square grid (spacing 3 m by default) translated along a circle,
``s_r = a ⊙ (cos 0.1t, sin 0.1t)`` with ``a = (R, R)``, R = 20 m (2 m/s).
Every robot starts near its target (0.1 m and 0.05 rad off), and the
estimating robots start with estimates 5 % off the truth, so a run tracks a
formation instead of gathering one from scratch.

Obstacles are placed where they matter but cannot trap anybody: each one
lies within its outer radius of some robot's target path (so the field is
used), at least 1 m from every target path (the potential-field fold of
docs/departures.md §10 is at about 0.8 m for these radii), away from every start
point and from each other (no two fields overlap by more than half). Inside the grid every point is within 1 m of
some robot's sweep, so they end up on the flanks of the swept band. The
choice is random but reproducible (``seed``).
"""

import math

import numpy as np
from scipy.spatial import cKDTree

from graphs.scenario import default_scenario, parse_scenario
from graphs.topology import binary_tree, chain, random_rooted_digraph

__all__ = ["GRAPHS", "make_graph", "grid_scenario", "paper_scenario", "real_robot",
           "OBSTACLE_RADII"]

GRAPHS = ("chain", "binary_tree", "random")
#: Inner and outer radius of the benchmark obstacles (strength 1).
OBSTACLE_RADII = (0.3, 1.5)
_SPACING = 3.0
_R = 20.0
_CLEAR = 1.0  # minimum distance from a target path to an obstacle centre


def make_graph(kind, n, seed=0):
    """The digraph of a case: ``"chain"``, ``"binary_tree"`` or ``"random"``.

    The random graph is :func:`graphs.topology.random_rooted_digraph` with
    p = min(0.1, 1/n): its random spanning tree plus about one extra edge per
    robot, so E is about 2N. (With two extra edges per robot the sparse LU
    of the stiff solver fills in: at N = 1,000 one factorisation took 0.9 s
    instead of 0.08 s, and a 20 s run about 5 minutes.)
    """
    if kind == "chain":
        return chain(n)
    if kind == "binary_tree":
        return binary_tree(n)
    if kind == "random":
        return random_rooted_digraph(n, p=min(0.1, 1.0 / n), seed=seed)
    raise ValueError(f"unknown graph kind {kind!r}; expected one of {GRAPHS}")


def _targets(n, t, spacing=_SPACING):
    """Grid offsets p (n, 2) and target paths (n, len(t), 2) for the exact reference."""
    k = math.ceil(math.sqrt(n))
    idx = np.arange(n)
    p = spacing * np.stack([idx % k - (k - 1) / 2, idx // k - (k - 1) / 2], axis=1)
    ref = _R * np.stack([np.cos(0.1 * t), np.sin(0.1 * t)], axis=1)  # (T, 2)
    return p, p[:, None, :] + ref[None, :, :]


def _place_obstacles(n, count, t_final, seed, spacing=_SPACING):
    if count == 0:
        return []
    rng = np.random.default_rng(seed + 1)
    t = np.linspace(0.0, t_final, int(t_final / 0.05) + 1)
    _, paths = _targets(n, t, spacing)
    pts = paths.reshape(-1, 2)
    r_in, r_out = OBSTACLE_RADII
    lo, hi = pts.min(axis=0) - r_out, pts.max(axis=0) + r_out
    cand = rng.uniform(lo, hi, size=(200_000, 2))
    d_path, _ = cKDTree(pts).query(cand)
    d_start, _ = cKDTree(paths[:, 0, :]).query(cand)
    # in some robot's field, clear of every fold, away from every start point
    ok = (d_path >= _CLEAR) & (d_path <= 0.95 * r_out) & (d_start > r_out + 1.0)
    chosen = []
    for c in cand[ok]:
        if all(math.dist(c, o) > r_out for o in chosen):
            chosen.append(c)
            if len(chosen) == count:
                break
    if len(chosen) < count:
        raise RuntimeError(f"could place only {len(chosen)} of {count} obstacles")
    return [{"center": [float(c[0]), float(c[1])], "inner_radius": r_in,
             "outer_radius": r_out, "strength": 1.0} for c in chosen]


#: The benchmark walls: straight segments of this length (m), their midpoints at least
#: ``_WALL_GAP`` apart, every point of a segment between ``_WALL_NEAR`` of some robot's target
#: path (so the filter's rows of the robots along the band's edge include it) and, for the
#: midpoint, ``_WALL_FAR`` (within the 2 m sensing range).
_WALL_LEN, _WALL_GAP, _WALL_NEAR, _WALL_FAR = 0.6, 0.8, (1.0, 1.25), 1.15
#: Moving obstacles: radius (inner; outer twice it) and the amplitude (m) and angular
#: frequency (rad/s) of the wobble about the grid cell's centre they ride along with.
_MOVER_R, _WOBBLE, _WOBBLE_W = 0.3, 0.2, 0.8


def _place_walls(n, count, t_final, seed, spacing=_SPACING):
    """``count`` one-segment walls along the swept band's edge (``[[walls]]`` tables).

    Inside the swept band every point is within spacing / 2 of some target path,
    so a segment whose every point is at least ``_WALL_NEAR[0]`` (> spacing / 2
    for spacings up to 2 m) from every path lies on the band's flanks: the robots
    of the grid's outer rows drive past it about a metre away, it never stands in
    anybody's way, and no start point is within 0.9 m of it.
    """
    if count == 0:
        return []
    rng = np.random.default_rng(seed + 2)
    t = np.linspace(0.0, t_final, int(t_final / 0.05) + 1)
    _, paths = _targets(n, t, spacing)
    pts = paths.reshape(-1, 2)
    tree = cKDTree(pts)
    lo, hi = pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0
    cand = rng.uniform(lo, hi, size=(200_000, 2))
    d, j = tree.query(cand)
    keep = (d >= _WALL_NEAR[0] + 0.05) & (d <= _WALL_FAR)
    cand, j = cand[keep], j[keep]
    chosen, walls = [], []
    along = np.linspace(-0.5, 0.5, 7)[:, None]
    for c, k in zip(cand, j):
        if chosen and cKDTree(chosen).query(c)[0] < _WALL_GAP:
            continue
        normal = (c - pts[k]) / np.linalg.norm(c - pts[k])
        tangent = np.array([-normal[1], normal[0]])
        seg = c + _WALL_LEN * along * tangent  # 7 points along the segment
        dseg, _ = tree.query(seg)
        if dseg.min() < _WALL_NEAR[0] or dseg.max() > _WALL_NEAR[1]:
            continue
        chosen.append(c)
        a, b = seg[0], seg[-1]
        walls.append({"points": [[float(a[0]), float(a[1])], [float(b[0]), float(b[1])]]})
        if len(walls) == count:
            return walls
    raise RuntimeError(f"could place only {len(walls)} of {count} walls")


def _moving_obstacles(n, count, seed, spacing=_SPACING):
    """``count`` obstacles that ride with the formation, each about a grid cell's centre.

    The centre of cell k is c_k + s_r(t) (the reference of :func:`grid_scenario`),
    plus a wobble of ``_WOBBLE`` m across the direction of travel's axes at
    ``_WOBBLE_W`` rad/s (phases and axes random), so each obstacle moves relative to
    its four corner robots (0.16 m/s) and stays within sensing range of them:
    a cell centre is spacing / sqrt(2) (1.27 m at 1.8 m) from each corner.
    """
    if count == 0:
        return []
    k = math.ceil(math.sqrt(n))
    p, _ = _targets(n, np.array([0.0]), spacing)
    rows = (n + k - 1) // k  # cells have four robots at their corners
    cells = [(a, b) for a in range(k - 1) for b in range(rows - 1)
             if (b + 1) * k + a + 1 < n]
    if len(cells) < count:
        raise RuntimeError(f"only {len(cells)} grid cells for {count} moving obstacles")
    rng = np.random.default_rng(seed + 3)
    out = []
    for c in rng.choice(len(cells), size=count, replace=False):
        a, b = cells[int(c)]
        q = p[b * k + a] + spacing / 2  # the cell's centre (offset from s_r)
        ph = float(rng.uniform(0.0, 2 * math.pi))
        ax = rng.normal(size=2)
        ax = _WOBBLE * ax / np.linalg.norm(ax)
        w = f"sin({_WOBBLE_W:g}*t + {ph:.4f})"
        out.append({"center": [f"{q[0]:.4f} + {_R:g}*cos(0.1*t) + {ax[0]:.4f}*{w}",
                               f"{q[1]:.4f} + {_R:g}*sin(0.1*t) + {ax[1]:.4f}*{w}"],
                    "inner_radius": _MOVER_R, "outer_radius": 2 * _MOVER_R, "strength": 1.0})
    return out


def real_robot(doc, rate=None, adaptation=None, max_wheel_speed=None, body_radius=None,
               safety=None):
    """Add the real-robot tables to a scenario document (in place) and return it.

    ``rate`` (Hz) makes it sampled (``[control]``, with ``adaptation`` if
    given); ``max_wheel_speed`` (rad/s) and ``body_radius`` (m) go to every
    robot; ``safety`` is the ``[safety]`` table as a dict. None leaves a key out.
    """
    if rate is not None:
        doc["control"] = {"rate": float(rate),
                          **({} if adaptation is None else {"adaptation": adaptation})}
    for r in doc["robots"]:
        if max_wheel_speed is not None:
            r["max_wheel_speed"] = float(max_wheel_speed)
        if body_radius is not None:
            r["body_radius"] = float(body_radius)
    if safety is not None:
        doc["safety"] = dict(safety)
    return doc


def paper_scenario(obstacles=True, **real):
    """The paper's scenario (the built-in default), with or without its two
    obstacles; ``real`` as for :func:`real_robot`.

    Examples
    --------
    >>> sc = paper_scenario(rate=50.0, adaptation="normalized", max_wheel_speed=20.0)
    >>> sc.control.rate, sc.control.adaptation, sc.robots[0].max_wheel_speed, len(sc.obstacles)
    (50.0, 'normalized', 20.0, 2)
    """
    sc = default_scenario()
    if not obstacles:
        sc = sc.without_obstacles()
    if not any(v is not None for v in real.values()):
        return sc
    return parse_scenario(real_robot(sc.to_document(), **real), source="<bench paper>")


def grid_scenario(n, graph="binary_tree", n_obstacles=0, t_final=20.0, seed=0, *,
                  spacing=_SPACING, P="auto", walls=0, moving_obstacles=0, **real):
    """``(digraph, Scenario)`` of one benchmark case.

    ``spacing`` (m) is the grid's; ``P`` the Lemma 1 P the controllers use
    (``gains.P``: "auto", "paper" or "alternative"); ``real`` (``rate``, ``adaptation``,
    ``max_wheel_speed``, ``body_radius``, ``safety``) as for :func:`real_robot`.
    ``walls`` one-segment walls on the flanks of the swept band, about a metre from
    the outer robots' paths (:func:`_place_walls`; they need the safety filter), and
    ``moving_obstacles`` obstacles riding with the formation about grid cells'
    centres (:func:`_moving_obstacles`), after the ``n_obstacles`` still ones.

    Examples
    --------
    >>> G, sc = grid_scenario(10, "chain", n_obstacles=2, t_final=5.0)
    >>> len(sc.robots), len(sc.obstacles), sc.reference.a
    (10, 2, (20.0, 20.0))
    >>> sc.control.rate is None
    True
    >>> G, sc = grid_scenario(4, rate=50.0, max_wheel_speed=40.0)
    >>> sc.control.rate, sc.robots[0].max_wheel_speed
    (50.0, 40.0)
    >>> G, sc = grid_scenario(16, walls=6, moving_obstacles=2, t_final=2.0, rate=50.0,
    ...                       spacing=1.8, body_radius=0.3, safety={"avoidance": "cbf"})
    >>> len(sc.walls), len(sc.obstacles), sc.moving_obstacles
    (6, 2, True)
    """
    G = make_graph(graph, n, seed)
    rng = np.random.default_rng(seed)
    p, _ = _targets(n, np.array([0.0]), spacing)
    robots = []
    for i in range(n):
        x0 = p[i] + np.array([_R, 0.0]) + rng.normal(0.0, 0.1, 2)
        robots.append({
            "name": f"r{i + 1}",
            "pose": [float(x0[0]), float(x0[1]), math.pi / 2 + float(rng.normal(0.0, 0.05))],
            "zeta": 0.1,
            "offset": [float(-p[i, 0]), float(-p[i, 1])],
            "wheel_radius": 0.25, "half_axle": 0.75, "omega1": 0.1, "omega2": 1.0,
            "gamma": 1.0,
            "a_hat": [float(_R * (1 + rng.uniform(-0.05, 0.05))) for _ in range(2)],
            "d_hat": [float(v) for v in rng.uniform(-0.1, 0.1, 2)],
        })
    edges = [[u, v, float(w)] for u, v, w in G.edges(data="weight", default=1.0)]
    doc = {
        "simulation": {"t_final": float(t_final), "output_step": 0.1, "method": "LSODA",
                       "rtol": 1e-8, "atol": 1e-10},
        "gains": {"k1": 2.0, "k2": 2.0, "P": P},
        "reference": {"rho": ["cos(0.1*t)", "sin(0.1*t)"], "a": [_R, _R]},
        "graph": {"leader": "leader", "edges": edges},
        "robots": robots,
        "obstacles": (_place_obstacles(n, n_obstacles, t_final, seed, spacing)
                      + _moving_obstacles(n, moving_obstacles, seed, spacing)),
    }
    if walls:
        doc["walls"] = _place_walls(n, walls, t_final, seed, spacing)
    real_robot(doc, **real)
    return G, parse_scenario(doc, source=f"<bench {graph} n={n} obstacles={n_obstacles}"
                                     f"{f' walls={walls}' if walls else ''}"
                                     f"{f' moving={moving_obstacles}' if moving_obstacles else ''}>")
