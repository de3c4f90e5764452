"""Drake's linearization of the whole nonlinear loop at hover, in reduced coordinates.

``linearize_vehicles`` (plant + onboard PIDs, from the attitude commands) gives the modes
no ground-side feedback can move; ``linearize_closed_loop`` the full closed loop. Both use
the plant's TangentMap to reduce the redundant rotation and cable coordinates.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder, InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import Linearize

from ..model.airframe import add_plant_and_pids
from ..model.hover import hover_equilibrium
from .controllability import kalman_decomposition
from .coordinates import MinimalLayout
from .linearize import TangentMap


def hover_context(diagram, plant, target):
    """A default context of ``diagram`` with ``plant`` at hover at ``target`` (m)."""
    context = diagram.CreateDefaultContext()
    plant.SetState(plant.GetMyMutableContextFromRoot(context), plant.HoverState(x0=target))
    return context


def full_tangent(diagram, plant):
    """(T, S): the tangent map of the whole diagram state (the plant's map, identity on the
    other systems' states: reduced -> full) and its pseudo-inverse (full -> reduced)."""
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
    return MinimalLayout(n, quad_attitudes=True, pid_integrals=True).names()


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
    context = hover_context(diagram, plant, target)
    hover = hover_equilibrium(params, check_thrust_limits=False)
    commands = np.zeros((params.n, 4))
    commands[:, 3] = hover.thrusts
    diagram.get_input_port().FixValue(context, commands.ravel())
    lin = Linearize(diagram, context, input_port_index=diagram.get_input_port().get_index(),
                    output_port_index=OutputPortSelection.kNoOutput)
    T, S = full_tangent(diagram, plant)
    A, B = S @ lin.A() @ T, S @ lin.B()
    # The plant is added first, so its states lead the diagram's state vector.
    return VehiclesLinearization(
        A=A, B=B, T_plant=T[:plant.layout.size],
        decomposition=kalman_decomposition(A, B, full_loop_names(params.n),
                                           params.arrays()["rho"]))


def linearize_closed_loop(loop, target):
    """Reduced A of the full closed loop at hover (Drake AutoDiff Linearize + tangent map)."""
    context = hover_context(loop.diagram, loop.plant, target)
    lin = Linearize(loop.diagram, context, input_port_index=InputPortSelection.kNoInput,
                    output_port_index=OutputPortSelection.kNoOutput)
    T, S = full_tangent(loop.diagram, loop.plant)
    A = S @ lin.A() @ T
    invariance = float(np.max(np.abs(lin.A() @ T - T @ A)))
    return A, invariance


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
