"""The loop that flies, built from a scenario, and its linear analysis at hover.

    plant (thrust-moment) --state--> leader pilot ---commands(4)------+
          ^                     \\--> follower controller --cmd(4(n-1))-+--> AttitudePid
          +----------------------------- thrust_moment ------------------------+

``analyze_scenario`` linearizes this whole nonlinear Diagram with Drake at hover,
reduces it to minimal coordinates, removes the named uncontrollable modes (found
on the vehicles alone, so no feedback can move them) and reports the rest.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder, InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import (ConstantVectorSource, Demultiplexer, Linearize,
                                        Multiplexer)

from .controllability import kalman_decomposition
from .follower import make_follower_controller, make_leader_pilot
from .gains import FollowerGains, design_follower_gains, baseline_follower_gains
from .hover import hover_equilibrium
from .linearize import TangentMap, analytic_design_model, minimal_names
from .vehicles import add_plant_and_pids


@dataclass
class ClosedLoop:
    """The built Diagram and handles on its parts."""

    diagram: object
    plant: object
    attitude_pid: object
    leader: object
    follower: object
    params: object
    gains: FollowerGains


def resolve_gains(scenario, params):
    """The scenario's saved gains, or freshly designed ones.

    Returns (gains, report): report is None for saved or baseline gains, else a
    dict with the design-model result and, when refined, the full-loop result.
    """
    if scenario.gains.num_followers:
        return scenario.gains, None
    if params.n < 2 or not scenario.pac_cac:
        zero = np.zeros((3 * max(params.n - 1, 0), 2 * (6 + 2 * params.n)))
        return FollowerGains.from_matrix(zero, params.n), None
    settings = scenario.gain_design
    if settings.method == "baseline":
        return baseline_follower_gains(params, settings), None
    if settings.method != "structured_lqr":
        raise ValueError("gain_design.method: expected 'structured_lqr' or 'baseline', got "
                         f"{settings.method!r}")
    result = design_follower_gains(params, scenario.leader, settings)
    report = dict(design_model=dict(
        cost=result.cost, initial_cost=result.initial_cost, initialisation=result.initialisation,
        iterations=result.iterations, decay_rate=result.decay_rate,
        spectral_abscissa=result.spectral_abscissa))
    gains = result.gains
    if settings.refine_on_full_loop:
        from .loop_design import design_on_full_loop
        gains, report["full_loop"] = design_on_full_loop(scenario, gains, params, settings)
    return gains, report


def connect_followers(builder, params, gains, scenario, measured_state, mux):
    """Add the FollowerController fed by ``measured_state`` (an output port) and route its
    commands to inputs 1..n-1 of ``mux``; returns the controller (None for n = 1)."""
    n = params.n
    if n < 2:
        return None
    follower = builder.AddSystem(make_follower_controller(params, gains, scenario.thrust_map,
                                                          enabled=scenario.pac_cac))
    builder.Connect(measured_state, follower.GetInputPort("measured_state"))
    split = builder.AddNamedSystem("follower_commands", Demultiplexer(4 * (n - 1), 4))
    builder.Connect(follower.GetOutputPort("commands"), split.get_input_port())
    for j in range(n - 1):
        builder.Connect(split.get_output_port(j), mux.get_input_port(j + 1))
    return follower


def build_closed_loop(scenario, params=None, gains=None):
    """The full nonlinear closed loop of a scenario (true state fed back, no sensor model)."""
    params = params or scenario.system.build()
    if gains is None:
        gains, _ = resolve_gains(scenario, params)
    builder = DiagramBuilder()
    plant, pid = add_plant_and_pids(builder, params)
    leader = builder.AddSystem(make_leader_pilot(params, scenario.leader, scenario.thrust_map))
    target = builder.AddNamedSystem("target", ConstantVectorSource(np.asarray(scenario.target,
                                                                              float)))
    mux = builder.AddNamedSystem("commands", Multiplexer([4] * params.n))
    builder.Connect(plant.GetOutputPort("state"), leader.GetInputPort("measured_state"))
    builder.Connect(target.get_output_port(), leader.GetInputPort("target"))
    builder.Connect(leader.GetOutputPort("commands"), mux.get_input_port(0))
    follower = connect_followers(builder, params, gains, scenario, plant.GetOutputPort("state"),
                                 mux)
    builder.Connect(mux.get_output_port(), pid.GetInputPort("commands"))
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    return ClosedLoop(diagram=diagram, plant=plant, attitude_pid=pid, leader=leader,
                      follower=follower, params=params, gains=gains)


def _hover_context(diagram, plant, target):
    context = diagram.CreateDefaultContext()
    plant.SetState(plant.GetMyMutableContextFromRoot(context), plant.HoverState(x0=target))
    return context


def _full_tangent(diagram, plant):
    """Tangent map of the whole diagram state: the plant's map, identity elsewhere."""
    tangent = TangentMap(plant.layout)
    offsets, start = {}, 0
    for system in diagram.GetSystems():
        size = system.num_continuous_states()
        offsets[system.get_name()] = (start, size)
        start += size
    p0, psize = offsets[plant.get_name()]
    others = start - psize
    T = np.zeros((start, tangent.nz + others))
    T[p0:p0 + psize, :tangent.nz] = tangent.T
    col = tangent.nz
    for name, (s0, size) in offsets.items():
        if name != plant.get_name():
            T[s0:s0 + size, col:col + size] = np.identity(size)
            col += size
    return T, np.linalg.pinv(T)


def full_loop_names(n):
    """Names of the reduced full-loop coordinates: minimal plant coordinates, PID integrals."""
    return minimal_names(n, quad_attitudes=True) + [
        f"pid_integral[{i}].{axis}" for i in range(n) for axis in ("roll", "pitch", "yaw")]


@dataclass
class VehiclesLinearization:
    """Plant + onboard PIDs linearized at hover from the attitude commands, reduced coords."""

    A: np.ndarray
    B: np.ndarray                # commands (4n) -> reduced state rates
    T_plant: np.ndarray          # reduced coordinates -> plant state deviation
    decomposition: object        # Kalman decomposition (the uncontrollable modes)


def linearize_vehicles(params, target=(0.0, 0.0, 1.0)):
    """Drake Linearize of plant + onboard PIDs at hover, in full-loop reduced coordinates.

    No ground-side feedback can move its uncontrollable modes, so the verification
    excludes exactly these.
    """
    builder = DiagramBuilder()
    plant, pid = add_plant_and_pids(builder, params)
    builder.ExportInput(pid.GetInputPort("commands"), "commands")
    diagram = builder.Build()
    context = _hover_context(diagram, plant, target)
    hover = hover_equilibrium(params, check_thrust_limits=False)
    commands = np.zeros((params.n, 4))
    commands[:, 3] = hover.thrusts
    diagram.get_input_port().FixValue(context, commands.ravel())
    lin = Linearize(diagram, context, input_port_index=diagram.get_input_port().get_index(),
                    output_port_index=OutputPortSelection.kNoOutput)
    T, S = _full_tangent(diagram, plant)
    A, B = S @ lin.A() @ T, S @ lin.B()
    # The plant is added first, so its states lead the diagram's state vector.
    return VehiclesLinearization(
        A=A, B=B, T_plant=T[:plant.layout.size],
        decomposition=kalman_decomposition(A, B, full_loop_names(params.n),
                                           params.arrays()["rho"]))


def linearize_closed_loop(loop, target):
    """Reduced A of the full closed loop at hover (Drake AutoDiff Linearize + tangent map)."""
    context = _hover_context(loop.diagram, loop.plant, target)
    lin = Linearize(loop.diagram, context, input_port_index=InputPortSelection.kNoInput,
                    output_port_index=OutputPortSelection.kNoOutput)
    T, S = _full_tangent(loop.diagram, loop.plant)
    A = S @ lin.A() @ T
    invariance = float(np.max(np.abs(lin.A() @ T - T @ A)))
    return A, invariance


def _pairs(eigs):
    return [[float(e.real), float(e.imag)] for e in sorted(eigs, key=lambda e: (-e.real, e.imag))]


def describe_modes(A, basis, names, threshold):
    """Eigenvalues of basis^T A basis with real part >= threshold, with their main coordinates."""
    ev, V = np.linalg.eig(basis.T @ A @ basis)
    out = []
    for j in np.argsort(-ev.real):
        if ev[j].real < threshold or ev[j].imag < -1e-12:
            continue
        w = np.abs(basis @ V[:, j]) ** 2
        w /= w.sum()
        top = [(names[k], round(float(w[k]), 3)) for k in np.argsort(-w)[:4] if w[k] > 0.05]
        out.append(dict(eigenvalue=[float(ev[j].real), float(ev[j].imag)],
                        main_coordinates=dict(top)))
    return out


def analyze_scenario(scenario, margin=0.1):
    """Everything ``qpdrake linearize`` reports, as a JSON-ready dict.

    margin (1/s): the closed loop counts as verified when every eigenvalue other
    than the named uncontrollable ones has real part below -margin.
    """
    params = scenario.system.build()
    gains, design = resolve_gains(scenario, params)
    dm = analytic_design_model(params)
    design_dec = kalman_decomposition(dm.A0, dm.B0, dm.names, params.arrays()["rho"])
    loop = build_closed_loop(scenario, params, gains)
    A, invariance = linearize_closed_loop(loop, scenario.target)
    dec = linearize_vehicles(params, scenario.target).decomposition
    names = full_loop_names(params.n)
    controllable = np.linalg.eigvals(dec.restrict(A))
    abscissa = float(np.max(controllable.real))
    slowest = controllable[np.argmax(controllable.real)]
    damping = float(-slowest.real / abs(slowest)) if abs(slowest) > 0 else None
    oscillatory = controllable[np.abs(controllable.imag) > 1e-6]
    slow_osc = oscillatory[np.argmax(oscillatory.real)] if len(oscillatory) else None
    report = dict(
        n=params.n,
        open_loop_eigenvalues=_pairs(np.linalg.eigvals(dm.A0)),
        closed_loop_eigenvalues=_pairs(np.linalg.eigvals(A)),
        closed_loop_controllable_eigenvalues=_pairs(controllable),
        spectral_abscissa=abscissa,
        slowest_mode=dict(eigenvalue=[float(slowest.real), float(slowest.imag)],
                          damping_ratio=damping),
        slowest_oscillatory_mode=None if slow_osc is None else dict(
            eigenvalue=[float(slow_osc.real), abs(float(slow_osc.imag))],
            damping_ratio=float(-slow_osc.real / abs(slow_osc))),
        margin=margin,
        verified=bool(abscissa < -margin),
        failing_modes=describe_modes(A, dec.Vc, names, -margin),
        uncontrollable_modes=[m.as_dict() for m in design_dec.modes],
        full_loop_uncontrollable_eigenvalues=_pairs(np.linalg.eigvals(dec.uncontrollable_block(A)))
        if dec.num_uncontrollable else [],
        tangent_invariance_error=invariance,
        pac_cac=scenario.pac_cac,
        gains=dict(K_eta0=gains.K_eta0, K_eta0dot=gains.K_eta0dot, K_xi=gains.K_xi,
                   K_xidot=gains.K_xidot),
        gain_source="scenario" if scenario.gains.num_followers
        else "none (PAC/CAC off)" if not scenario.pac_cac else scenario.gain_design.method,
    )
    if design is not None:
        report["design"] = design
    return report, gains
