"""The ground-side safety layer (link/safety.py), on a hand-driven clock."""

import math

import numpy as np
import pytest

from qpdrake.link.safety import Mode, SafetySupervisor
from qpdrake.link.settings import HardwareSettings

HOVER = np.array([0.62, 0.64])
MAX = np.array([0.95, 0.95])


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _flying(**overrides):
    clock = Clock()
    sup = SafetySupervisor(HardwareSettings(**overrides), HOVER, MAX, [20.0, 20.0], clock)
    assert sup.request_arm() and sup.confirm_arm()
    sup.drone_reports(0, True)
    sup.drone_reports(1, True)
    assert sup.modes == [Mode.FLYING, Mode.FLYING]
    return sup, clock


def test_arming_needs_both_steps_in_time():
    clock = Clock()
    sup = SafetySupervisor(HardwareSettings(), HOVER, MAX, [20.0, 20.0], clock)
    assert not sup.confirm_arm()                       # no step 1
    assert sup.shape(0, [0, 0, 0, 0.6], 0.0, True) is None   # nothing armed, nothing sent
    assert sup.request_arm()
    clock.t += 10.5                                    # window is 10 s
    assert not sup.confirm_arm()
    assert sup.modes == [Mode.DISARMED] * 2
    assert sup.request_arm()
    clock.t += 1.0
    assert sup.confirm_arm() and sup.modes == [Mode.ARMING] * 2
    assert [e.action for e in sup.events].count("arm refused") == 2
    # The readout says the flight has not started rather than 'flight nan s'; once it has,
    # the flight time.
    assert sup.events[0].line().startswith("[   0.000 s | before take-off] all drones: arm ")
    sup.flight_time = 2.5
    sup.record(0, "drone says", "hello")
    assert sup.events[-1].line() == "[  11.500 s | flight   2.500 s] drone 0: drone says (hello)"


def test_pose_watchdog_threshold_and_reason():
    sup, clock = _flying()
    names = ["payload", "quad 0", "quad 1"]
    sup.watchdog([0.05, 0.099, 0.02], [0.01, 0.01], names)
    assert sup.modes == [Mode.FLYING] * 2
    sup.watchdog([0.05, 0.101, 0.02], [0.01, 0.01], names)
    assert sup.modes == [Mode.DESCENDING] * 2          # every drone: they share the payload
    assert "pose of quad 0 is 101 ms old" in sup.events[-1].reason


def test_link_watchdog_threshold():
    sup, _ = _flying()
    sup.watchdog([0.0] * 3, [0.01, 0.299], ["p", "a", "b"])
    assert sup.modes == [Mode.FLYING] * 2
    sup.watchdog([0.0] * 3, [0.01, 0.301], ["p", "a", "b"])
    assert sup.modes == [Mode.DESCENDING] * 2
    assert "drone 1 silent for 301 ms" in sup.events[-1].reason


def test_descent_thrust_follows_the_sink_rate_and_is_level():
    sup, clock = _flying()
    sup.start_descent("test")
    falling = sup.shape(0, [0.1, 0.1, 0.4, 0.7], -1.0, True)   # sinking too fast
    rising = sup.shape(0, [0.1, 0.1, 0.4, 0.7], +0.2, True)    # going up
    on_target = sup.shape(0, [0.1, 0.1, 0.4, 0.7], -0.3, True)
    blind = sup.shape(0, [0.1, 0.1, 0.4, 0.7], math.nan, False)
    assert falling[:2] == (0.0, 0.0) and blind[:2] == (0.0, 0.0)
    assert falling[3] > on_target[3] > rising[3]
    assert on_target[3] == pytest.approx(HOVER[0] / MAX[0])
    assert blind[3] == pytest.approx(HOVER[0] * (1 - 0.03) / MAX[0])
    # Touchdown disarms, and a disarmed drone gets no setpoint.
    sup.check_descent(payload_height=0.2, poses_fresh=True)
    assert sup.modes == [Mode.DESCENDING] * 2
    sup.check_descent(payload_height=0.04, poses_fresh=True)
    assert sup.modes == [Mode.LANDED] * 2 and sup.all_down()
    assert sup.shape(0, [0, 0, 0, 0.6], 0.0, True) is None


WEIGHT = np.array([0.48, 0.49])      # each drone's own weight, N (below its hover thrust)


def test_descent_ends_with_each_drone_on_the_floor():
    """Stage 1 on each drone's own sink rate and the hover share; once the payload rests,
    stage 2 on each drone's own sink rate and weight; each disarmed at its own touchdown."""
    clock = Clock()
    sup = SafetySupervisor(HardwareSettings(), HOVER, MAX, [20.0, 20.0], clock, weight=WEIGHT)
    assert sup.request_arm() and sup.confirm_arm()
    sup.drone_reports(0, True)
    sup.drone_reports(1, True)
    sup.start_descent("test")
    cmd = [0.1, 0.1, 0.4, 0.7]
    # stage 1: the payload on target (-0.3 m/s) gives hover share whatever the drone's own
    # rate; its height above the payload is held where the first fresh poses found it:
    # higher than that, less thrust; climbing away from it, less again
    assert sup.shape(0, cmd, -0.3, True, own_rate=0.0)[3] == pytest.approx(HOVER[0] / MAX[0])
    assert sup.shape(0, cmd, -0.3, True, 0.0, 0.5, 0.0)[3] == pytest.approx(HOVER[0] / MAX[0])
    higher = sup.shape(0, cmd, -0.3, True, 0.0, 0.52, 0.0)[3]
    climbing = sup.shape(0, cmd, -0.3, True, 0.0, 0.52, 0.1)[3]
    assert climbing < higher < HOVER[0] / MAX[0]
    w = 2 * math.pi * HardwareSettings().formation_frequency_hz
    assert higher == pytest.approx(HOVER[0] * (1 - w * w * 0.02 / 9.81) / MAX[0])
    assert sup.shape(1, cmd, -0.3, True, 0.0, 0.5, 0.0)[3] == pytest.approx(HOVER[1] / MAX[1])
    sup.check_descent(0.2, True, [0.7, 0.7])
    assert not sup.payload_down and sup.modes == [Mode.DESCENDING] * 2
    sup.check_descent(0.04, True, [0.55, 0.56])          # the payload rests
    assert sup.payload_down and sup.modes == [Mode.DESCENDING] * 2
    assert sup.events[-1].action == "descend on own weight"
    # stage 2: the drone's own weight on its own sink rate; the payload's no longer counts
    on_target = sup.shape(0, cmd, 0.0, True, own_rate=-0.3)
    hovering = sup.shape(0, cmd, 0.0, True, own_rate=0.0)
    assert on_target[:2] == (0.0, 0.0)
    assert on_target[3] == pytest.approx(WEIGHT[0] / MAX[0])
    assert hovering[3] < on_target[3]                   # not sinking yet: less thrust
    sup.check_descent(0.04, True, [0.015, 0.3])           # drone 0 down, drone 1 not
    assert sup.modes == [Mode.LANDED, Mode.DESCENDING]
    assert sup.shape(0, cmd, 0.0, True, own_rate=0.0) is None
    assert "touched down (z = 0.015 m)" in sup.events[-1].reason
    sup.check_descent(0.04, True, [0.01, 0.019])
    assert sup.all_down()


def test_blind_descent_comes_down_on_the_drones_weight_after_half_the_limit():
    clock = Clock()
    sup = SafetySupervisor(HardwareSettings(max_descent_s=6.0), HOVER, MAX, [20.0, 20.0], clock,
                           weight=WEIGHT)
    assert sup.request_arm() and sup.confirm_arm()
    sup.drone_reports(0, True)
    sup.drone_reports(1, True)
    sup.start_descent("test")
    cmd = [0.0, 0.0, 0.0, 0.7]
    early = sup.shape(1, cmd, math.nan, False)
    clock.t += 3.1
    late = sup.shape(1, cmd, math.nan, False)
    assert early[3] == pytest.approx(HOVER[1] * 0.97 / MAX[1])
    assert late[3] == pytest.approx(WEIGHT[1] * 0.97 / MAX[1])


def test_descent_time_limit_without_poses():
    sup, clock = _flying(max_descent_s=3.0)
    sup.start_descent("test")
    clock.t += 2.9
    sup.check_descent(math.inf, poses_fresh=False)
    assert not sup.all_down()
    clock.t += 0.2
    sup.check_descent(math.inf, poses_fresh=False)
    assert sup.all_down() and "time limit" in sup.events[-1].reason


def test_emergency_stop_is_latched():
    sup, _ = _flying()
    sup.emergency_stop("test")
    assert sup.modes == [Mode.STOPPED] * 2 and sup.estop
    assert sup.shape(1, [0, 0, 0, 0.6], 0.0, True) is None
    sup.start_descent("later")               # nothing un-stops it
    assert not sup.request_arm() and not sup.confirm_arm()
    assert sup.modes == [Mode.STOPPED] * 2


@pytest.mark.parametrize("roll,pitch", [(0.5, 0.0), (0.0, -0.9), (0.25, 0.25), (-3.0, 2.0)])
def test_tilt_clamp(roll, pitch):
    sup, _ = _flying(max_tilt_deg=15.0)
    r, p = sup.clamp_tilt(roll, pitch)
    tilt = math.degrees(math.acos(math.cos(r) * math.cos(p)))
    assert tilt <= 15.0 + 1e-9
    assert np.sign(r) == np.sign(roll) and np.sign(p) == np.sign(pitch)
    small = sup.clamp_tilt(0.1, -0.05)
    assert small == (0.1, -0.05)             # inside the limit: untouched


def test_thrust_clamp_and_firmware_tilt_is_the_tighter():
    sup, _ = _flying(max_thrust_fraction=0.8, max_tilt_deg=30.0)
    assert sup.max_tilt == pytest.approx(math.radians(20.0))   # the firmware's 20 deg wins
    assert sup.shape(0, [0, 0, 0, 2.0], 0, True)[3] == pytest.approx(0.8)
    assert sup.shape(0, [0, 0, 0, -1.0], 0, True)[3] == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_commands_are_never_sent(bad):
    sup, _ = _flying()
    for k in range(4):
        cmd = [0.0, 0.0, 0.0, 0.6]
        cmd[k] = bad
        out = sup.shape(0, cmd, -0.3, True)
        assert out is not None and all(math.isfinite(v) for v in out)
    assert sup.modes == [Mode.DESCENDING] * 2
    assert "non-finite command" in sup.events[-1].reason


def _descend(formation, weak=0.95, seconds=3.0):
    """The rod's largest tilt (deg) in a controlled descent from 1.2 m, flown by the
    supervisor's stage 1 on the plant and onboard PIDs, drone 0's motors giving ``weak``
    of the thrust commanded; each drone's height above the payload held or not."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from qpdrake import paper_rod_system
    from qpdrake.model import dynamics
    from qpdrake.model.airframe import add_plant_and_pids
    from qpdrake.model.hover import hover_equilibrium
    params = paper_rod_system()
    builder = DiagramBuilder()
    plant, pid = add_plant_and_pids(builder, params)
    builder.ExportInput(pid.GetInputPort("commands"), "commands")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetState(plant_context, plant.HoverState(x0=[0.0, 0.0, 1.2]))
    hover = hover_equilibrium(params).thrusts
    most = np.array([q.max_thrust for q in params.quads])
    clock = Clock()
    sup = SafetySupervisor(HardwareSettings(), hover, most, [30.0, 30.0], clock)
    assert sup.request_arm() and sup.confirm_arm()
    for i in range(2):
        sup.drone_reports(i, True)
    sup.start_descent("test")
    simulator = Simulator(diagram, context)
    a, worst = params.arrays(), 0.0
    for k in range(int(seconds / 0.01)):
        st = plant.GetState(plant_context)
        quads = dynamics.quad_velocities(a, st)[:, 2]
        cmd = []
        for i in range(2):
            heights = dynamics.quad_positions(a, st)[:, 2]
            held = (heights[i] - st.x0[2], quads[i] - st.v0[2]) if formation else \
                (math.nan, math.nan)
            roll, pitch, yaw, share = sup.shape(i, [0, 0, 0, hover[i]], st.v0[2], True,
                                                math.nan, *held)
            cmd += [roll, pitch, yaw, share * most[i] * (weak if i == 0 else 1.0)]
        diagram.get_input_port(0).FixValue(context, cmd)
        clock.t += 0.01
        simulator.AdvanceTo((k + 1) * 0.01)
        worst = max(worst, math.degrees(math.asin(min(1.0, abs(st.R0[2, 0])))))
    return worst


def test_the_descent_holds_the_payload_level_against_a_weak_motor():
    """Each drone holding its height above the payload, a motor 5 % weak tips the rod a few
    degrees; one factor from the payload's rate for both let it turn on end (the lossy-link
    flight that put the rod into a rotor). The spring's static deflection, g 0.05 / w^2 at
    0.6 Hz, is 3.5 cm: 6.6 deg on the rod's 0.3 m half-length."""
    level, tipped = _descend(formation=True), _descend(formation=False)
    assert level < 8.0, level
    assert tipped > 60.0, tipped
