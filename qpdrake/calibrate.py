"""``qpdrake calibrate``: a scenario flown as one calibration flight (docs/identification.md).

The flight is the scenario's own (its vehicles: simulated, hwsim or real drones through the
same bridges; its take-off and landing; its envelope and safety layer), with the pilot
replaced by a hover script and one drone's commands excited (control/excitation.py):

- the leader climbs to the scenario's target, the mechanism settles for ``SETTLE_S``, the
  excitation runs, the mechanism settles again, and the flight lands (or ends in hover);
- ``hover`` instead holds three heights, ``HOVER_STEP_M`` apart, for ``HOVER_HOLD_S`` each.

Every run writes its usual files, flight.mcap among them: ``qpdrake identify`` reads them.
"""

import copy

import numpy as np

from .control.excitation import STEPS
from .pilot.human_input import Waypoint

# Climb from the first waypoint to the target, s (the scenario's own pace, about 0.25 m/s).
CLIMB_S = 4.0
# Hover before the excitation starts and after it ends, s: the loop settles.
SETTLE_S = 2.0
# Hover holds: below, at and above the target, m apart, each held this long, s.
HOVER_STEP_M = 0.2
HOVER_HOLD_S = 4.0
# Room after the landing starts for the phases to set everything down, s.
LANDING_S = 20.0


def calibration_scenario(scenario, step, drone):
    """A copy of ``scenario`` (Scenario) flying calibration ``step`` on ``drone``; raises
    ValueError naming the argument for an unknown step."""
    if step not in STEPS or step == "none":
        raise ValueError(f"--step: expected one of {', '.join(STEPS[1:])}, got {step!r}")
    sc_in, sc = scenario, copy.deepcopy(scenario)
    target = list(map(float, sc_in.target))
    start = list(map(float, sc_in.pilot.waypoints[0].position)) if sc_in.pilot.waypoints \
        else target
    points = [Waypoint(time=0.0, position=start)]
    t = 0.0
    if start != target:
        t = CLIMB_S
        points.append(Waypoint(time=t, position=target))
    ex = sc.excitation
    ex.step, ex.drone = step, int(drone)
    ex.start_s = t + SETTLE_S
    if step == "hover":
        for dz in (-HOVER_STEP_M, 0.0, HOVER_STEP_M, 0.0):
            t += SETTLE_S
            p = [target[0], target[1], target[2] + dz]
            points.append(Waypoint(time=t, position=p))
            t += HOVER_HOLD_S
            points.append(Waypoint(time=t, position=p))
    else:
        t = ex.start_s + ex.duration_s() + SETTLE_S
        points.append(Waypoint(time=t, position=target))
    # Each calibration flight draws its own mocap noise and link faults, as real flights
    # do (the same seed would repeat one noise in every flight, and pooling the flights'
    # estimates as independent would then claim too much); still a function of the seed.
    mix = np.random.SeedSequence([sc_in.mocap.seed, STEPS.index(step), int(drone)])
    sc.mocap.seed = int(mix.generate_state(1)[0])
    sc.truth.seed = int(np.random.SeedSequence([sc_in.truth.seed, STEPS.index(step),
                                                int(drone)]).generate_state(1)[0])
    sc.pilot.kind = "pilot_model"
    sc.pilot.waypoints = points
    sc.description = (f"calibration flight '{step}' on drone {drone} of: "
                      f"{' '.join(sc_in.description.split())}")
    if sc.phases.enabled:
        sc.simulation.duration = t + sc.phases.land_after_s + LANDING_S
    else:
        sc.simulation.duration = t + 1.0
    return sc
