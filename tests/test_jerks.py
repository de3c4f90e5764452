"""Cables that reach their length at the same instant jerk taut in one impact.

The symmetric lift-off of the paper's triangle has every cable arrive at its length at
once. Solved one cable after another, the first jerk takes what the others should share:
the result depended on how the quads were numbered, and the mode switch that followed took
a separating cable taut by dropping its separation rate, with no impulse, so momentum was
lost. Here the impact is checked against physics computed from the bodies (tests/
test_hybrid.py's ``bodies``): linear momentum and angular momentum about any point kept to
rounding, no energy gained, the same velocities whatever the numbering, and both engines
agreeing when they fly into it.
"""

import dataclasses

import numpy as np
import pytest

from helpers import without_drag
from test_hybrid import bodies, kinetic
from qpdrake.model import kernel, switches
from qpdrake.model.presets import paper_triangle_system
from qpdrake.model.state import PlantState, StateLayout

K_STAB = 10.0
NO_FLOOR = np.zeros(kernel.ENV_SIZE)
# Quads rising at different speeds (m/s) when their cables reach their length together.
RISE = np.array([0.9, 0.5, 0.7])


def _triangle(order=(0, 1, 2)):
    """The paper's triangle in a vacuum, its quads (and their cables, attachments) in
    ``order``."""
    params = without_drag(paper_triangle_system())
    order = list(order)
    return dataclasses.replace(params, quads=[params.quads[i] for i in order],
                               cables=[params.cables[i] for i in order],
                               payload=dataclasses.replace(
                                   params.payload, attachment_points=[
                                       params.payload.attachment_points[i] for i in order]))


def _at_length(params, order=(0, 1, 2)):
    """A state of the triangle lifting off: the payload at rest, level, every cable slack
    exactly at its length (the quads straight above their attachments), each quad rising
    at RISE[i] and drifting sideways a little: (x, layout, taut)."""
    n = params.n
    layout = StateLayout(n, quad_attitudes=True)
    p = params.arrays()
    tilt = np.array([[0.05, 0.0, -1.0], [0.0, -0.04, -1.0], [-0.03, 0.02, -1.0]])[list(order)]
    q = tilt / np.linalg.norm(tilt, axis=1)[:, None]         # unit: exactly at length
    rise = np.column_stack([0.02 * np.arange(1, n + 1)[list(order)], -0.01 * np.ones(n),
                            RISE[list(order)]])
    # Slack slots: r_i = (attachment - quad) / l (here q, a unit vector: at length) and
    # r_i' = (attachment' - quad') / l (the payload at rest).
    st = PlantState(x0=np.array([0.3, -0.2, 0.02]), R0=np.eye(3), v0=np.zeros(3),
                    Omega0=np.zeros(3), q=q, omega=-rise / p["l"][:, None],
                    R=np.array([np.eye(3)] * n), Omega=np.zeros((n, 3)))
    return layout.pack(st, taut=np.zeros(n)), layout, np.zeros(n)


def _momenta(p, layout, x, taut, about):
    """Linear momentum (kg m/s) and angular momentum (kg m^2/s) about the point ``about``."""
    pos, vel, R0, W0 = bodies(p, layout, x, taut > 0.5)
    m = np.concatenate([[p["m0"]], p["m"]])
    linear = (m[:, None] * vel).sum(axis=0)
    angular = (m[:, None] * np.cross(pos - about, vel)).sum(axis=0) + R0 @ (p["J0"] @ W0)
    return linear, angular


def _jerk(params, x, taut):
    """switches.switch with cable 0's witness fired (an engine finds the first one; the
    others are at their length within its isolation), under hover thrust: (x, taut, jerks)
    after."""
    n = params.n
    p = params.arrays()
    x, taut, jerks = x.copy(), taut.copy(), np.zeros(switches.JERK_FIELDS * n)
    u = np.zeros(4 * n)
    u[0::4] = p["m"] * p["g"]
    layout = StateLayout(n, quad_attitudes=True)
    switches.compiled()["switch"](x, u, taut, NO_FLOOR, kernel.pack_params(p), n, True,
                                  K_STAB, np.arange(n) == 0, 0.0, jerks,
                                  np.empty(layout.size), np.empty(n),
                                  np.empty(kernel.work_size(n)))
    return x, taut, jerks


def test_three_cables_at_length_jerk_as_one_impact():
    params = _triangle()
    p = params.arrays()
    x, layout, taut = _at_length(params)
    ke0 = kinetic(p, layout, x, taut > 0.5)
    before = [_momenta(p, layout, x, taut, about) for about in
              (np.zeros(3), np.array([1.5, -2.0, 0.7]))]
    after_x, after_taut, jerks = _jerk(params, x, taut)
    assert np.all(after_taut == 1.0)                         # all three taut now
    assert np.all(jerks[0::switches.JERK_FIELDS] == 1.0)     # each jerked once
    assert np.all(jerks[1::switches.JERK_FIELDS] > 1e-3)     # each pulled, N s
    for about, (lin0, ang0) in zip((np.zeros(3), np.array([1.5, -2.0, 0.7])), before):
        lin1, ang1 = _momenta(p, layout, after_x, after_taut, about)
        scale = np.linalg.norm(lin0)
        assert np.linalg.norm(lin1 - lin0) < 1e-12 * scale, (lin0, lin1)
        assert np.linalg.norm(ang1 - ang0) < 1e-12 * max(np.linalg.norm(ang0), scale), \
            (ang0, ang1)
    assert kinetic(p, layout, after_x, after_taut > 0.5) < ke0      # inelastic: lost
    # Afterwards no cable's ends separate.
    pos, vel, R0, W0 = bodies(p, layout, after_x, after_taut > 0.5)
    for i in range(params.n):
        e = (pos[0] + R0 @ p["rho"][i] - pos[1 + i])
        e /= np.linalg.norm(e)
        v_attach = vel[0] + R0 @ np.cross(W0, p["rho"][i])
        assert abs(e @ (v_attach - vel[1 + i])) < 1e-12


@pytest.mark.parametrize("order", [(1, 2, 0), (2, 0, 1), (2, 1, 0)])
def test_the_impact_does_not_depend_on_the_numbering(order):
    """The same mechanism and state with the quads numbered otherwise (so another cable's
    witness is the one that fired): the same velocities of every body to 1e-12 (one
    impact, whose complementarity problem has one solution)."""
    params = _triangle()
    x, layout, taut = _at_length(params)
    want = bodies(params.arrays(), layout, _jerk(params, x, taut)[0], np.ones(3, bool))[1]
    renumbered = _triangle(order)
    y, _, t = _at_length(renumbered, order)
    got = bodies(renumbered.arrays(), layout, _jerk(renumbered, y, t)[0], np.ones(3, bool))[1]
    np.testing.assert_allclose(got[1:], want[1:][list(order)], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-12)


def test_taking_a_separating_cable_taut_without_an_impulse_loses_momentum():
    """Why switches.settle may not take a separating cable taut: the old rule did it by
    dropping its separation rate (omega = e x r', no impulse). After cable 0's own jerk,
    doing so to cables 1 and 2 (as the old one-cable-at-a-time switch then did) loses
    several per cent of the vertical momentum; the one impact keeps it to rounding."""
    params = _triangle()
    p, n = params.arrays(), params.n
    x, layout, taut = _at_length(params)
    lin0 = _momenta(p, layout, x, taut, np.zeros(3))[0]
    y, t = x.copy(), taut.copy()
    switches.compiled()["retension"](y, t, kernel.pack_params(p), n, True, np.arange(n) == 0,
                                     switches.SWEEPS, np.zeros(n))
    iom = layout["omega"].start
    for j in (1, 2):                                 # the old settle's "take" branch
        r, rdot = y[3 + 3 * j:6 + 3 * j].copy(), y[iom + 3 * j:iom + 3 * j + 3].copy()
        e = r / np.linalg.norm(r)
        y[3 + 3 * j:6 + 3 * j], y[iom + 3 * j:iom + 3 * j + 3] = e, np.cross(e, rdot)
        t[j] = 1.0
    lost = _momenta(p, layout, y, t, np.zeros(3))[0]
    print(f"vertical momentum {lin0[2]:.6f} -> {lost[2]:.6f} kg m/s the old way")
    assert abs(lost[2] - lin0[2]) > 0.02 * abs(lin0[2])
    kept = _momenta(p, layout, *_jerk(params, x, taut)[:2], np.zeros(3))[0]
    assert abs(kept[2] - lin0[2]) < 1e-12 * abs(lin0[2])


def test_both_engines_fly_into_the_impact_alike():
    """Motors off, in a vacuum: a free fall, in which the cables' relative motion is exactly
    linear, set up so the three slack cables reach their length at the same instant (2 ms
    in) with the quads rising at different speeds. The compiled stepper (bisected switches,
    RK4) and Drake's integrator with witness functions (RK3, accuracy 1e-12) fly into it
    and come out with the same state, to 1e-9; each cable jerks once, at that instant."""
    from pydrake.systems.analysis import Simulator
    from qpdrake.model import pid_kernel, stepper
    from qpdrake.model.plant import PayloadQuadsPlant
    params = _triangle()
    p, n = params.arrays(), params.n
    at, layout, _ = _at_length(params)
    arrive = 0.002
    x0 = at.copy()
    q, iom = layout["q"], layout["omega"].start
    # r_i(t) = r_i(0) + r_i' t: back from the instant of arrival.
    x0[q] = at[q] - arrive * at[iom:iom + 3 * n]
    duration = 0.005
    # Compiled: motors off, RK4 steps of at most 0.5 ms.
    x, taut, jerks = x0.copy(), np.zeros(n), np.zeros(switches.JERK_FIELDS * n)
    stepper.compiled_step()(x, np.zeros(3 * n), np.zeros(4 * n), np.zeros(4 * n), 0.0,
                            duration, 5e-4, np.zeros(n), taut, NO_FLOOR,
                            kernel.pack_params(p), pid_kernel.pack_pid_params(params.quads), n,
                            K_STAB, True, np.zeros(n), jerks, 0.0, np.empty(n))
    # Drake: the plant with zero thrusts and moments.
    plant = PayloadQuadsPlant(params, hybrid=True)
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    context.SetAccuracy(1e-12)
    simulator.get_mutable_integrator().set_target_accuracy(1e-12)
    plant.SetState(context, layout.unpack(x0, np.zeros(n)), taut=np.zeros(n))
    plant.get_input_port().FixValue(context, np.zeros(4 * n))
    simulator.AdvanceTo(duration)
    want = context.get_continuous_state_vector().CopyToVector()
    want_jerks = plant.GetOutputPort("cable_jerks").Eval(context)
    np.testing.assert_array_equal(taut, plant.taut(context))
    assert np.all(taut == 1.0)
    f = switches.JERK_FIELDS
    np.testing.assert_array_equal(jerks[0::f], np.ones(n))
    np.testing.assert_array_equal(want_jerks[0::f], np.ones(n))
    np.testing.assert_allclose(jerks[2::f], arrive, atol=1e-9)          # when, s
    np.testing.assert_allclose(want_jerks[2::f], arrive, atol=1e-9)
    np.testing.assert_allclose(jerks[1::f], want_jerks[1::f], rtol=1e-9)  # impulses
    np.testing.assert_allclose(x, want, rtol=0, atol=1e-9)
