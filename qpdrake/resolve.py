"""A scenario resolved once into what its flights are built from.

    setup = resolve(scenario)          # FlightSetup: nominal, world, hover, rates, engine
    setup = design_gains(setup)        # ... with the follower gains (saved, cached or designed)
    flight = build_diagram(setup)      # qpdrake.flight: builds, never designs

``Scenario.validate`` checks fields; ``resolve`` computes, once each, what needs the
mechanism (the nominal SystemParams, its hover point, the true world the simulated
vehicles are made of) and checks what only they can tell (a hover the quads can hold, a
start above the floor, cables the take-off reaches, saved gains of the right shape).
Gains are designed only when the caller asks, with ``design_gains`` (docs/architecture.md).
"""

import dataclasses
import functools
import typing

import numpy as np

from .common.keys import canonical_key
from .design.analysis import gains_for
from .control.gains import FollowerGains
from .link.settings import LinkConfigError, LinkRates
from .model.hover import HoverEquilibrium, HoverInfeasibleError, hover_equilibrium
from .model.params import ParameterError, SystemParams
from .scenario import Scenario, ScenarioError


@dataclasses.dataclass(frozen=True)
class FlightSetup:
    """One scenario, resolved: every flight of it (a run, a sweep's samples) is built from
    this, and nothing in it is computed twice."""

    scenario: Scenario            # the validated scenario
    nominal: SystemParams         # the model the controllers are designed on
    world: SystemParams           # what simulated vehicles are made of (truth applied);
                                  # the nominal model on hardware, where the world is real
    hover: HoverEquilibrium       # the nominal model's hover (the flight's set point)
    rates: LinkRates              # the ground station's timing
    engine: str                   # "compiled" or "drake" (simulated), or "hardware"
    gains: typing.Optional[FollowerGains] = None   # None until design_gains or given
    design_report: typing.Optional[dict] = None    # what the design did (None: not designed)

    @property
    def n(self):
        """Number of quads."""
        return self.nominal.n

    @functools.cached_property
    def structure(self):
        """The key of what a flight built from this set-up is made of (canonical JSON): the
        scenario but for the truth's parameters (TruthSettings.structure keeps the rest),
        the engine and the gains. A flight built once flies every set-up of its key, each
        world set in its Context (qpdrake.flight.fly with ``flight=``)."""
        return canonical_key(dict(scenario=dataclasses.replace(self.scenario, truth=None),
                                  truth=self.scenario.truth.structure(self.engine),
                                  engine=self.engine,
                                  gains=self.gains))


def _world_error(scenario, e):
    return ScenarioError(f"system.custom.{e}" if scenario.system.preset == "custom"
                         else f"system: {e}")


def _check_start_above_floor(scenario, nominal):
    """The flight starts hovering at the first waypoint (or the target): its payload's
    lowest point and every quad must be above the floor."""
    start = np.asarray(scenario.pilot.waypoints[0].position if scenario.pilot.waypoints
                       else scenario.target, float)
    lowest = start[2] + nominal.arrays()["rho"][:, 2].min()
    where = "pilot.waypoints[0].position" if scenario.pilot.waypoints else "target"
    floor = scenario.simulation.floor_z
    if lowest < floor:
        raise ScenarioError(
            f"simulation.floor_z: the floor ({floor} m) is above the payload's start: the "
            f"flight starts hovering at {where} = {start.tolist()}, its lowest point at "
            f"z = {lowest:.3f} m")


def _check_phases(scenario, nominal, world):
    """Take-off and landing need a start geometry the cables reach, on the model and in
    the true world."""
    if not scenario.phases.enabled:
        return
    for params, note in ((nominal, ""), (world, " (with truth's cable lengths)")):
        try:
            scenario.phases.validate([c.length for c in params.cables], where="phases")
        except ValueError as e:
            raise ScenarioError(f"{e}{note}") from None


def _check_saved_gains(scenario, n):
    g = scenario.gains
    if not (g.num_followers or g.K_eta0dot or g.K_xi or g.K_xidot):
        return
    for name, shape in (("K_eta0", (3, 3)), ("K_eta0dot", (3, 3)), ("K_xi", (3, 2)),
                        ("K_xidot", (3, 2))):
        blocks = getattr(g, name)
        if len(blocks) != n - 1:
            raise ScenarioError(f"gains.{name}: {len(blocks)} followers saved, the system has "
                                f"{n - 1}")
        for j, block in enumerate(blocks):
            a = np.asarray(block, float)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ScenarioError(f"gains.{name}[{j}]: expected a finite {shape[0]}x"
                                    f"{shape[1]} matrix, got {block!r}")


def resolve(scenario, gains=None):
    """The scenario's FlightSetup (module docstring); ``gains``: FollowerGains to fly (None:
    none yet, ask design_gains). Raises ScenarioError naming the field."""
    try:
        nominal = scenario.system.build()
        hover = hover_equilibrium(nominal)       # the flight starts and ends at hover
    except (ParameterError, HoverInfeasibleError) as e:
        raise _world_error(scenario, e) from None
    _check_start_above_floor(scenario, nominal)
    try:
        scenario.hardware.validate(nominal.n)
    except LinkConfigError as e:
        raise ScenarioError(str(e)) from None
    hardware = scenario.vehicles == "hardware"
    try:
        scenario.truth.validate(nominal.n)
        # On hardware the world is the real one; the truth perturbs simulations only.
        world = nominal if hardware else scenario.truth.apply(nominal)
    except ParameterError as e:
        msg = str(e)
        raise ScenarioError(msg if msg.startswith("truth.") else
                            f"truth: the perturbed world is invalid: {msg}") from None
    _check_phases(scenario, nominal, world)
    _check_saved_gains(scenario, nominal.n)
    try:
        scenario.excitation.validate(nominal.n, scenario.envelope.max_lean_deg)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    return FlightSetup(scenario=scenario, nominal=nominal, world=world, hover=hover,
                       rates=scenario.link_rates(),
                       engine="hardware" if hardware else scenario.simulation.engine,
                       gains=gains)


def design_gains(setup):
    """``setup`` with its follower gains: the scenario's saved ones, else designed on the
    nominal model (design.analysis.gains_for, remembered in its cache) and the design's
    report beside them."""
    gains, report = gains_for(setup.scenario, setup.nominal)
    return dataclasses.replace(setup, gains=gains, design_report=report)


def prepare(scenario):
    """resolve then design_gains: the set-up a whole run of ``scenario`` flies."""
    return design_gains(resolve(scenario))
