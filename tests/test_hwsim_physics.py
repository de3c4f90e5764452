"""hwsim's physics (hwsim/physics.py) flies the scenario's true world, not the model."""

import numpy as np

from qpdrake.hwsim.physics import HwsimPhysics
from qpdrake.model.hover import hover_equilibrium
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario


class _Steady:
    """A firmware that is armed and asks its PID for one command throughout."""

    armed = True

    def __init__(self, command):
        self.command = command

    def ready(self):
        return True

    def output(self, now, flight_t):
        return self.command

    def event(self, flight_t, what):
        pass


def _sink_at_designed_hover(text, seconds=1.0):
    """(payload height change over ``seconds`` (m), true payload mass (kg), true total mass
    (kg), gravity (m/s^2)) of a hand launch held at the designed world's hover thrusts."""
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", text)
    params = scenario.system.build()
    physics = HwsimPhysics(scenario, params)
    thrusts = hover_equilibrium(params).thrusts
    firmware = [_Steady(np.array([0.0, 0.0, 0.0, f])) for f in thrusts]
    z0 = physics.state().x0[2]
    for k in range(int(round(seconds / 0.01)) + 1):
        physics.step(0.01 * k, True, firmware)
    true = scenario.truth.apply(params).arrays()
    return (physics.state().x0[2] - z0, float(true["m0"]), float(true["m0"] + true["m"].sum()),
            float(true["g"]))


def test_hwsim_flies_the_true_payload_mass():
    """At the designed hover thrusts the nominal world holds its height; with the payload
    20 % heavier in the truth it sinks as the extra weight accelerates the whole mechanism
    (the surplus weight over the whole mass, within 10 %: air drag takes some of it)."""
    seconds = 1.0
    dz = _sink_at_designed_hover("{}", seconds)[0]
    assert abs(dz) < 2e-3, dz
    heavy, m0_true, total, g = _sink_at_designed_hover("{truth: {payload_mass_scale: 1.2}}",
                                                       seconds)
    m0 = m0_true / 1.2
    expected = -0.5 * (m0_true - m0) * g / total * seconds ** 2
    assert heavy < -0.05 and abs(heavy - expected) < 0.1 * abs(expected), (heavy, expected)
