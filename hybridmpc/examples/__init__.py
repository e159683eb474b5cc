"""Problem layer: reference problems, the paper's Section 4 example and a problem set from the literature.

:data:`PROBLEMS` maps a name to a factory ``f(horizon, **overrides) -> HorizonProblem``;
:func:`problem` looks one up by name (``hybridmpc bench --problem NAME``). Every factory cites
its source and says which data is our choice; ``docs/problems.md`` has the equations. The ball and
paddle (:func:`ball_and_paddle`, :func:`ball_and_paddle_flip`) live in :mod:`hybridmpc.examples.contact`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg

from .._validate import as_psd, as_scalar
from ..errors import ModelError
from ..problem import HorizonProblem
from ..systems import Backlash, BacklashSystem, LinearPlant, PWAMode, PWASystem
from ..terminal import riccati
from . import contact
from .contact import BALL_AND_PADDLE, CEILING_FRICTION, FLIP_HORIZON, ball_and_paddle, ball_and_paddle_flip

__all__ = ["seron2005", "seron2005_plant", "seron2005_backlash", "SERON2005_X0", "SERON2005_U_PREV",
           "two_mode_pwa", "saturated_input", "dead_zone", "bemporad_morari1999", "ball_and_paddle",
           "humanoid_walls", "pendulum_wall", "coulomb_friction", "DC_MOTOR", "dc_motor_plant", "dc_motor_servo",
           "TWO_MASS", "two_mass_backlash", "PROBLEMS", "problem", "ball_and_paddle_flip", "FLIP_X0", "BENCHMARKS",
           "BALL_AND_PADDLE", "CEILING_FRICTION", "FLIP_HORIZON"]

#: Default initial state [z_0, xi_0] of the reproduction (the paper does not state one).
SERON2005_X0 = np.array([0.0, 1.0, 1.0])
#: Default previous input u_{-1}.
SERON2005_U_PREV = 0.0


def seron2005_plant() -> LinearPlant:
    """The plant of Section 4: ``A = [[1.7, -0.72], [1, 0]]``, ``B = [1, 0]``, ``y = [1, 0.2] xi``."""
    return LinearPlant(A=[[1.70, -0.72], [1.0, 0.0]], B=[1.0, 0.0], C=[1.0, 0.2])


def seron2005_backlash() -> Backlash:
    """The backlash of Section 4: ``m = 1``, ``r = 0.3``, ``l = -0.3``."""
    return Backlash(slope=1.0, right=0.3, left=-0.3)


def seron2005(horizon: int = 5, *, restricted: bool = False, **overrides) -> HorizonProblem:
    """The Section 4 problem: N = 5, Q = I, R = 0.01, Delta = 1 (exact over 3^N sequences).

    Parameters
    ----------
    horizon : int
    restricted : bool
        The paper's restricted sequence set (last mode not the dead zone, and no dead zone at
        all since Delta = 1 > r - l = 0.6): 2^N sequences, u_{N-1} fixed by (15).
    **overrides
        Any :class:`HorizonProblem` argument (e.g. ``R``, ``rate_limit``, ``input_bounds``).
    """
    system = BacklashSystem(seron2005_plant(), seron2005_backlash())
    args = dict(Q=np.eye(3), R=0.01, rate_limit=1.0)
    args.update(overrides)
    problem = HorizonProblem(system, horizon, **args)
    return problem.restricted() if restricted else problem


def _rotating_modes(labels: tuple[str, str]) -> list[PWAMode]:
    """The two modes of Bemporad & Morari's Example 4.1: ``x+ = 0.8 R(a) x + [0, 1]' u`` with
    ``a = +pi/3`` when ``x1 >= 0`` and ``-pi/3`` when ``x1 <= 0``, named by ``labels``."""
    def rot(a):
        return 0.8 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

    B = np.array([0.0, 1.0])
    return [PWAMode(rot(np.pi / 3), B, np.zeros(2), [[-1.0, 0.0]], [0.0], [0.0], labels[0]),
            PWAMode(rot(-np.pi / 3), B, np.zeros(2), [[1.0, 0.0]], [0.0], [0.0], labels[1])]


def two_mode_pwa(horizon: int = 4, **overrides) -> HorizonProblem:
    """A two-mode PWA plant (Bemporad & Morari, Automatica 1999, Example 4.1, with |u| <= 1).

    ``x+ = 0.8 R(+-pi/3) x + [0, 1] u``: the rotation turns one way when ``x1 >= 0`` and the
    other way when ``x1 <= 0``. Q = I, R = 0.1, Delta = 1, no terminal weight (``P = 0``) or constraint.
    """
    modes = _rotating_modes(("x1 >= 0", "x1 <= 0"))
    args = dict(Q=np.eye(2), R=0.1, rate_limit=1.0, input_bounds=(-1.0, 1.0), P=0.0)
    args.update(overrides)
    return HorizonProblem(PWASystem(modes), horizon, **args)


def saturated_input(horizon: int = 4, level: float = 0.5, **overrides) -> HorizonProblem:
    """A stable plant behind an input saturation ``v = sat(u)`` at +-``level``: three modes.

    ``xi+ = A xi + B sat(u)`` with the Section 4 plant; modes: u <= -level, |u| <= level,
    u >= level. Q = I, R = 0.01, Delta = 1, terminal weight Pbar, no terminal constraint.
    """
    plant = seron2005_plant()
    A, B = plant.A, plant.B
    zero = np.zeros((1, 2))
    modes = [
        PWAMode(A, np.zeros(2), -level * B, zero, [1.0], [-level], "u <= -level"),
        PWAMode(A, B, np.zeros(2), np.zeros((2, 2)), [1.0, -1.0], [level, level], "|u| <= level"),
        PWAMode(A, np.zeros(2), level * B, zero, [-1.0], [-level], "u >= level"),
    ]
    args = dict(Q=np.eye(2), R=0.01, rate_limit=1.0, P=plant.terminal_weight(np.eye(2)), terminal=None)
    args.update(overrides)
    return HorizonProblem(PWASystem(modes, ("xi1", "xi2")), horizon, **args)


def dead_zone(horizon: int = 4, width: float = 0.3, **overrides) -> HorizonProblem:
    """The Section 4 plant behind an input dead zone of half-width ``width``: three modes.

    ``v = 0`` for ``|u| <= width`` and ``v = u - width sign(u)`` outside, ``xi+ = A xi + B v``
    (the plant of :func:`seron2005_plant`); modes u <= -width (``xi+ = A xi + B u + width B``),
    |u| <= width (``xi+ = A xi``), u >= width (``xi+ = A xi + B u - width B``). The dead zone is
    the memoryless relative of the backlash (3); no source: ``width = 0.3`` (= r of Section 4),
    Q = I, R = 0.01, Delta = 1, terminal weight Pbar of (14) and no terminal constraint are our
    choice, as in :func:`saturated_input`.
    """
    plant = seron2005_plant()
    A, B, w = plant.A, plant.B, float(width)
    if not w > 0:
        raise ModelError(f"width: expected a positive half-width, got {width!r}")
    zero = np.zeros((1, 2))
    modes = [
        PWAMode(A, B, w * B, zero, [1.0], [-w], "u <= -width"),
        PWAMode(A, np.zeros(2), np.zeros(2), np.zeros((2, 2)), [1.0, -1.0], [w, w], "|u| <= width"),
        PWAMode(A, B, -w * B, zero, [-1.0], [-w], "u >= width"),
    ]
    args = dict(Q=np.eye(2), R=0.01, rate_limit=1.0, P=plant.terminal_weight(np.eye(2)), terminal=None)
    args.update(overrides)
    return HorizonProblem(PWASystem(modes, ("xi1", "xi2")), horizon, **args)


def _split(defaults: dict, overrides: dict, nonnegative: tuple[str, ...] = (), free: tuple[str, ...] = ()) -> dict:
    """The factory's own parameters: ``defaults`` updated by those of ``overrides`` (removed from
    it), each a number > 0 except those ``nonnegative`` (>= 0) and ``free`` (any; checked later)."""
    return {key: as_scalar(overrides.pop(key, value), key, positive=key not in nonnegative + free,
                           nonnegative=key in nonnegative) for key, value in defaults.items()}


#: The DC-motor servo of :func:`dc_motor_servo` (all ours): motor time constant ``T_m`` [s], gain
#: ``K`` [rad/s per unit input], sample time ``dt`` [s], and the backlash (3): ``m``, ``r``, ``l``.
DC_MOTOR = dict(T_m=1.0, K=1.0, dt=0.1, m=1.0, r=0.1, l=-0.1)


def dc_motor_plant(T_m: float = 1.0, K: float = 1.0, dt: float = 0.1) -> LinearPlant:
    """A DC motor's angle and speed, ``theta' = omega``, ``T_m omega' = -omega + K v``, held over ``dt``
    (zero-order hold, exact): with ``a = exp(-dt / T_m)``,
    ``A = [[1, T_m (1 - a)], [0, a]]``, ``B = K [dt - T_m (1 - a), 1 - a]``, ``y = theta``.
    An integrator (eigenvalue 1): not Schur stable, so (14) does not exist; stabilisable."""
    a = np.exp(-dt / T_m)
    return LinearPlant(A=[[1.0, T_m * (1 - a)], [0.0, a]], B=[K * (dt - T_m * (1 - a)), K * (1 - a)], C=[1.0, 0.0])


def dc_motor_servo(horizon: int = 4, **overrides) -> HorizonProblem:
    """A DC-motor position servo behind a backlash: the paper's structure (the backlash (3) at the
    input of a linear plant, :class:`BacklashSystem`) on an integrating plant; 3 states, 1 input, 3 modes.

    State ``x = [z, theta, omega]`` (``z_k = v_{k-1}``, the backlash output; the motor's angle and
    speed), input the command ``u``. The plant :func:`dc_motor_plant` with ``T_m = 1`` s, ``K = 1``,
    ``dt = 0.1`` s: ``A = [[1, 0.09516], [0, 0.90484]]``, ``B = [0.00484, 0.09516]``; the backlash
    ``m = 1``, ``r = 0.1``, ``l = -0.1`` (a play ``r - l = 0.2``, a twentieth of the input range).
    ``Delta = 1`` (the paper's), ``|u| <= 2``, ``Q = diag(0, 1, 0.1)``, ``R = 1e-3``, the terminal
    constraint (12) ``z_N = 0``, ``P = "lqr"``: ``blkdiag(0, Pbar)`` with ``Pbar`` the Riccati
    solution of the plant for ``Q_xi = diag(1, 0.1)`` and ``R / m^2``
    (:func:`hybridmpc.terminal.lqr_weight`; (14) needs a stable plant). A keyword of
    :data:`DC_MOTOR` changes the model (e.g. ``r=0.05, l=-0.05``).

    Sources: the model class, not the numbers. Backlash in mechanical systems and its control are
    surveyed by M. Nordin, P.-O. Gutman, "Controlling mechanical systems with backlash -- a survey",
    Automatica 38(10):1633-1649, 2002 (the paper's reference for the problem); the structure is the
    paper's (Seron, Yoo & Goodwin 2005, (1)-(3)). Our choice: all the numbers, the weights and the horizon.

    A dead band: every rest state (``z = omega = 0``, ``u`` in ``[l, r]``) is an equilibrium whatever
    ``theta``, and a correction must cross the play (``|u| > r`` for a step, at least ``R r^2``) and
    come back into it for (12): at rest with ``u_{-1} = 0`` the optimum leaves ``|theta| <= 2.5e-3``
    rad alone, so the closed loop comes to rest in that band, not at ``theta = 0``
    (``tests/test_backlash_plants.py``). Any quadratic ``P`` leaves one (the correction's cost does
    not vanish with the error); a smaller ``R`` or play narrows it.
    """
    p = _split(DC_MOTOR, overrides, free=("K", "l"))
    system = BacklashSystem(dc_motor_plant(p["T_m"], p["K"], p["dt"]), Backlash(p["m"], p["r"], p["l"]))
    args = dict(Q=np.diag([0.0, 1.0, 0.1]), R=1e-3, rate_limit=1.0, input_bounds=(-2.0, 2.0), P="lqr")
    args.update(overrides)
    return HorizonProblem(system, horizon, **args)


def bemporad_morari1999(horizon: int = 4, **overrides) -> HorizonProblem:
    """The two-mode plant of Bemporad & Morari, "Control of systems integrating logic, dynamics,
    and constraints", Automatica 35(3):407-427, 1999, Example 4.1, with its constraints.

    ``x+ = 0.8 [[cos a, -sin a], [sin a, cos a]] x + [0, 1]' u`` with ``a = +pi/3`` when
    ``x1 >= 0`` (mode 1) and ``a = -pi/3`` when ``x1 <= 0`` (mode 2); ``|x_i| <= 10`` (x_1 .. x_N)
    and ``|u| <= 1``. The constraints and the weights Q = I, R = 1 are those of the MPT toolbox's
    model of this example (kvasnica/mpt2, ``examples/models/pwa_sincos.m``: ymin/ymax = -+10 with
    C = I, umin/umax = -+1, no slew-rate limit, probStruct.Q = I, R = 1). Our choice: no rate limit,
    no terminal weight (``P = 0``) or constraint (that model has N = Inf). :func:`two_mode_pwa` is the same
    plant with R = 0.1, Delta = 1 and no state bounds.
    """
    modes = _rotating_modes(("x1 >= 0: a = +pi/3", "x1 <= 0: a = -pi/3"))
    args = dict(Q=np.eye(2), R=1.0, rate_limit=None, input_bounds=(-1.0, 1.0), state_bounds=(-10.0, 10.0),
                P=0.0, terminal=None)
    args.update(overrides)
    return HorizonProblem(PWASystem(modes), horizon, **args)


# ---------------------------------------------------------------------------------------------
# multi-input contact systems (the ball and paddle: :mod:`hybridmpc.examples.contact`)
# ---------------------------------------------------------------------------------------------
#: Humanoid balanced by its hands against two walls (Lin et al. 2024): humanoid_balancing_param.hpp.
HUMANOID = dict(m=25.0, h_com=0.4, h_arm=0.55, l_arm=0.3, I=0.8, mu=0.6, tau_max=7.0, f_max=500.0,
                d_right=0.4, d_left=-0.4, g=9.81, dt=0.02)


def humanoid_walls(horizon: int = 4, **overrides) -> HorizonProblem:
    """A humanoid balancing on its ankle and pushing with either hand on two walls: 2 states,
    3 inputs, 3 modes (X. Lin et al., "Accelerating hybrid model predictive control using
    warm-started generalized Benders decomposition", arXiv:2406.00780, humanoid example; data from
    its code, XuanLin/Benders-MPC ``include/problems/humanoid_balancing/humanoid_balancing_param.hpp``,
    "Table 1", Eqs. (33)-(35)).

    State ``x = [theta, theta_dot]`` (lean angle), input ``u = [tau, f_R, f_L]`` (ankle torque,
    right and left hand forces). Explicit Euler with dt = 0.02 of the inverted pendulum
    ``I theta'' = m g h_com theta + tau - h_arm f_R + h_arm f_L`` with m = 25, h_com = 0.4,
    h_arm = 0.55, I = 0.8, g = 9.81: ``A = [[1, dt], [m g h_com dt / I, 1]]``,
    ``B = [[0, 0, 0], [dt / I, -h_arm dt / I, h_arm dt / I]]``. A hand touches its wall (arm
    l_arm = 0.3, walls at d_R = 0.4, d_L = -0.4) when ``h_arm theta >= d_R - l_arm`` (mode 1) or
    ``h_arm theta <= d_L + l_arm`` (mode 2), else no contact (mode 3). Every mode keeps the ground
    friction ``|m^2 g h_com^2 / I theta + m h_com / I tau + (1 - m h_com h_arm / I) f_R
    + (m h_com h_arm / I - 1) f_L| <= mu m g`` (mu = 0.6) over the forces that act in it.
    Bounds: |tau| <= 7, 0 <= f <= 500, |theta| <= pi, |theta_dot| <= 5 pi. Weights Q = diag(1000,
    100), R = I, P = Qn = diag(2000, 200).

    The source forces a hand's force to 0 off its wall (big-M rows); here a hand's force has no
    effect off its wall (a zero column of B and of the friction row), so a force there only costs
    ``R``: the optimum is the source's (with the force 0) and every region is full-dimensional.
    Our choice: no terminal constraint, no rate limit (the source has neither); horizon (source 10).
    """
    p = HUMANOID
    m, hc, ha, I, dt, g = p["m"], p["h_com"], p["h_arm"], p["I"], p["dt"], p["g"]
    A = np.array([[1.0, dt], [m * g * hc * dt / I, 1.0]])
    B = np.array([[0.0, 0.0, 0.0], [dt / I, -ha * dt / I, ha * dt / I]])
    fric = np.array([m * m * g * hc * hc / I, m * hc / I, 1.0 - m * hc * ha / I, m * hc * ha / I - 1.0])
    lo, hi = p["d_left"] + p["l_arm"], p["d_right"] - p["l_arm"]
    modes = []
    for label, active, ex, e in (("1: right hand on its wall", (0, 1), [[-ha, 0.0]], [-hi]),
                                 ("2: left hand on its wall", (0, 2), [[ha, 0.0]], [lo]),
                                 ("3: no contact", (0,), [[ha, 0.0], [-ha, 0.0]], [hi, -lo])):
        keep = np.zeros(3)
        keep[list(active)] = 1.0
        row = np.concatenate([fric[:1], fric[1:] * keep])
        Ex = np.vstack([ex, [row[0], 0.0], [-row[0], 0.0]])
        Eu = np.vstack([np.zeros((len(e), 3)), row[1:], -row[1:]])
        bound = p["mu"] * m * g
        modes.append(PWAMode(A, B * keep, np.zeros(2), Ex, Eu, list(e) + [bound, bound], label))
    args = dict(Q=np.diag([1000.0, 100.0]), R=np.eye(3), rate_limit=None,
                input_bounds=([-p["tau_max"], 0.0, 0.0], [p["tau_max"], p["f_max"], p["f_max"]]),
                state_bounds=([-np.pi, -5 * np.pi], [np.pi, 5 * np.pi]), P=np.diag([2000.0, 200.0]), terminal=None)
    args.update(overrides)
    return HorizonProblem(PWASystem(modes, ("theta", "theta_dot")), horizon, **args)


#: Inverted pendulum on a cart against an elastic wall (Arnstrom et al. 2023): invpend_experiment.jl.
PENDULUM_WALL = dict(mc=1.0, mp=1.0, g=10.0, l=1.0, d=0.5, kappa=100.0, nu=10.0, Ts=0.1)


def pendulum_wall(horizon: int = 4, **overrides) -> HorizonProblem:
    """An inverted pendulum on a cart whose pole meets an elastic wall: 4 states, 1 input, 3 modes
    (D. Arnstrom, A. Bemporad, D. Axehill, "BnB-DAQP: a mixed-integer QP solver for embedded
    applications", IFAC World Congress 2023, hybrid MPC example; data from
    darnstrom/ifac2023-bnbdaqp ``invpend_experiment/invpend_experiment.jl``).

    State ``x = [cart position, pole angle, their rates]``, input the cart force ``u`` (|u| <= 1).
    Continuous linearization ``x' = Ac x + b1 u + b2 f`` with mc = mp = 1, l = 1, g = 10:
    ``Ac = [[0, 0, 1, 0], [0, 0, 0, 1], [0, mp g / mc, 0, 0], [0, (mc + mp) g / (mc l), 0, 0]]``,
    ``b1 = [0, 0, 1/mc, 1/(mc l)]``, ``b2 = [0, 0, 0, -1/(mp l)]``; zero-order hold with
    Ts = 0.1 (``F, [g1 g2]``, as LinearMPC.zoh). The wall at d = 0.5 pushes with
    ``f = kappa delta + nu delta'`` (kappa = 100, nu = 10) when the penetration
    ``delta = -x1 + l x2 - d >= 0`` and ``kappa delta + nu delta' >= 0``, else f = 0, held over the
    sample as in the source's simulation (``invpend_step``): mode 1 contact
    (``x+ = (F + g2 (kappa c_d + nu c_v)) x + g1 u - kappa d g2``), mode 2 ``delta <= 0`` and mode 3
    ``delta >= 0, kappa delta + nu delta' <= 0`` (``x+ = F x + g1 u``). Bounds |x| <= [d, pi/10, 2, 1];
    Q = I, R = 1, P = the DARE solution for (F, g1, Q, R) (the source's Qf = ared(F, G[:, 1], ...)).
    Our choice: the source's weight 1e-4 on the wall force is dropped (the force is a function of
    the state here, not an input), no rate limit, no terminal constraint; horizon (source 6).
    """
    p = PENDULUM_WALL
    mc, mp, g, l, d, k, nu, Ts = (p[n] for n in ("mc", "mp", "g", "l", "d", "kappa", "nu", "Ts"))
    Ac = np.zeros((4, 4))
    Ac[0, 2] = Ac[1, 3] = 1.0
    Ac[2, 1], Ac[3, 1] = mp * g / mc, (mc + mp) * g / (mc * l)
    Bc = np.array([[0.0, 0.0], [0.0, 0.0], [1 / mc, 0.0], [1 / (mc * l), -1 / (mp * l)]])
    M = scipy.linalg.expm(np.block([[Ac, Bc], [np.zeros((2, 6))]]) * Ts)
    F, g1, g2 = M[:4, :4], M[:4, 4], M[:4, 5]
    c_d, c_v = np.array([-1.0, l, 0.0, 0.0]), np.array([0.0, 0.0, -1.0, l])
    force = k * c_d + nu * c_v  # f = force @ x - kappa d in contact
    none = np.zeros(4)
    modes = [
        PWAMode(F + np.outer(g2, force), g1, -k * d * g2, [-c_d, -force], [0.0, 0.0], [-d, -k * d],
                "1: pole pushed by the wall"),
        PWAMode(F, g1, none, [c_d], [0.0], [d], "2: no contact (delta <= 0)"),
        PWAMode(F, g1, none, [-c_d, force], [0.0, 0.0], [-d, k * d], "3: separating (delta >= 0, no push)"),
    ]
    P = scipy.linalg.solve_discrete_are(F, g1[:, None], np.eye(4), np.eye(1))
    x_max = np.array([d, np.pi / 10, 2.0, 1.0])
    args = dict(Q=np.eye(4), R=1.0, rate_limit=None, input_bounds=(-1.0, 1.0), state_bounds=(-x_max, x_max),
                P=0.5 * (P + P.T), terminal=None)
    args.update(overrides)
    return HorizonProblem(PWASystem(modes, ("xc", "theta", "xc_dot", "theta_dot")), horizon, **args)


# ---------------------------------------------------------------------------------------------
# a discontinuous system
# ---------------------------------------------------------------------------------------------
def coulomb_friction(horizon: int = 4, **overrides) -> HorizonProblem:
    """A mass pushed by a force against Coulomb friction: 2 states, 1 input, 2 modes; the dynamics
    jump at v = 0 (the friction force changes sign there), so ``system.continuous`` is False.

    State ``x = [position, velocity]``, input the force ``u`` (per unit mass). A double integrator
    held over the sample time dt = 0.2 (``B = [dt^2 / 2, dt]``), its velocity damped by 0.95 per
    step (viscous friction), and Coulomb friction of magnitude mu = 1.5 against the motion, held
    over the sample like ``u``: ``x+ = A x + B u + B f`` with ``A = [[1, dt], [0, 0.95]]`` and
    ``f = +mu`` in mode 1 (``v <= 0``), ``f = -mu`` in mode 2 (``v >= 0``). Mode 1 is listed first
    and owns v = 0 (there the friction is +mu); mode 2's row ``-v <= 0`` is its jump row
    (:attr:`PWASystem.jumps`: the exact methods keep mode 2's planned states strictly above v = 0,
    ``systems.py``, Boundaries). Bounds |u| <= 3, |x| <= 4, |v| <= 3, rate limit 1.5;
    Q = diag(1, 0.2), R = 0.05, P = diag(2, 0.5), no terminal constraint.

    Sources: the model class, not the numbers. Coulomb friction is a classic example of a
    mechanical system whose dynamics switch on the sign of the velocity, modelled as a
    complementarity system (W.P.M.H. Heemels, B. Brogliato, "The complementarity class of hybrid
    dynamical systems", European Journal of Control 9:322-360, 2003); linear complementarity, MLD
    and PWA systems are equivalent under mild assumptions (W.P.M.H. Heemels, B. De Schutter,
    A. Bemporad, "Equivalence of hybrid dynamical models", Automatica 37(7):1085-1091, 2001), and
    the MLD form models the strict inequality of a discontinuity with a margin (Bemporad & Morari,
    Automatica 35(3):407-427, 1999). Our choice: all the data (dt, mu, the damping 0.95, bounds,
    rate limit, weights, horizon), and the two-mode sliding model itself: it has no sticking mode
    (at v = 0 the friction is +mu whatever u is, where Coulomb's law would hold the mass at rest
    while |u| <= mu). The data is a reproduction case of a bug report on discontinuous systems.
    """
    dt, mu = 0.2, 1.5
    A, B = np.array([[1, dt], [0, 0.95]]), np.array([0.5 * dt * dt, dt])
    c = np.array([-0.5 * mu * dt * dt, -mu * dt])
    modes = [PWAMode(A, B, -c, [[0, 1]], [0], [0], "v <= 0: friction +mu"),
             PWAMode(A, B, c, [[0, -1]], [0], [0], "v >= 0: friction -mu")]
    args = dict(Q=np.diag([1, 0.2]), R=0.05, rate_limit=1.5, input_bounds=(-3, 3), state_bounds=([-4, -3], [4, 3]),
                P=np.diag([2, 0.5]), terminal=None)
    args.update(overrides)
    return HorizonProblem(PWASystem(modes), horizon, **args)


# ---------------------------------------------------------------------------------------------
# backlash in a drive train (discontinuous)
# ---------------------------------------------------------------------------------------------
#: The two-mass drive train of :func:`two_mass_backlash` (all ours): motor and load inertias, shaft
#: stiffness ``k`` and damping ``c``, viscous friction ``b_m``, ``b_l``, half-gap ``alpha`` [rad], ``dt`` [s].
TWO_MASS = dict(J_m=1.0, J_l=2.0, k=50.0, c=0.5, b_m=0.1, b_l=0.5, alpha=0.05, dt=0.05)


def _two_mass_modes(J_m, J_l, k, c, b_m, b_l, alpha, dt) -> list[PWAMode]:
    """Gap, contact ``delta >= alpha``, contact ``delta <= -alpha``: each mode's affine ODE held over
    ``dt`` (zero-order hold of ``u`` and of the mode, exact: ``expm`` of the augmented matrix)."""
    free = np.array([[0.0, 1.0, -1.0], [0.0, -b_m / J_m, 0.0], [0.0, 0.0, -b_l / J_l]])
    to_shaft = np.array([0.0, -1.0 / J_m, 1.0 / J_l])  # the shaft torque's effect on x'
    engaged = free + np.outer(to_shaft, [k, c, -c])  # tau = k delta + c delta' (then -+ k alpha)

    def held(Ac, f):
        M = np.zeros((5, 5))
        M[:3, :3], M[1, 3], M[:3, 4] = Ac, 1.0 / J_m, f
        E = scipy.linalg.expm(M * dt)
        return E[:3, :3], E[:3, 3], E[:3, 4]

    row = np.array([[1.0, 0.0, 0.0]])
    return [PWAMode(*held(free, np.zeros(3)), np.vstack([row, -row]), [0.0, 0.0], [alpha, alpha],
                    "1: gap, |delta| <= alpha, no shaft torque"),
            PWAMode(*held(engaged, k * alpha * -to_shaft), -row, [0.0], [-alpha], "2: contact, delta >= alpha"),
            PWAMode(*held(engaged, k * alpha * to_shaft), row, [0.0], [-alpha], "3: contact, delta <= -alpha")]


def two_mass_backlash(horizon: int = 4, **overrides) -> HorizonProblem:
    """A two-mass drive train whose shaft has a backlash gap (the dead-zone model): 3 states, 1 input,
    3 modes; discontinuous at the gap's edges (``system.continuous`` is False).

    State ``x = [delta, omega_m, omega_l]`` (the shaft twist ``theta_m - theta_l``, motor and load
    speeds), input the motor torque ``u``. ``delta' = omega_m - omega_l``,
    ``J_m omega_m' = u - b_m omega_m - tau``, ``J_l omega_l' = tau - b_l omega_l`` with the shaft torque
    ``tau = k (delta - alpha) + c delta'`` for ``delta >= alpha`` (mode 2), ``0`` in the gap
    ``|delta| <= alpha`` (mode 1), ``k (delta + alpha) + c delta'`` for ``delta <= -alpha`` (mode 3);
    each mode held over ``dt`` (zero-order hold, exact for the mode taken at ``x_k``). Data
    :data:`TWO_MASS`: ``J_m = 1``, ``J_l = 2``, ``k = 50``, ``c = 0.5``, ``b_m = 0.1``, ``b_l = 0.5``,
    ``alpha = 0.05`` rad, ``dt = 0.05`` s (the engaged drive's resonance ``sqrt(k (1/J_m + 1/J_l))
    = 8.7`` rad/s: about 14 samples a period). ``|u| <= 5``, ``|delta| <= 0.2``, ``|omega| <= 2``, no rate
    limit; ``Q = I``, ``R = 0.01``, no terminal constraint; a factory keyword of
    :data:`TWO_MASS` changes the model (e.g. ``c=0``).

    Boundaries: the gap mode, listed first, owns ``delta = +-alpha``; the contact modes' rows are jump
    rows (the damping torque ``c delta'`` jumps there, and even at ``c = 0`` the sampled maps of gap
    and contact differ on the boundary), so the exact methods keep their planned contact states
    strictly beyond the gap (``systems.py``, Boundaries).

    Terminal weight, chosen: ``P = "lqr"``, the Riccati weight of the gap mode (the mode that holds
    the origin), the cost of a local controller where the drive comes to rest. It exists because of
    the load's friction ``b_l > 0`` (in the gap the load speed is not controllable and only decays;
    with ``b_l = 0`` P="lqr" is an error) and prices a tail in which the load coasts.
    ``P="engaged"`` (this factory's) takes the Riccati weight of the engaged drive (``alpha = 0``),
    which prices a tail of braking through the shaft, valid nowhere near rest in the gap; from 12
    seeded states its closed loops cost 11 % less in all, less from 8 and more from 4
    (``docs/problems.md``). Near rest neither crosses the gap to brake the load, which its friction
    stops (slowly: about 0.01 rad/s is left after 150 steps from 1 rad/s).

    Sources: the model class, not the numbers. Backlash with an elastic shaft is traditionally
    modelled as a dead zone, the shaft torque a function of the twist; with internal damping that
    model can compute the torque with the wrong sign (M. Nordin, J. Galic, P.-O. Gutman, "New
    models for backlash and gear play", Int. J. Adaptive Control and Signal Processing 11:49-63,
    1997; here: pulling just past an edge when the twist opens fast), which this model keeps. The
    control of such systems is surveyed by M. Nordin, P.-O. Gutman, "Controlling mechanical systems
    with backlash -- a survey", Automatica 38(10):1633-1649, 2002; a hybrid model, control and
    estimation of a drive with backlash: P. Rostalski, T. Besselmann, M. Baric, F. Van Belzen,
    M. Morari, "A hybrid approach to modelling, control and state estimation of mechanical systems
    with backlash", Int. J. Control 80(11):1729-1740, 2007 (its text not consulted here: no number
    or equation is taken from it).
    """
    p = _split(TWO_MASS, overrides, nonnegative=("c", "b_m", "b_l"))
    modes = _two_mass_modes(**p)
    args = dict(Q=np.eye(3), R=0.01, rate_limit=None, input_bounds=(-5.0, 5.0),
                state_bounds=([-0.2, -2.0, -2.0], [0.2, 2.0, 2.0]), P="lqr", terminal=None)
    args.update(overrides)
    if isinstance(args["P"], str) and args["P"] == "engaged":
        engaged = _two_mass_modes(**dict(p, alpha=0.0))[1]
        args["P"] = riccati(engaged.A, engaged.Bm, as_psd(args["Q"], "Q", 3), as_psd(args["R"], "R", 1),
                            "the engaged drive (alpha = 0)")
    return HorizonProblem(PWASystem(modes, ("delta", "omega_m", "omega_l")), horizon, **args)


# ---------------------------------------------------------------------------------------------
# the catalogue
# ---------------------------------------------------------------------------------------------
#: The problem set: name -> factory ``f(horizon, **overrides)`` (``hybridmpc bench --problem NAME``).
PROBLEMS: dict[str, Callable[..., HorizonProblem]] = {
    "seron2005": seron2005,
    "bemporad_morari1999": bemporad_morari1999,
    "saturation": saturated_input,
    "dead_zone": dead_zone,
    "pendulum_wall": pendulum_wall,
    "humanoid_walls": humanoid_walls,
    "ball_and_paddle": ball_and_paddle,
    "coulomb_friction": coulomb_friction,
    "dc_motor_servo": dc_motor_servo,
    "two_mass_backlash": two_mass_backlash,
}


#: The flip's initial state (the REP's table_3_data.py): the ball on the paddle at rest, turned by pi
#: (:data:`hybridmpc.examples.contact.FLIP_X0`).
FLIP_X0 = contact.FLIP_X0
#: Fixed-state benchmarks (name -> (factory, initial state)), outside the sampled set; found by :func:`problem`.
BENCHMARKS: dict[str, tuple[Callable[..., HorizonProblem], np.ndarray]] = {
    "ball_and_paddle_flip": (ball_and_paddle_flip, FLIP_X0),
}


def problem(name: str, horizon: int | None = None, **overrides) -> HorizonProblem:
    """The catalogue's problem ``name`` (:data:`PROBLEMS`) at ``horizon`` (the factory's default
    when None), with :class:`HorizonProblem` arguments or the factory's own (e.g. ``width``) overridden.

    Raises
    ------
    ModelError
        For a name not in the catalogue (the message lists the names).
    """
    try:
        factory = PROBLEMS[name] if name in PROBLEMS else BENCHMARKS[name][0]
    except (KeyError, TypeError):
        raise ModelError(f"problem: expected one of {', '.join(PROBLEMS)}, got {name!r}") from None
    return factory(**overrides) if horizon is None else factory(horizon, **overrides)
