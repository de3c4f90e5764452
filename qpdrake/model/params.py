"""Physical parameters of the payload, the quadrotors and the cables.

Plain dataclasses, so scenario files load them with
``pydrake.common.yaml.yaml_load_typed``; ``SystemParams.validate()`` checks them
and names the offending field (``quads[1].inertia``) in every error.

Units are SI throughout: kg, m, s, N, N m, kg m^2.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.yaml import yaml_load_typed


class ParameterError(ValueError):
    """A parameter is physically impossible or inconsistent; the message names the field."""


def _identity_inertia():
    return [[1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 1e-4]]


def _zeros3():
    return [0.0, 0.0, 0.0]


@dataclass
class AirDrag:
    """Air drag on one rigid body, per axis of its body frame (docs/dynamics.md, "Air drag
    and wind"): force -(linear v + quadratic |v| v) on its velocity v relative to the air,
    moment -(rotational_linear W + rotational_quadratic |W| W) on its body rate W. All zero
    (the default) is still air without drag, the model the paper designs on."""

    # Linear (viscous) translational coefficients along body x, y, z, N s/m.
    linear: list[float] = field(default_factory=_zeros3)
    # Quadratic (pressure) translational coefficients, 1/2 rho Cd A per axis, N s^2/m^2.
    quadratic: list[float] = field(default_factory=_zeros3)
    # Linear rotational coefficients about body x, y, z, N m s/rad.
    rotational_linear: list[float] = field(default_factory=_zeros3)
    # Quadratic rotational coefficients about body x, y, z, N m s^2/rad^2.
    rotational_quadratic: list[float] = field(default_factory=_zeros3)

    def vector(self):
        """The 12 coefficients in kernel order: linear, quadratic, rotational linear, quadratic."""
        return np.concatenate([np.asarray(getattr(self, f), float).reshape(3)
                               for f in DRAG_FIELDS])


# AirDrag's fields, in the order the kernel reads them.
DRAG_FIELDS = ("linear", "quadratic", "rotational_linear", "rotational_quadratic")


@dataclass
class PayloadParams:
    """The rigid payload; its body frame has its origin at the centre of mass."""

    # Human-readable label, used in logs and plots.
    name: str = "payload"
    # Mass m0, kg.
    mass: float = 0.024
    # Rotational inertia J0 about the centre of mass, body frame, kg m^2 (3x3).
    inertia: list[list[float]] = field(default_factory=_identity_inertia)
    # Cable attachment points rho_i in the body frame, m; one per cable/quad.
    attachment_points: list[list[float]] = field(default_factory=list)
    # Air drag on the payload (presets give the paper's strip and plate theirs).
    drag: AirDrag = field(default_factory=AirDrag)
    # Half the size of a box about the centre of mass, along the body axes, that holds the
    # payload's body, m (zeros: a point); the crash rules keep the drones' rotors out of it.
    half_extents: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class AttitudePidGains:
    """The onboard attitude controller's gains, per body axis (roll, pitch, yaw).

    Moments are M = kp * angle_error + ki * integral(angle_error) - kd * body_rate,
    then clamped to the quad's max_moment. The defaults are the PlutoX estimate
    (presets.plutox_quad): roll/pitch at 25 rad/s, yaw at 8 rad/s, damping 0.8.
    """

    # Proportional gain on roll, pitch, yaw angle error, N m/rad.
    kp: list[float] = field(default_factory=lambda: [0.0399, 0.0399, 0.00721])
    # Integral gain, N m/(rad s).
    ki: list[float] = field(default_factory=lambda: [0.0199, 0.0199, 0.00180])
    # Derivative gain on body rate, N m s/rad.
    kd: list[float] = field(default_factory=lambda: [0.00255, 0.00255, 0.00144])
    # Largest magnitude of each integral state, rad s (anti-windup).
    integral_limit: list[float] = field(default_factory=lambda: [0.3, 0.3, 0.3])


@dataclass
class QuadParams:
    """One quadrotor, treated as a rigid body with collective thrust and body moments."""

    # Human-readable label (a drone profile name, e.g. "plutox").
    name: str = "quad"
    # Mass m_i including battery, kg.
    mass: float = 0.052
    # Rotational inertia J_i about the centre of mass, body frame, kg m^2 (3x3).
    inertia: list[list[float]] = field(default_factory=_identity_inertia)
    # Largest collective thrust the motors can give, N, by the drone's thrust map.
    max_thrust: float = 1.0
    # The motors' thrust per newton the thrust map promises, as calibration measured it
    # (qpdrake identify; 1: the map is right). The ground asks thrust / thrust_scale of the
    # map, so the drone makes what the controllers want.
    thrust_scale: float = 1.0
    # Largest body moment magnitude about body x, y, z, N m.
    max_moment: list[float] = field(default_factory=lambda: [0.01, 0.01, 0.002])
    # Largest tilt the onboard controller accepts (firmware "max inclination"), deg.
    max_tilt_deg: float = 20.0
    # Onboard attitude PID gains.
    attitude_pid: AttitudePidGains = field(default_factory=AttitudePidGains)
    # Air drag on the quad's airframe and rotors (presets.plutox_quad gives an estimate).
    drag: AirDrag = field(default_factory=AirDrag)
    # How far the rotors reach from the centre of mass (the rotor discs' outer edge), m:
    # the crash rules keep other drones, cables and the payload outside it.
    rotor_radius: float = 0.09


@dataclass
class CableParams:
    """One massless, inextensible cable between a quad and its attachment point."""

    # Length l_i from the quad's centre of mass to the attachment point, m.
    length: float = 0.5


@dataclass
class SystemParams:
    """The whole mechanism: one payload, n quads, n cables (quad i on cable i on rho_i)."""

    payload: PayloadParams = field(default_factory=PayloadParams)
    # The quads, in the order of payload.attachment_points; quad 0 is the leader.
    quads: list[QuadParams] = field(default_factory=list)
    # The cables, in the same order.
    cables: list[CableParams] = field(default_factory=list)
    # Gravitational acceleration g (gravity is -g e3), m/s^2.
    gravity: float = 9.81

    @property
    def n(self):
        """Number of quads (= cables = attachment points)."""
        return len(self.payload.attachment_points)

    def validate(self):
        """Raise ParameterError naming the first bad field; return self when all is well."""
        _validate_system(self)
        return self

    def in_vacuum(self):
        """A copy with every body's air drag zero (energy is then conserved)."""
        import copy
        out = copy.deepcopy(self)
        for body in [out.payload, *out.quads]:
            body.drag = AirDrag()
        return out

    # Array views used by the dynamics; computed on demand so the dataclass stays plain.
    def arrays(self):
        """The parameters as numpy arrays: m0, J0, rho (n,3), m (n,), J, J_inv (n,3,3), l (n,), g."""
        a = dict(
            m0=float(self.payload.mass),
            J0=np.array(self.payload.inertia, dtype=float),
            rho=np.array(self.payload.attachment_points, dtype=float).reshape(-1, 3),
            m=np.array([q.mass for q in self.quads], dtype=float),
            J=np.array([q.inertia for q in self.quads], dtype=float).reshape(-1, 3, 3),
            l=np.array([c.length for c in self.cables], dtype=float),
            g=float(self.gravity),
            # Air drag coefficients (AirDrag.vector order): payload (12,), quads (n, 12).
            drag0=self.payload.drag.vector(),
            drag=np.array([q.drag.vector() for q in self.quads], dtype=float).reshape(-1, 12),
        )
        a["J_inv"] = np.linalg.inv(a["J"])
        return a


def load_system_params(filename=None, data=None, child_name=None):
    """Load and validate SystemParams from a YAML file or string (Drake's typed loader)."""
    params = yaml_load_typed(schema=SystemParams, filename=filename, data=data,
                             child_name=child_name)
    return params.validate()


# --- validation ------------------------------------------------------------

def _finite_number(value, where):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{where}: expected a number, got {value!r}") from None
    if not np.isfinite(x):
        raise ParameterError(f"{where}: must be finite, got {value!r}")
    return x


def _positive(value, where):
    x = _finite_number(value, where)
    if x <= 0:
        raise ParameterError(f"{where}: must be positive, got {value!r}")
    return x


def _matrix(value, shape, where):
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{where}: expected a {shape[0]}x{shape[1]} matrix of numbers, "
                             f"got {value!r}") from None
    if a.shape != shape:
        raise ParameterError(f"{where}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{where}: entries must be finite")
    return a


def validate_inertia(value, where):
    """Check a 3x3 rotational inertia: symmetric, positive definite, triangle inequality."""
    J = _matrix(value, (3, 3), where)
    scale = max(np.max(np.abs(J)), 1e-300)
    if np.max(np.abs(J - J.T)) > 1e-9 * scale:
        raise ParameterError(f"{where}: inertia must be symmetric, got {J.tolist()}")
    principal = np.linalg.eigvalsh(J)
    if principal[0] <= 0:
        raise ParameterError(f"{where}: inertia must be positive definite "
                             f"(principal moments {principal.tolist()})")
    # A real mass distribution has each principal moment <= the sum of the other two;
    # a flat plate sits on the boundary, so allow rounding there.
    a, b, c = principal
    if c > (a + b) * (1 + 1e-9):
        raise ParameterError(f"{where}: principal moments {principal.tolist()} break the "
                             "triangle inequality (largest must not exceed the sum of the others)")
    return J


def _validate_system(p):
    if not isinstance(p.payload, PayloadParams):
        raise ParameterError("payload: expected a PayloadParams")
    _positive(p.payload.mass, "payload.mass")
    validate_inertia(p.payload.inertia, "payload.inertia")
    pts = p.payload.attachment_points
    if len(pts) < 1:
        raise ParameterError("payload.attachment_points: need at least one (n >= 1)")
    rho = np.array([_matrix(r, (3,), f"payload.attachment_points[{i}]")
                    for i, r in enumerate(pts)])
    for i in range(len(rho)):
        for j in range(i):
            if np.linalg.norm(rho[i] - rho[j]) < 1e-9:
                raise ParameterError(f"payload.attachment_points[{i}]: duplicates "
                                     f"attachment_points[{j}] ({rho[i].tolist()})")
    _validate_drag(p.payload.drag, "payload.drag")
    extents = _matrix(p.payload.half_extents, (3,), "payload.half_extents")
    if np.any(extents < 0):
        raise ParameterError(f"payload.half_extents: must be >= 0 m, got {extents.tolist()}")
    n = len(pts)
    if len(p.quads) != n:
        raise ParameterError(f"quads: {len(p.quads)} given but payload.attachment_points "
                             f"has {n}; need one quad per attachment point")
    if len(p.cables) != n:
        raise ParameterError(f"cables: {len(p.cables)} given but payload.attachment_points "
                             f"has {n}; need one cable per attachment point")
    for i, q in enumerate(p.quads):
        _positive(q.mass, f"quads[{i}].mass")
        validate_inertia(q.inertia, f"quads[{i}].inertia")
        _positive(q.max_thrust, f"quads[{i}].max_thrust")
        _positive(q.thrust_scale, f"quads[{i}].thrust_scale")
        mm = _matrix(q.max_moment, (3,), f"quads[{i}].max_moment")
        if np.any(mm <= 0):
            raise ParameterError(f"quads[{i}].max_moment: must be positive, got {mm.tolist()}")
        _positive(q.rotor_radius, f"quads[{i}].rotor_radius")
        tilt = _positive(q.max_tilt_deg, f"quads[{i}].max_tilt_deg")
        if tilt >= 90:
            raise ParameterError(f"quads[{i}].max_tilt_deg: must be below 90, got {tilt}")
        for gain in ("kp", "ki", "kd", "integral_limit"):
            where = f"quads[{i}].attitude_pid.{gain}"
            value = _matrix(getattr(q.attitude_pid, gain), (3,), where)
            if np.any(value < 0) or (gain in ("kp", "integral_limit") and np.any(value == 0)):
                raise ParameterError(f"{where}: must be positive, got {value.tolist()}")
    for i, q in enumerate(p.quads):
        _validate_drag(q.drag, f"quads[{i}].drag")
    for i, c in enumerate(p.cables):
        _positive(c.length, f"cables[{i}].length")
    g = _finite_number(p.gravity, "gravity")
    if g < 0:
        raise ParameterError(f"gravity: must be >= 0 (gravity acts along -e3), got {g}")


def _validate_drag(drag, where):
    if not isinstance(drag, AirDrag):
        raise ParameterError(f"{where}: expected an AirDrag")
    for name in DRAG_FIELDS:
        value = _matrix(getattr(drag, name), (3,), f"{where}.{name}")
        if np.any(value < 0):
            raise ParameterError(f"{where}.{name}: must be >= 0 (drag dissipates), got "
                                 f"{value.tolist()}")
