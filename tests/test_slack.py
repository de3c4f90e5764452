"""Slack cables are detected and reported with time and cable index, never ignored."""

import pytest
from pydrake.systems.analysis import Simulator

from qpdrake import PayloadQuadsPlant, SlackCableMonitor, paper_triangle_system


def _unpowered_corner(action, printer=print):
    """Triangle at hover, quad 0's thrust cut: its corner drops, then its cable goes slack."""
    plant = PayloadQuadsPlant(paper_triangle_system(), input_mode="thrust_vector")
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    plant.SetState(context, plant.HoverState())
    u = plant.HoverInput().reshape(3, 3).copy()
    u[0] = 0.0
    plant.get_input_port().FixValue(context, u.ravel())
    monitor = SlackCableMonitor(plant, action=action, printer=printer)
    simulator.set_monitor(monitor)
    initial = plant.GetOutputPort("cable_tensions").Eval(context).copy()
    status = simulator.AdvanceTo(1.0)
    return plant, context, monitor, status, initial


def test_stop_reports_time_and_cable():
    plant, context, monitor, status, initial = _unpowered_corner("stop")
    # At first the corner falls faster than g (like a pivoting rod's free end), so the
    # cable still pulls: the slack comes later, from the motion, not from t = 0.
    assert initial[0] > 0
    assert status.reason() == status.ReturnReason.kReachedTerminationCondition
    t, cable, tension = monitor.events[0]
    assert cable == 0 and tension < 0 and 0.05 < t < 1.0
    assert context.get_time() == pytest.approx(t)
    assert f"cable 0 went slack at t = {t:.4f} s" in status.FormatMessage()
    assert plant.GetOutputPort("slack_cables").Eval(context)[0] == 1.0


def test_warn_records_and_continues():
    printed = []
    _, context, monitor, status, _ = _unpowered_corner("warn", printer=printed.append)
    assert status.reason() == status.ReturnReason.kReachedBoundaryTime
    assert context.get_time() == 1.0
    assert len(monitor.events) > 1 and all(e[2] < 0 for e in monitor.events)
    assert len(printed) == len({e[1] for e in monitor.events})  # one warning per cable
    assert printed[0].startswith("warning: cable 0 went slack")


def test_bad_action_is_refused():
    with pytest.raises(ValueError, match="action"):
        SlackCableMonitor(PayloadQuadsPlant(paper_triangle_system()), action="ignore")
