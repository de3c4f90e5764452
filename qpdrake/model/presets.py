"""Ready-made payloads and quads: the paper's rod and triangle, polygons, boxes, PlutoX.

Inertias come from Drake's ``UnitInertia`` where Drake has the shape, and from
the textbook thin-plate formulas otherwise (each says which).
"""

import numpy as np
from pydrake.multibody.tree import UnitInertia

import copy

from .params import (AirDrag, AttitudePidGains, CableParams, PayloadParams, QuadParams,
                     SystemParams)

# Still air at sea level and 20 C: density (kg/m^3) and dynamic viscosity (Pa s).
AIR_DENSITY = 1.2
AIR_VISCOSITY = 1.8e-5
# Drag coefficients of a flat plate broadside (long strip, and a compact plate) and a
# blunt body end-on, no unit (Hoerner, Fluid-Dynamic Drag, ch. 3).
CD_STRIP, CD_PLATE, CD_END = 2.0, 1.17, 1.0


def _box_inertia(mass, lx, ly, lz):
    return (mass * UnitInertia.SolidBox(lx, ly, lz).CopyToFullMatrix3()).tolist()


def _air_drag(**coefficients):
    """AirDrag from numbers of any float type, stored as plain floats (so scenarios dump)."""
    return AirDrag(**{k: [float(c) for c in v] for k, v in coefficients.items()})


def strip_drag(length, width, thickness):
    """AirDrag of a thin strip along body x (width along y, thickness along z), in still air.

    Quadratic terms are 1/2 rho Cd A per axis (and its integral along the strip for
    rotation: about x the two half-widths sweep rho Cd L w^4 / 64, about y and z the two
    half-lengths rho Cd h L^4 / 64 with h the swept height). Linear terms are the slow-flow
    (Stokes) limits that dominate a slow spin: a slender body's resistance 4 pi mu L /
    (ln(L/w) + 1/2) broadside and 2 pi mu L / (ln(L/w) - 1/2) along, and about the long
    axis the 2-D rotating ellipse's 2 pi mu (a^2 + b^2) per length (a, b the half-width and
    half-thickness). The long-axis spin is what the cables cannot control, so this last
    coefficient is the one that makes it decay (time constant J_xx / c, about 2 min for
    the paper's strip).
    """
    L, w, t = float(length), float(width), float(thickness)
    rho, mu, log = AIR_DENSITY, AIR_VISCOSITY, np.log(length / max(width, thickness))
    side = 4 * np.pi * mu * L / (log + 0.5)
    return _air_drag(
        linear=[2 * np.pi * mu * L / max(log - 0.5, 0.5), side, side],
        quadratic=[0.5 * rho * CD_END * w * t, 0.5 * rho * CD_STRIP * L * t,
                   0.5 * rho * CD_STRIP * L * w],
        rotational_linear=[2 * np.pi * mu * ((w / 2) ** 2 + (t / 2) ** 2) * L,
                           side * L**2 / 12, side * L**2 / 12],
        rotational_quadratic=[rho * CD_STRIP * L * w**4 / 64, rho * CD_STRIP * w * L**4 / 64,
                              rho * CD_STRIP * t * L**4 / 64])


def plate_drag(area, thickness, perimeter):
    """AirDrag of a compact flat plate in the body x-y plane (its normal along z).

    Treated as the disk of the same area (radius a): broadside 1/2 rho Cd A, edgewise
    1/2 rho Cd_strip (perimeter / 2) t; tumbling about a diameter rho Cd 8 a^5 / 30 (the
    quadratic pressure integral over the disk); slow-flow terms 8 mu a broadside, 16/3 mu a
    edgewise (Stokes disk) and 32/3 mu a^3 for rotation about any axis.
    """
    a = np.sqrt(float(area) / np.pi)
    rho, mu = AIR_DENSITY, AIR_VISCOSITY
    edge = 0.5 * rho * CD_STRIP * 0.5 * float(perimeter) * float(thickness)
    tumble = rho * CD_PLATE * 8 * a**5 / 30
    spin = 32.0 / 3.0 * mu * a**3
    return _air_drag(linear=[16 / 3 * mu * a, 16 / 3 * mu * a, 8 * mu * a],
                   quadratic=[edge, edge, 0.5 * rho * CD_PLATE * float(area)],
                   rotational_linear=[spin, spin, spin],
                   rotational_quadratic=[tumble, tumble, 0.0])


def mdf_strip_payload(mass=0.024, length=0.60, width=0.015, thickness=0.003):
    """The paper's MDF strip (24 g, 0.60 x 0.015 x 0.003 m), hung from its two ends.

    The strip lies along body x; the two attachment points are its end centres,
    so they are collinear with the centre of mass and the strip's spin about
    its own axis is not controllable by the cables (docs/linearization.md, uncontrollable modes).
    """
    half = 0.5 * length
    return PayloadParams(
        name="mdf_strip",
        mass=mass,
        inertia=_box_inertia(mass, length, width, thickness),
        attachment_points=[[half, 0.0, 0.0], [-half, 0.0, 0.0]],
        drag=strip_drag(length, width, thickness),
        half_extents=[half, 0.5 * width, 0.5 * thickness],
    )


def regular_polygon_payload(n, mass, side, thickness=0.003, name=None):
    """A regular n-gon plate (n >= 3) in the body x-y plane, hung from its corners.

    Corner k sits at angle 2 pi k / n from body x. Inertia of a thin uniform
    regular polygon with circumradius r: J_z = m r^2 (1 + 2 cos^2(pi/n)) / 6,
    J_x = J_y = J_z / 2 (perpendicular-axis theorem), plus m t^2 / 12 in x and y
    for the plate's thickness t.
    """
    if int(n) != n or n < 3:
        raise ValueError(f"regular_polygon_payload: n must be an integer >= 3, got {n!r}")
    n = int(n)
    r = side / (2.0 * np.sin(np.pi / n))
    jz = mass * r**2 * (1.0 + 2.0 * np.cos(np.pi / n) ** 2) / 6.0
    jxy = 0.5 * jz + mass * thickness**2 / 12.0
    angles = 2.0 * np.pi * np.arange(n) / n
    corners = np.stack([r * np.cos(angles), r * np.sin(angles), np.zeros(n)], axis=1)
    area = 0.5 * n * r**2 * np.sin(2.0 * np.pi / n)
    return PayloadParams(
        name=name or f"polygon{n}",
        mass=mass,
        inertia=np.diag([jxy, jxy, jz + 0.0]).tolist(),
        attachment_points=np.round(corners, 15).tolist(),
        drag=plate_drag(area, thickness, n * side),
        # The box about the plate's corners (its centre is the centre of mass).
        half_extents=[float(np.abs(corners[:, 0]).max()), float(np.abs(corners[:, 1]).max()),
                      0.5 * thickness],
    )


def triangle_plate_payload(mass=0.023, side=0.60, thickness=0.003):
    """The paper's equilateral-triangle plate (23 g, 0.60 m side), hung from its corners."""
    return regular_polygon_payload(3, mass, side, thickness, name="triangle_plate")


def box_payload(mass, size, attachment_points, name="box"):
    """A solid box of the given size (lx, ly, lz, m) with chosen attachment points (body frame)."""
    lx, ly, lz = size
    return PayloadParams(name=name, mass=mass, inertia=_box_inertia(mass, lx, ly, lz),
                         attachment_points=[list(map(float, p)) for p in attachment_points],
                         half_extents=[0.5 * lx, 0.5 * ly, 0.5 * lz])


def point_payload(mass, inertia, attachment_points, name="payload"):
    """Any payload: mass, 3x3 inertia about the centre of mass, and attachment points."""
    return PayloadParams(name=name, mass=mass, inertia=np.asarray(inertia, float).tolist(),
                         attachment_points=[list(map(float, p)) for p in attachment_points])


def attitude_pid_for_bandwidth(inertia, natural_frequency=(25.0, 25.0, 8.0), damping=0.8,
                               integral_rate=(0.5, 0.5, 0.25), integral_limit=0.3):
    """PID gains placing each axis's closed loop (J s^2 + kd s + kp) at the given frequency.

    kp = J w^2, kd = 2 zeta w J, ki = kp * integral_rate; J is the diagonal of the inertia.
    """
    J = np.diag(np.asarray(inertia, float))
    w = np.asarray(natural_frequency, float)
    kp = J * w**2
    return AttitudePidGains(kp=kp.tolist(), ki=(kp * np.asarray(integral_rate)).tolist(),
                            kd=(2 * damping * w * J).tolist(),
                            integral_limit=[float(integral_limit)] * 3)


def plutox_quad():
    """The PlutoX nano drone (52 g with battery, 13 cm frame), as used in the paper.

    Mass: the paper and the vendor's specification (52 g). The vendor publishes
    no inertia or thrust curve, so these are estimates, to be replaced by a
    lab's own identification (hardware/ explains how):
      - inertia: the Crazyflie 2.0's identified inertia (Foerster 2015:
        1.66e-5, 1.66e-5, 2.93e-5 kg m^2 at 27 g, 92 mm motor span) scaled by
        mass and by span squared (52/27 x (130/92)^2 ~ 3.85);
      - max thrust: 0.95 N (~97 gf), from four 716 coreless motors at ~24 gf each,
        consistent with the stated 15 g maximum payload at a usable margin;
      - max moment: arm 0.046 m x the thrust of two motors for roll/pitch,
        yaw from rotor drag at about 1/5 of that;
      - max tilt: the firmware's 20 deg maximum-inclination setting;
      - rotor radius: the 13 cm frame's half diagonal (0.065 m) plus a propeller radius
        of about 0.025 m, 0.09 m (an estimate; measure a lab's own);
      - attitude PID: placed at 25 rad/s (roll, pitch) and 8 rad/s (yaw), damping
        0.8 (attitude_pid_for_bandwidth), since the firmware's own gains are in
        firmware units that no public source maps to N m/rad;
      - drag: the rotors' induced drag, linear in airspeed, from the Crazyflie's
        identified coefficients (Foerster 2015: 9.18e-7 in x, y and 10.3e-7 in z, N s/m
        per rad/s of the rotor speeds' sum, ~6700 rad/s at hover, so ~6.2e-3 and 6.9e-3
        N s/m) scaled by thrust (52/27), plus 1/2 rho Cd A of the frame (0.13 x 0.03 m
        side on, the 0.013 m^2 rotor disks from above, Cd 1). No rotational drag: the
        rotors' yaw drag is inside max_moment and the rate loop dominates the rest.
    """
    scale = (0.052 / 0.027) * (0.130 / 0.092) ** 2
    inertia = np.diag(np.array([1.66e-5, 1.66e-5, 2.93e-5]) * scale)
    return QuadParams(
        name="plutox",
        mass=0.052,
        inertia=inertia.tolist(),
        max_thrust=0.95,
        max_moment=[0.011, 0.011, 0.0022],
        max_tilt_deg=20.0,
        rotor_radius=0.09,
        attitude_pid=attitude_pid_for_bandwidth(inertia),
        drag=AirDrag(linear=[0.012, 0.012, 0.0133],
                     quadratic=[0.5 * AIR_DENSITY * CD_END * 0.13 * 0.03] * 2
                     + [0.5 * AIR_DENSITY * CD_END * 0.013]),
    )


def make_system(payload, quad=None, cable_length=0.5, gravity=9.81):
    """One identical quad and cable per attachment point of ``payload``; validated."""
    quad = quad or plutox_quad()
    n = len(payload.attachment_points)
    quads = [copy.deepcopy(quad) for _ in range(n)]
    return SystemParams(payload=payload, quads=quads,
                        cables=[CableParams(length=cable_length) for _ in range(n)],
                        gravity=gravity).validate()


def paper_rod_system():
    """The paper's experiment: two PlutoX on 0.5 m cables carrying the MDF strip."""
    return make_system(mdf_strip_payload())


def paper_triangle_system():
    """The paper's simulation: three quads on 0.5 m cables carrying the triangle plate."""
    return make_system(triangle_plate_payload())
