"""Ready-made payloads and quads: the paper's rod and triangle, polygons, boxes, PlutoX.

Inertias come from Drake's ``UnitInertia`` where Drake has the shape, and from
the textbook thin-plate formulas otherwise (each says which).
"""

import numpy as np
from pydrake.multibody.tree import UnitInertia

import copy

from .params import AttitudePidGains, CableParams, PayloadParams, QuadParams, SystemParams


def _box_inertia(mass, lx, ly, lz):
    return (mass * UnitInertia.SolidBox(lx, ly, lz).CopyToFullMatrix3()).tolist()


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
    return PayloadParams(
        name=name or f"polygon{n}",
        mass=mass,
        inertia=np.diag([jxy, jxy, jz + 0.0]).tolist(),
        attachment_points=np.round(corners, 15).tolist(),
    )


def triangle_plate_payload(mass=0.023, side=0.60, thickness=0.003):
    """The paper's equilateral-triangle plate (23 g, 0.60 m side), hung from its corners."""
    return regular_polygon_payload(3, mass, side, thickness, name="triangle_plate")


def box_payload(mass, size, attachment_points, name="box"):
    """A solid box of the given size (lx, ly, lz, m) with chosen attachment points (body frame)."""
    lx, ly, lz = size
    return PayloadParams(name=name, mass=mass, inertia=_box_inertia(mass, lx, ly, lz),
                         attachment_points=[list(map(float, p)) for p in attachment_points])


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
      - attitude PID: placed at 25 rad/s (roll, pitch) and 8 rad/s (yaw), damping
        0.8 (attitude_pid_for_bandwidth), since the firmware's own gains are in
        firmware units that no public source maps to N m/rad.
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
        attitude_pid=attitude_pid_for_bandwidth(inertia),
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
