"""PAC/CAC gains designed on the loop that flies, not only on the paper's design model.

The design model assumes each thrust vector follows its command instantly. Real
quads tilt through their onboard attitude PID (about 25 rad/s for the PlutoX),
and design-model gains that are cheap in thrust can close a fast loop through
that lag: the follower's roll rate goes unstable near 19 rad/s for the paper's
rod. So the gains are refined on Drake's linearization of the full loop:

    z' = (A_base - B_f K_err C_f) z

where z are the reduced full-loop coordinates (full_loop.full_loop_names),
K_err holds PAC/CAC in exactly the paper's pattern acting on the online errors
(FollowerErrors), B_f is the effect of the followers' thrust-vector deviations
through ThrustToAttitude and the PIDs, and A_base is everything else (vehicles,
PIDs, leader pilot). Every piece is a Drake ``Linearize`` of the real systems.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.primitives import Linearize

from .coordinates import MinimalLayout
from .full_loop import full_loop_names, linearize_vehicles
from ..control.follower import ErrorLayout, FollowerErrors, error_gain
from ..control.leader import make_leader_pilot
from .gains import FollowerGains, structured_lqr
from ..model.hover import hover_equilibrium
from ..model.plant import PayloadQuadsPlant
from ..control.thrust_map import ThrustToAttitude


@dataclass
class LoopModel:
    """Linear full loop as a function of the PAC/CAC gains on the errors."""

    A_base: np.ndarray   # reduced full loop with PAC/CAC off
    B_f: np.ndarray      # followers' thrust-vector deviation (3(n-1)) -> z'
    C_f: np.ndarray      # z -> online errors (ErrorLayout(n).size)
    names: list
    decomposition: object  # Kalman decomposition of the vehicles (uncontrollable modes)

    def A(self, K_err):
        """Closed-loop reduced A (1/s) for PAC/CAC K_err on the errors."""
        return self.A_base - self.B_f @ K_err @ self.C_f


def gains_from_error_gain(K_err, n):
    """FollowerGains (N/rad, N s/rad) from K_err on the errors (the inverse of error_gain)."""
    E = ErrorLayout(n)
    g = FollowerGains()
    for j in range(E.num_followers):
        rows = slice(3 * j, 3 * j + 3)
        g.K_eta0.append(K_err[rows, E.e_R0].tolist())
        g.K_eta0dot.append(K_err[rows, E.e_Omega0].tolist())
        g.K_xi.append(K_err[rows, E.e_q(j)].tolist())
        g.K_xidot.append(K_err[rows, E.e_omega(j)].tolist())
    return g


def error_pattern(n):
    """Boolean mask of the K_err entries PAC/CAC may use: the payload's errors and its own."""
    E = ErrorLayout(n)
    mask = np.zeros((3 * E.num_followers, E.size), dtype=bool)
    for j in range(E.num_followers):
        rows = slice(3 * j, 3 * j + 3)
        for part in (E.payload, E.e_q(j), E.e_omega(j)):
            mask[rows, part] = True
    return mask


def _stateless_jacobian(system, inputs, input_index=0):
    """D = d output / d input ``input_index`` of a stateless system at the given inputs."""
    context = system.CreateDefaultContext()
    for k, value in enumerate(inputs):
        system.get_input_port(k).FixValue(context, value)
    lin = Linearize(system, context, input_port_index=system.get_input_port(input_index).get_index(),
                    output_port_index=system.get_output_port(0).get_index())
    return lin.D()


def loop_model(scenario, params=None):
    """Assemble LoopModel for a scenario from Drake linearizations of its systems."""
    params = params or scenario.system.build()
    n = params.n
    target = np.asarray(scenario.target, float)
    plant = PayloadQuadsPlant(params)
    x_hover = plant.layout.pack(plant.HoverState(x0=target))
    hover = hover_equilibrium(params, check_thrust_limits=False)
    vehicles = linearize_vehicles(params, target)
    A_v, B_v, T_plant = vehicles.A, vehicles.B, vehicles.T_plant
    leader = make_leader_pilot(params, scenario.leader, scenario.thrust_map)
    D_leader = _stateless_jacobian(leader, [x_hover, target], 0)
    errors = FollowerErrors(n)
    C_e = _stateless_jacobian(errors, [x_hover], 0)
    to_attitude = ThrustToAttitude(params.quads[1:], hover.thrusts[1:], mode=scenario.thrust_map)
    D_map = _stateless_jacobian(to_attitude, [hover.thrust_vectors[1:].ravel()], 0)
    A_base = A_v + B_v[:, :4] @ D_leader @ T_plant
    B_f = B_v[:, 4:] @ D_map
    C_f = C_e @ T_plant
    return LoopModel(A_base=A_base, B_f=B_f, C_f=C_f, names=full_loop_names(n),
                     decomposition=vehicles.decomposition)


def loop_weights(params, settings):
    """Q on the reduced full-loop coordinates, R on the followers' thrust deviations."""
    n = params.n
    L = MinimalLayout(n, quad_attitudes=True, pid_integrals=True)
    q = np.zeros(L.size)
    q[L.dx0] = settings.position ** -2
    q[L.eta0] = settings.payload_attitude ** -2
    q[L.s] = settings.cable_angle ** -2
    q[L.zeta] = settings.quad_attitude ** -2
    q[L.dx0_rate] = settings.velocity ** -2
    q[L.eta0_rate] = settings.angular_rate ** -2
    q[L.s_rate] = settings.angular_rate ** -2
    q[L.zeta_rate] = settings.quad_rate ** -2
    # PID integrals (rad s) weighted like a quad tilt held for 1 s.
    q[L.pid] = settings.quad_attitude ** -2
    return np.diag(q), np.identity(3 * (n - 1)) * settings.thrust ** -2


def design_on_full_loop(scenario, start_gains, params=None, settings=None, margin=0.05):
    """Refine PAC/CAC on the full loop; returns (FollowerGains, report dict)."""
    params = params or scenario.system.build()
    settings = settings or scenario.gain_design
    n = params.n
    model = loop_model(scenario, params)
    Vc = model.decomposition.Vc
    Q, R = loop_weights(params, settings)
    A = Vc.T @ model.A_base @ Vc
    B = Vc.T @ model.B_f
    C = model.C_f @ Vc
    Qc = Vc.T @ Q @ Vc
    tau = float(settings.design_delay_s)
    if tau > 0:
        # Pade(1,1) of the delay on each error e: y = 2 v - e, v' = (2/tau)(e - v).
        m, k = C.shape[0], A.shape[0]
        A = np.block([[A, np.zeros((k, m))], [(2 / tau) * C, -(2 / tau) * np.identity(m)]])
        B = np.vstack([B, np.zeros((m, B.shape[1]))])
        C = np.hstack([-C, 2 * np.identity(m)])
        Qc = np.block([[Qc, np.zeros((k, m))], [np.zeros((m, k)), np.zeros((m, m))]])
    # The design-model gains can be too stiff for the attitude loop; scaled-down copies
    # are often stable on the full loop already, which spares the shifted rounds.
    K0 = error_gain(start_gains, n)
    starts = [("design-model gains" + (f" x{f:g}" if f != 1 else ""), f * K0)
              for f in (1.0, 0.5, 0.25, 0.125)]
    K, J, J0, how, iterations, abscissa, beta = structured_lqr(
        A, B, C, Qc, R, error_pattern(n), starts, settings.decay_rate, margin,
        settings.refine_iterations, "the full loop")
    report = dict(cost=J, initial_cost=J0, initialisation=how, iterations=iterations,
                  full_loop_spectral_abscissa=abscissa, decay_rate=beta)
    return gains_from_error_gain(K, n), report

