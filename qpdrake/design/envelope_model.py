"""What the predictive envelope (control/envelope.py) knows of the flight: the closed loop
linearized at hover from the leader's command, and its answer predicted over a horizon.

The loop is the flying one (plant with quad attitudes, onboard PIDs, the followers' PAC +
CAC on the true state), linearized by Drake at hover with the leader's command as input,
reduced by the plant's tangent map and sampled at the command period with a zero-order
hold. Its input is the leader's tilt about the world axes (roll and pitch at zero yaw) and
its thrust: the mechanism does not care where the leader's nose points, so the envelope
turns the pilot's roll and pitch (in the commanded yaw's frame) into world tilts and back.

Prediction, for the envelope's one question: "if this frame's command were sent and the
leader then braked, would every limit hold?" The braking law leans the leader against its
own velocity and takes thrust off against its own climb, and the followers' PAC + CAC
bring the rest of the mechanism along:

    tilt_w = (k / g) [v_y, -v_x],   thrust = hover - k_z (hover / g) v_z      (k = brake_rate)

(Against the centre of mass's velocity instead, which the cables' swing is part of, the
loop braking the triangle rang at 0.05 1/s with k = 1 and went unstable at k = 2; against
the leader's own it decays at the design's 0.26 1/s for every k tried, 0.5 to 3, and from
1.2 m/s the centre of mass is down to 5 % in 2.9 s (rod) and 3.4 s (triangle) at k = 1.)

With z the reduced state and d the first command's deviation from the braking command,
the outputs after k frames are y_k = P_k z + Q_k d + y_hover, P_k = C Phi_b^k and
Q_k = C Phi_b^(k-1) Gamma (Phi_b: the loop braking). They are kept at every frame for the
first 20 (0.2 s, where a lean slammed in shows first) and every tenth after, to the
horizon (envelope.horizon_s).

Outputs (output_slices): the centre of mass's velocity (3, m/s), the payload's position
(3, m), each attachment point's height (n, m), each quad's position (3n, m) and the
payload's angular velocity (3, rad/s, its body axes). The last is there because the model
is linear: the payload turning about two axes at once (a rod spun and tilted, 0.75 and
0.89 rad/s, from a pilot's full stick) couples its motions by products of the rates the
model has not got, and the model then under-predicted the climb by half in 0.2 s.
"""

import math

import numpy as np
import scipy.linalg
from pydrake.systems.framework import DiagramBuilder, OutputPortSelection
from pydrake.systems.primitives import Linearize, Multiplexer

from ..common.keys import canonical_key
from ..control.envelope import EnvelopeModel
from ..control.loop import connect_followers
from ..model import dynamics
from ..model.airframe import add_plant_and_pids
from ..model.hover import hover_equilibrium
from .full_loop import full_tangent, hover_context

# The leader command's entries the model is driven by: roll, pitch (world tilt at yaw 0)
# and thrust; its yaw is held.
INPUTS = (0, 1, 3)
# Frames predicted one by one from the start, then every fifth.
DENSE_FRAMES, SPARSE_EVERY = 20, 10
# The braking law's vertical gain, 1/s (the climb's decay rate under braking).
K_Z = 2.0
# A payload axis the command turns less than this fraction of the axis it turns most is not
# rate-limited (the rod's long axis: exactly 0; the triangle's weakest: 6 %).
RATE_AUTHORITY = 1e-3


def outputs(params, layout, x):
    """The model's outputs of a full plant state x (module docstring)."""
    p = params.arrays()
    st = layout.unpack(x)
    v = dynamics.com_velocity(p, st)
    attach_z = (st.x0 + p["rho"] @ st.R0.T)[:, 2]
    return np.concatenate([v, st.x0, attach_z, dynamics.quad_positions(p, st).ravel(),
                           st.Omega0])


def output_slices(n):
    """(velocity, payload position, attachment heights, quad positions, payload angular
    velocity) slices of outputs."""
    return (slice(0, 3), slice(3, 6), slice(6, 6 + n), slice(6 + n, 6 + 4 * n),
            slice(6 + 4 * n, 9 + 4 * n))


def frames(horizon_frames):
    """The predicted frame numbers k (1-based): every one to DENSE_FRAMES, then sparser."""
    dense = list(range(1, min(DENSE_FRAMES, horizon_frames) + 1))
    return np.array(dense + list(range(DENSE_FRAMES + SPARSE_EVERY, horizon_frames + 1,
                                       SPARSE_EVERY)), dtype=int)


def _linearize(params, gains, target, thrust_map, pac_cac):
    """(A, B (3 leader inputs), T_plant, S_plant, x_hover, hover thrust of the leader) of the
    closed loop from the leader's command, reduced (full_loop.full_tangent)."""
    n = params.n
    builder = DiagramBuilder()
    plant, pid = add_plant_and_pids(builder, params)
    mux = builder.AddNamedSystem("commands", Multiplexer([4] * n))
    builder.ExportInput(mux.get_input_port(0), "leader_commands")
    connect_followers(builder, params, gains, plant.GetOutputPort("state"), mux, thrust_map,
                      pac_cac)
    builder.Connect(mux.get_output_port(), pid.GetInputPort("commands"))
    diagram = builder.Build()
    context = hover_context(diagram, plant, target)
    hover = float(hover_equilibrium(params, check_thrust_limits=False).thrusts[0])
    diagram.get_input_port().FixValue(context, [0.0, 0.0, 0.0, hover])
    x_hover = plant.GetMyContextFromRoot(context).get_continuous_state_vector().CopyToVector()
    lin = Linearize(diagram, context, input_port_index=diagram.get_input_port().get_index(),
                    output_port_index=OutputPortSelection.kNoOutput)
    T, S = full_tangent(diagram, plant)
    size = plant.layout.size            # the plant's states lead the diagram's
    return (S @ lin.A() @ T, (S @ lin.B())[:, list(INPUTS)], T[:size], S[:, :size], x_hover,
            hover, plant.layout)


def envelope_model(params, gains, settings, period, target, thrust_map="small_angle",
                   pac_cac=True):
    """The EnvelopeModel (control/envelope.py) of a mechanism flown with ``gains``, for
    EnvelopeSettings ``settings`` and a command period ``period`` (s), at hover at
    ``target`` (m). Raises ValueError if the loop does not brake (it always should)."""
    key = canonical_key(dict(params=params, gains=gains, brake_rate=settings.brake_rate,
                             horizon_s=settings.horizon_s, period=float(period),
                             target=list(map(float, target)), thrust_map=thrust_map,
                             pac_cac=pac_cac))
    if key not in _MODELS:
        _MODELS[key] = _model(params, gains, settings.brake_rate, settings.horizon_s,
                              float(period), target, thrust_map, pac_cac)
        while len(_MODELS) > 16:
            _MODELS.pop(next(iter(_MODELS)))
    return _MODELS[key]


# Models made in this process, keyed on everything they depend on as canonical JSON
# (common.keys), the newest 16 kept: a sweep flies many worlds on one design, and each model
# takes ~0.1 s to make.
_MODELS = {}


def _model(params, gains, brake_rate, horizon_s, period, target, thrust_map, pac_cac):
    A, B, T, S, x_hover, hover, layout = _linearize(params, gains, target, thrust_map, pac_cac)
    nz, nu = A.shape[0], B.shape[1]
    # Zero-order hold over one frame: Phi = e^(A dt), Gamma = int_0^dt e^(A s) ds B.
    block = np.zeros((nz + nu, nz + nu))
    block[:nz, :nz], block[:nz, nz:] = A, B
    step = scipy.linalg.expm(block * period)
    Phi, Gamma = step[:nz, :nz], step[:nz, nz:]
    # Outputs: central differences along the tangent directions (the outputs are smooth;
    # quaternions and cable vectors are normalised by the unpack, to second order).
    y_hover = outputs(params, layout, x_hover)
    C = np.empty((len(y_hover), nz))
    eps = 1e-6
    for j in range(nz):
        C[:, j] = (outputs(params, layout, x_hover + eps * T[:, j])
                   - outputs(params, layout, x_hover - eps * T[:, j])) / (2 * eps)
    g = params.gravity
    quads = output_slices(params.n)[3]
    leader_velocity = (C[quads] @ A)[:3]             # d/dt of quad 0's position
    brake = np.array([[0.0, brake_rate / g, 0.0],
                      [-brake_rate / g, 0.0, 0.0],
                      [0.0, 0.0, -K_Z * hover / g]]) @ leader_velocity
    Phi_b = Phi + Gamma @ brake
    # Positions, the leader's heading and a rod's spin angle stay where braking leaves them
    # (eigenvalues 1); everything else must decay.
    radius = float(np.max(np.abs(np.linalg.eigvals(Phi_b))))
    if not radius < 1.0 + 1e-9:
        raise ValueError(f"envelope: the loop braking by envelope.brake_rate {brake_rate:g} "
                         f"1/s is not stable (spectral radius {radius:.9f} per frame)")
    ks = frames(max(1, int(math.ceil(horizon_s / period - 1e-9))))
    P, Q = np.empty((len(ks), len(y_hover), nz)), np.empty((len(ks), len(y_hover), nu))
    power, k, row = np.identity(nz), 0, 0        # power = Phi_b^k
    for want in ks:
        while k < want - 1:
            power, k = Phi_b @ power, k + 1
        Q[row] = C @ power @ Gamma                 # C Phi_b^(k-1) Gamma, k = want
        power, k = Phi_b @ power, k + 1
        P[row] = C @ power
        row += 1
    n = params.n
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)], dtype=int).reshape(-1, 2)
    xq = y_hover[quads].reshape(n, 3)
    apart = np.array([(xq[i] - xq[j]) / np.linalg.norm(xq[i] - xq[j]) for i, j in pairs])
    reach = np.array([params.quads[i].rotor_radius + params.quads[j].rotor_radius
                      for i, j in pairs])
    # The payload's axes the command turns at all (a rod's own long axis it does not).
    rates = np.abs(Q[:, output_slices(n)[4], :]).max(axis=(0, 2))
    rate_axes = (rates > RATE_AUTHORITY * rates.max()).astype(float)
    return EnvelopeModel(period=period, frames=ks, x_hover=x_hover, S=S, C=C, P=P, Q=Q,
                         y_hover=y_hover, brake=brake, hover_thrust=hover, n=n,
                         braking_radius=radius, pairs=pairs, apart=apart.reshape(-1, 3),
                         reach=reach, rate_axes=rate_axes)
