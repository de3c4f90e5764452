"""The hover equilibrium: static cable tensions and the thrusts that hold them.

At hover R0 = I, every cable is vertical (q_i = -e3) and nothing moves. Cable i
pulls the payload up with T_i e3 at rho_i, so the payload is in equilibrium iff

    sum_i T_i = m0 g,    sum_i T_i rho_i,x = 0,    sum_i T_i rho_i,y = 0,

three linear equations in the n tensions (the height rho_i,z does not enter,
since vertical forces have no moment about a vertical lever arm component).
"""

from dataclasses import dataclass

import numpy as np

from .params import ParameterError


class HoverInfeasibleError(ValueError):
    """No static hover exists for this attachment geometry (the message says why)."""


@dataclass
class HoverEquilibrium:
    """Tensions and thrusts at hover; arrays are per quad, in quad order."""

    tensions: np.ndarray       # T_i, N (all > 0)
    thrusts: np.ndarray        # f_i = m_i g + T_i, N
    thrust_vectors: np.ndarray  # u_ie = f_i e3, N, shape (n, 3)


def static_tension_split(rho, m0, g):
    """Cable tensions T_i (N) that hold the payload level at hover.

    Unique for three attachment points not collinear in plan view; the
    minimum-norm solution for more; for collinear points, the minimum-norm one
    when the centre of mass lies on their line (otherwise infeasible). Raises
    HoverInfeasibleError when the equations have no solution or the solution
    would need a cable to push (T_i <= 0).
    """
    rho = np.asarray(rho, dtype=float).reshape(-1, 3)
    n = len(rho)
    A = np.vstack([np.ones(n), rho[:, 0], rho[:, 1]])
    b = np.array([m0 * g, 0.0, 0.0])
    T, *_ = np.linalg.lstsq(A, b, rcond=None)
    residual = np.linalg.norm(A @ T - b)
    if residual > 1e-9 * max(m0 * g, 1e-12):
        rank = np.linalg.matrix_rank(A, tol=1e-12)
        where = ("the single attachment point is not above the centre of mass"
                 if n == 1 else "the attachment points are collinear in plan view and "
                 "their line misses the centre of mass" if rank < 3 else "")
        raise HoverInfeasibleError(
            f"payload.attachment_points: no static hover ({where}; "
            f"moment imbalance {residual:.3g} N m)")
    if g > 0 and np.any(T <= 1e-12 * m0 * g):
        i = int(np.argmin(T))
        raise HoverInfeasibleError(
            f"payload.attachment_points[{i}]: hover would need tension {T[i]:.4g} N in "
            f"cable {i}, which a cable cannot give (the centre of mass lies outside "
            "what the attachment points can hold)")
    return T


def hover_equilibrium(params, check_thrust_limits=True):
    """Hover tensions and thrusts of a SystemParams; checks each quad can lift its share."""
    a = params.arrays()
    T = static_tension_split(a["rho"], a["m0"], a["g"])
    f = a["m"] * a["g"] + T
    if check_thrust_limits:
        for i, q in enumerate(params.quads):
            # A calibrated thrust_scale below 1: the motors give less than the map says.
            if f[i] > q.max_thrust * q.thrust_scale:
                raise ParameterError(
                    f"quads[{i}].max_thrust: hover needs {f[i]:.4g} N but the limit is "
                    f"{q.max_thrust * q.thrust_scale:.4g} N")
    return HoverEquilibrium(tensions=T, thrusts=f,
                            thrust_vectors=np.outer(f, [0.0, 0.0, 1.0]))


# The thrust ratio over hover the design needs under the ground's clamp
# (hardware.max_thrust_fraction): the paper's square within the envelope (climb at 1.5 m/s^2,
# leaning 8 deg) asks (g + 1.5) / g / cos(8 deg) = 1.165 x hover at its peak; 1.25 keeps 7 %
# more for gusts and a heavier-than-designed payload. ``qpdrake linearize`` refuses less.
HOVER_HEADROOM = 1.25


def hover_headroom_check(params, max_thrust_fraction, headroom=HOVER_HEADROOM):
    """The quads whose hover would leave less than ``headroom`` (a thrust ratio) under the
    ground's thrust clamp: [(index, name, hover N, usable N)] for each, where usable =
    max_thrust_fraction x max_thrust / headroom."""
    hover = hover_equilibrium(params, check_thrust_limits=False)
    out = []
    for i, (q, f) in enumerate(zip(params.quads, hover.thrusts)):
        usable = max_thrust_fraction * q.max_thrust * q.thrust_scale / headroom
        if f > usable:
            out.append((i, q.name, float(f), float(usable)))
    return out


def payload_capacity_kg(quad, max_thrust_fraction, headroom=HOVER_HEADROOM, gravity=9.81):
    """The share of a payload (kg) one quad can hover with ``headroom`` under the clamp."""
    return max(max_thrust_fraction * quad.max_thrust * quad.thrust_scale / headroom / gravity
               - quad.mass, 0.0)


def hover_headroom_refusal(params, clamp, headroom=HOVER_HEADROOM):
    """Why the drones of ``params`` cannot hover with ``headroom`` under the ground's thrust
    clamp (a fraction of max thrust), naming each and what it can carry; None if they can."""
    short = hover_headroom_check(params, clamp, headroom)
    if not short:
        return None
    groups = {}          # identical drones say it once
    for i, name, f, usable in short:
        groups.setdefault((name, round(f, 4), round(usable, 4)), []).append(f"quads[{i}]")
    capacity = {q.name: payload_capacity_kg(q, clamp, headroom, params.gravity)
                for q in params.quads}
    return "; ".join(
        f"{', '.join(who)} ({name}): hover needs {f:.4g} N, but with {headroom:g} x headroom "
        f"under the {100 * clamp:g} % thrust clamp (hardware.max_thrust_fraction) it may use "
        f"{usable:.4g} N; a {name} carries at most {1000 * capacity[name]:.1f} g of payload "
        f"with that margin (lighten the payload, add quads, or pick a stronger system.quad)"
        for (name, f, usable), who in groups.items())
