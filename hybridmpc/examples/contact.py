"""The ball and paddle of Marcucci & Tedrake (HSCC 2019, Section 7.2): 10 states, 2 inputs, 7 modes.

:func:`ball_and_paddle` (in :data:`hybridmpc.examples.PROBLEMS`) and the flip
:func:`ball_and_paddle_flip` (in :data:`hybridmpc.examples.BENCHMARKS`, from :data:`FLIP_X0`);
both importable from :mod:`hybridmpc.examples` as before.

Ceiling friction (:data:`CEILING_FRICTION`): the source's sliding modes on the ceiling
(``pwa_dynamics.py`` at c69e679, lines 235 and 264: ``f_m6 = {ftc: -mu fnc_m5, ...}``,
``f_m7 = {ftc: +mu fnc_m5, ...}``) push the contact point along its slip, so that modes 5-7
overlap on full-dimensional sets of (x, u). ``ceiling_friction="opposing"`` (the default) is the
physical law, friction against the slip (``ftc = +- mu fnc``: the signs of the paddle's modes
3 and 4 mirrored, since the ceiling's force enters the ball's velocity as ``-ftc`` and its spin as
``+ftc``); ``"source"`` is the source's model, for comparisons with its numbers.
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelError
from ..problem import HorizonProblem
from ..systems import PWAMode, PWASystem

__all__ = ["BALL_AND_PADDLE", "CEILING_FRICTION", "ball_and_paddle", "ball_and_paddle_flip", "FLIP_X0",
           "FLIP_HORIZON"]

#: The sign of the friction in the ceiling sliding modes 6 (slip right) and 7 (slip left), as
#: ``ftc = sign mu fnc``: ``"opposing"`` friction against the slip (the physical law, the default),
#: ``"source"`` the source's (``ftc = -+ mu fnc``, along the slip; its modes 5-7 overlap).
CEILING_FRICTION = {"opposing": (1, -1), "source": (-1, 1)}


def _ceiling_signs(ceiling_friction: str) -> tuple[int, int]:
    try:
        return CEILING_FRICTION[ceiling_friction]
    except (KeyError, TypeError):
        raise ModelError(f"ceiling_friction: expected one of {', '.join(map(repr, CEILING_FRICTION))}, "
                         f"got {ceiling_friction!r}") from None


#: Ball and paddle (Marcucci & Tedrake, HSCC 2019, Section 7.2): the REP's numeric_parameters.py.
BALL_AND_PADDLE = dict(m=1.0, r=0.1, d=0.4, l=0.3, mu=0.2, g=10.0, h=0.05)


def _ball_and_paddle_modes(m, r, d, l, mu, g, h, ceiling=(1, -1)):
    """The seven modes of the ball and paddle, derived as the REP's pwa_dynamics.py derives them
    (``ceiling``: the friction signs of modes 6, 7, ``ftc = sign mu fnc``; :data:`CEILING_FRICTION`).

    Every quantity is an affine row over ``w = [x (10), u (2), f (4), 1]`` with the contact forces
    ``f = [ftf, fnf, ftc, fnc]`` (tangential, normal; floor = paddle, ceiling); a mode fixes
    ``f`` as an affine function of ``(x, u)`` and its region is a list of rows ``<= 0``.
    """
    j = 0.4 * m * r ** 2
    e = np.eye(17)
    V = np.zeros((10, 17))  # next velocities (rows 5..9), semi-implicit Euler
    V[5] = e[5] + h / m * (e[12] - e[14])
    V[6] = e[6] + h / m * (e[13] - e[15]) - h * g * e[16]
    V[7] = e[7] + r * h / j * (e[12] + e[14])
    V[8], V[9] = e[8] + h * e[10], e[9] + h * e[11]
    X = V.copy()
    X[:5] = e[:5] + h * V[5:]
    svf, svc = X[5] + r * X[7] - X[8], X[5] - r * X[7]  # sliding velocities on floor and ceiling
    gapf, gapc = X[1] - X[4], (d - 2 * r) * e[16] - X[1]
    on_floor = [X[0] - X[3] - l * e[16], X[3] - X[0] - l * e[16]]
    on_ceiling = [X[0] - l * e[16], -X[0] - l * e[16]]
    free = np.zeros((4, 13))

    def sub(row, F):  # substitute f = F [x; u; 1]
        return row[list(range(12)) + [16]] + row[12:16] @ F

    def solve_for(rows, cols):  # the forces ``cols`` that zero ``rows`` (the others zero)
        F = free.copy()
        C = np.array([[rw[12 + c] for c in cols] for rw in rows])
        F[cols] = -np.linalg.solve(C, np.array([sub(rw, free) for rw in rows]))
        return F

    Ff, Fc = solve_for([svf, gapf], [0, 1]), solve_for([svc, gapc], [2, 3])

    def slide(F, pair, sign):
        out = F.copy()
        out[pair[0]] = sign * mu * F[pair[1]]
        return out

    floor, ceiling_rows = [sub(gapf, free), -sub(gapc, free)], [-sub(gapf, free), sub(gapc, free)]
    spec = [
        ("1: ball in the air", free, [-sub(gapf, free), -sub(gapc, free)]),
        ("2: sticking on the paddle", Ff, floor + [sub(r_, Ff) for r_ in on_floor]
         + [Ff[0] - mu * Ff[1], -Ff[0] - mu * Ff[1]]),
        ("3: sliding right on the paddle", slide(Ff, (0, 1), -1),
         floor + [sub(r_, slide(Ff, (0, 1), -1)) for r_ in on_floor] + [-sub(svf, slide(Ff, (0, 1), -1))]),
        ("4: sliding left on the paddle", slide(Ff, (0, 1), 1),
         floor + [sub(r_, slide(Ff, (0, 1), 1)) for r_ in on_floor] + [sub(svf, slide(Ff, (0, 1), 1))]),
        ("5: sticking on the ceiling", Fc, ceiling_rows + [sub(r_, Fc) for r_ in on_ceiling]
         + [Fc[2] - mu * Fc[3], -Fc[2] - mu * Fc[3]]),
        ("6: sliding right on the ceiling", slide(Fc, (2, 3), ceiling[0]),
         ceiling_rows + [sub(r_, slide(Fc, (2, 3), ceiling[0])) for r_ in on_ceiling]
         + [-sub(svc, slide(Fc, (2, 3), ceiling[0]))]),
        ("7: sliding left on the ceiling", slide(Fc, (2, 3), ceiling[1]),
         ceiling_rows + [sub(r_, slide(Fc, (2, 3), ceiling[1])) for r_ in on_ceiling]
         + [sub(svc, slide(Fc, (2, 3), ceiling[1]))]),
    ]
    modes = []
    for label, F, rows in spec:
        dyn = np.array([sub(rw, F) for rw in X])
        reg = np.array(rows)
        modes.append(PWAMode(dyn[:, :10], dyn[:, 10:12], dyn[:, 12], reg[:, :10], reg[:, 10:12], -reg[:, 12],
                             label))
    return modes


def ball_and_paddle(horizon: int = 3, *, ceiling_friction: str = "opposing", **overrides) -> HorizonProblem:
    """A ball juggled by a paddle under a ceiling: 10 states, 2 inputs, 7 modes (Marcucci & Tedrake,
    "Mixed-integer formulations for optimal control of piecewise-affine systems", HSCC 2019,
    Section 7.2; data and derivation from its repeatability package, TobiaMarcucci/pympc commit
    ffaecf3, ``repeatability_evaluation/numeric_parameters.py`` and ``pwa_dynamics.py``).

    State ``x = [xb, yb, tb, xf, yf, xdb, ydb, tdb, xdf, ydf]`` (ball position and angle, paddle
    position, their velocities), input ``u = [xd2f, yd2f]`` (the paddle's accelerations). A disc of
    mass m = 1, radius r = 0.1 and inertia j = 0.4 m r^2 meets the paddle (the floor, width
    2 l = 0.6) and a fixed ceiling (d = 0.4 above the floor's nominal height), friction mu = 0.2,
    g = 10; semi-implicit Euler with h = 0.05: ``v+ = v + h (forces, gravity, u)``, ``q+ = q + h v+``.
    Modes: 1 ball in the air (no force); 2-4 on the paddle, sticking (forces from zero slip and
    zero gap at the next step, inside the friction cone) or sliding right/left (``ftf = -+mu fnf``);
    5-7 the same on the ceiling (sliding right/left: ``ftc = +-mu fnc``, see ``ceiling_friction``).
    Regions are over (x, u) (the gaps and slips of the next step).
    Bounds: |x| <= [l, d - 2r, 1.2 pi, l, d - 2r - 0.05, 2, 2, 10, 2, 2], |u| <= 30.
    Weights: Q = diag(1, 1, .01, 1, 1, 1, 1, .01, 1, 1), R = diag(.01, .001), P = 0 (the source's
    Q and R are written times 2 for its 1/2 x'Qx cost). Our choice: no terminal constraint (the
    source's N = 20 ends at x_N = 0, infeasible from most states at short horizons; pass
    ``terminal=np.eye(10)`` for it); the state bounds hold on x_1 .. x_N (the source puts them in
    every region, i.e. on x_0 .. x_(N-1), and x_N = 0); no rate limit.

    ``ceiling_friction`` (:data:`CEILING_FRICTION`): ``"opposing"`` (default) the friction of the
    ceiling sliding modes 6, 7 against the slip, ``ftc = +-mu fnc``; the seven regions then meet
    only on their boundaries (no ModelWarning). ``"source"``: the source's ``ftc = -+mu fnc``
    (``pwa_dynamics.py`` at c69e679, lines 235 and 264), which pushes the contact point along its
    slip: modes 5, 6 and 7 then overlap on full-dimensional sets of (x, u) and the factory's
    problem warns (ModelWarning; the true system takes the first listed mode there). Until
    2026-12 this factory built the source's model (issue 27).
    """
    signs = _ceiling_signs(ceiling_friction)
    x_max = np.array([0.3, 0.2, 1.2 * np.pi, 0.3, 0.15, 2.0, 2.0, 10.0, 2.0, 2.0])
    names = ("xb", "yb", "tb", "xf", "yf", "xdb", "ydb", "tdb", "xdf", "ydf")
    system = PWASystem(_ball_and_paddle_modes(**BALL_AND_PADDLE, ceiling=signs), names)
    args = dict(Q=np.diag([1.0, 1.0, 0.01, 1.0, 1.0, 1.0, 1.0, 0.01, 1.0, 1.0]), R=np.diag([0.01, 0.001]),
                rate_limit=None, input_bounds=(-30.0, 30.0), state_bounds=(-x_max, x_max), P=np.zeros((10, 10)),
                terminal=None)
    args.update(overrides)
    return HorizonProblem(system, horizon, **args)


#: The flip's initial state (the REP's table_3_data.py): the ball on the paddle at rest, turned by pi.
FLIP_X0 = np.array([0.0, 0.0, np.pi, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
FLIP_HORIZON = 20  #: the flip's horizon (numeric_parameters.py)


def ball_and_paddle_flip(horizon: int = FLIP_HORIZON, *, ceiling_friction: str = "opposing",
                         **overrides) -> HorizonProblem:
    """The ball-and-paddle flip: :func:`ball_and_paddle` with ``x_N = 0`` (``terminal = I``), solved
    from :data:`FLIP_X0` (Marcucci & Tedrake, HSCC 2019, Section 7.2, Table 3 and Figure 6).

    Parameters
    ----------
    horizon : int
        N (the source's: 20). ``**overrides``: any :class:`HorizonProblem` argument.
    ceiling_friction : {"opposing", "source"}
        The friction of the ceiling sliding modes (:func:`ball_and_paddle`): ``"opposing"`` (default)
        against the slip, the physical law; ``"source"`` the source's sign, along the slip, for
        comparisons with its numbers (``benchmarks/flip.py source`` and ``bounds`` at N = 20).

    Notes
    -----
    Source: TobiaMarcucci/pympc ``repeatability_evaluation/`` at c69e679 (numeric files as in
    ffaecf3): ``numeric_parameters.py`` (N, bounds, Q, R, P = 0, X_N = {0}), ``pwa_dynamics.py``
    (modes; domains bound (x_t, u_t)), ``table_3_data.py`` (x0), ``pympc/control/hscc/utils.py``
    (cost ``sum_{t<N} 1/2 (x_t'Q x_t + u_t'R u_t)``, its Q, R twice ours: the cost (13), x_0 included).
    It bounds x_0 .. x_(N-1), (13) x_1 .. x_N: the same set (x0 inside, x_N = 0). No rate limit;
    the quadratic objective only. In :data:`BENCHMARKS` (run from its one state), not :data:`PROBLEMS`.
    The source's model has the ceiling friction's sign wrong: its sliding modes 6, 7
    (``ftc = -+ mu fnc``, ``pwa_dynamics.py`` lines 235 and 264) push the contact point along its
    slip, so modes 5-7 overlap on full-dimensional sets (``ceiling_friction="source"``: a
    ModelWarning); its MICP may pick any mode whose region holds, the true system takes the first
    listed. Every answer of the source's 1-hour runs plans mode 6 inside mode 5's region, and
    re-simulated through the true system misses x_N = 0 by 1.6-1.8 (``benchmarks/flip/source.csv``,
    the source's model). The default, ``"opposing"``, is the physical law (friction against the
    slip); its regions meet only on their boundaries. In it, bnb and the 'hull' MIQP prove the flip
    infeasible at N = 5, 8 and 10 (as in the source's model); no method has found an answer at
    N = 12-20 within 120-150 s. See ``benchmarks/flip/README.md`` for both models.
    """
    args = dict(terminal=np.eye(10))
    args.update(overrides)
    return ball_and_paddle(horizon, ceiling_friction=ceiling_friction, **args)
