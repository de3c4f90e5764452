"""Scenarios: everything a run needs, loaded from named YAML entries (Drake's hardware_sim style).

    scenario = load_scenario(scenario_file=DEFAULT_SCENARIO_FILE,   # diagrams/paper.yaml
                             scenario_name="two_quad_rod",
                             scenario_text="{leader: {damping: [1, 1, 1]}}")

``scenario_text`` is YAML applied on top of the named entry, so a run can
change one field without copying the file. Errors name the scenario, the field
and the file.
"""

import dataclasses
import importlib.resources
import os
import typing
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load, yaml_load_typed
from pydrake.systems.analysis import GetIntegrationSchemes, SimulatorConfig

from .control.phases import PhaseSettings
from .control.gains import FollowerGains, LeaderModel
from .design.gains import GainDesignSettings
from .model.floor import FloorContact
from .control.envelope import EnvelopeSettings
from .control.excitation import ExcitationSettings
from .model.truth import TruthSettings
from .common.yaml_files import check_fields
from .pilot.human_input import Waypoint, waypoint_trajectory
from .pilot.random_sticks import RandomSticks
from .link.settings import HardwareSettings, HwsimSettings, LinkConfigError, LinkRates
from .sim.mocap import MocapSettings
from .model.params import ParameterError, SystemParams
from .model.calibration import SystemCalibration
from .model.crazyflie import BUILT_IN as CRAZYFLIE_PROFILES
from .model.crazyflie import CrazyflieProfileError, load_crazyflie_profile
from .model.presets import (make_system, mdf_strip_payload, plutox_quad, regular_polygon_payload,
                            triangle_plate_payload)

# The paper's scenarios, shipped inside the package (importlib.resources finds them in an
# installed wheel as in the repository, where diagrams/paper.yaml links to the same file).
DEFAULT_SCENARIO_FILE = str(importlib.resources.files("qpdrake").joinpath("scenarios",
                                                                   "paper.yaml"))


class ScenarioError(ValueError):
    """A scenario file, name or field is wrong; the message says which and where."""


@dataclass
class SystemSpec:
    """Which mechanism to fly: a preset with a few overrides, or full parameters."""

    # "paper_rod", "paper_triangle", "regular_polygon", or "custom" (use `custom`).
    preset: str = "paper_rod"
    # Number of corners (= quads) for "regular_polygon".
    polygon_sides: int = 6
    # Payload mass for "regular_polygon", kg.
    polygon_mass: float = 0.05
    # Side length for "regular_polygon", m.
    polygon_side: float = 0.35
    # Cable length for every preset, m (the paper's 0.5 m).
    cable_length: float = 0.5
    # Full parameters when preset is "custom".
    custom: typing.Optional[SystemParams] = None
    # False: every body in a vacuum (the presets' air drag set to zero, as the paper models).
    air_drag: bool = True
    # The quad of every preset: "plutox" (the paper's), or a Crazyflie profile, built in
    # ("crazyflie21", "crazyflie21_upgrade", "crazyflie21_brushless") or a YAML path
    # relative to the scenario file's folder (model/crazyflie.py).
    quad: str = "plutox"
    # What calibration flights measured (qpdrake identify writes it), over the preset's
    # numbers: payload mass, cable lengths, each quad's thrust map and PID gains.
    calibration: SystemCalibration = field(default_factory=SystemCalibration)

    def quad_params(self):
        """The QuadParams of ``quad``; errors name the field."""
        if self.quad == "plutox":
            return plutox_quad()
        try:
            return load_crazyflie_profile(self.quad).quad_params()
        except CrazyflieProfileError as e:
            raise ScenarioError(f"system.quad: {e}") from None

    def build(self):
        """The validated SystemParams this spec names."""
        if self.preset == "custom":
            if self.custom is None:
                raise ScenarioError("system.custom: preset 'custom' needs the full parameters")
            sysp = self.custom if self.air_drag else self.custom.in_vacuum()
            return self._calibrated(sysp)
        if self.preset == "paper_rod":
            sysp = make_system(mdf_strip_payload(), self.quad_params())
        elif self.preset == "paper_triangle":
            sysp = make_system(triangle_plate_payload(), self.quad_params())
        elif self.preset == "regular_polygon":
            if self.polygon_sides < 3:
                raise ScenarioError(f"system.polygon_sides: must be >= 3, got {self.polygon_sides}")
            sysp = make_system(regular_polygon_payload(self.polygon_sides, self.polygon_mass,
                                                       self.polygon_side), self.quad_params())
        else:
            raise ScenarioError("system.preset: expected paper_rod, paper_triangle, "
                                f"regular_polygon or custom, got {self.preset!r}")
        if not self.cable_length > 0:
            raise ScenarioError(f"system.cable_length: must be positive, got {self.cable_length}")
        for c in sysp.cables:
            c.length = self.cable_length
        return self._calibrated(sysp if self.air_drag else sysp.in_vacuum())

    def _calibrated(self, sysp):
        """``sysp`` with ``calibration``'s measured numbers, validated; errors name the field
        (a calibration's as ScenarioError, the parameters' as ParameterError)."""
        sysp = sysp.validate()
        try:
            self.calibration.validate(sysp.n)
        except ParameterError as e:
            raise ScenarioError(str(e)) from None
        return self.calibration.apply(sysp).validate()


@dataclass
class PilotInput:
    """Who flies the leader: the pilot model through waypoints, a recorded flight, or a
    pilot slamming the sticks at random."""

    # "pilot_model" (PD through `waypoints`, see `leader`), "recorded" (`recorded_file`) or
    # "random_sticks" (`random_sticks`: the envelope's adversary, pilot/random_sticks.py).
    kind: str = "pilot_model"
    # Payload targets and switch times for the pilot model; empty holds `target`.
    waypoints: list[Waypoint] = field(default_factory=list)
    # CSV of stick samples (human_input.py), relative to the scenario file's folder.
    recorded_file: str = ""
    # The random pilot's seed, duration and holds (kind random_sticks).
    random_sticks: RandomSticks = field(default_factory=RandomSticks)


ENGINES = ("compiled", "drake")
CABLE_MODELS = ("taut", "hybrid")


@dataclass
class SimulationSettings:
    """How long and how precisely to simulate, and what counts as a crash."""

    # Simulated time, s.
    duration: float = 20.0
    # Drake's integrator settings, applied with ApplySimulatorConfig: integration_scheme
    # (a Drake integrator name), max_step_size (s), accuracy (target, relative),
    # use_error_control, start_time (s), target_realtime_rate (1: wall clock, 0: as fast
    # as it goes).
    simulator_config: SimulatorConfig = field(default_factory=lambda: SimulatorConfig(
        integration_scheme="runge_kutta3", max_step_size=0.01, accuracy=1e-4,
        use_error_control=True))
    # How the simulated vehicles are advanced: "compiled" (plant and onboard PIDs stepped
    # frame by frame in compiled code, sim.compiled_vehicles; needs command_rate_hz equal to
    # mocap.rate_hz) or "drake" (Drake's integrator with simulator_config, the reference).
    engine: str = "compiled"
    # Largest RK4 step of the compiled engine, s.
    step_s: float = 0.002
    # Cable model: "taut" (the reduced model; a cable slack longer than max_slack_s is a
    # crash) or "hybrid" (cables go slack and jerk taut, docs/dynamics.md).
    cables: str = "taut"
    # Contact with the floor at floor_z (model/floor.py); with it on, touching the floor is
    # no crash, landing faster than max_touchdown_speed is.
    floor_contact: FloorContact = field(default_factory=lambda: FloorContact(enabled=False))
    # With floor contact on: the fastest a body may land, m/s.
    max_touchdown_speed: float = 1.0
    # Sample period of the logs, s.
    log_period: float = 0.01
    # Height of the floor, m: a quad or the payload below it has crashed.
    floor_z: float = 0.0
    # A quad tilted this far past its max_tilt_deg has crashed, deg.
    tilt_margin_deg: float = 10.0
    # A cable slack (tension < 0) for longer than this has crashed, s.
    max_slack_s: float = 0.05
    # Two taut cables closer than this have crossed and tangle: a crash, m.
    cable_contact_m: float = 0.01
    # A drone less than this high above its own taut cable's attachment point has the cable
    # in its rotors: a crash, m. (Two drones' rotor discs overlapping, or a drone's rotors
    # reaching the payload or another drone's cable, are crashes too: model/crash.py.)
    cable_clearance_m: float = 0.1


@dataclass
class Scenario:
    """One run: the mechanism, the modelled pilot, the follower gains and their design."""

    # Short description shown in reports.
    description: str = ""
    # The mechanism.
    system: SystemSpec = field(default_factory=SystemSpec)
    # The pilot model on the leader (quad 0).
    leader: LeaderModel = field(default_factory=LeaderModel)
    # Payload target for the leader, m, world (also the hover point).
    target: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])
    # Gain design settings (used when `gains` is empty).
    gain_design: GainDesignSettings = field(default_factory=GainDesignSettings)
    # Saved PAC/CAC gains; empty means "design them from gain_design".
    gains: FollowerGains = field(default_factory=FollowerGains)
    # False: followers only hold hover thrust and level attitude (the paper's failing case).
    pac_cac: bool = True
    # Thrust vector to attitude map: "small_angle" (the paper's) or "exact".
    thrust_map: str = "small_angle"
    # The followers' payload-attitude errors: "spin_invariant" leaves out the spin the
    # cables cannot control (the rod's, about its axis; docs/linearization.md), "plain"
    # is the paper's 1/2 (R0 - R0^T)^vee, which a long-lived spin drives unstable.
    follower_errors: str = "spin_invariant"
    # The person on the leader.
    pilot: PilotInput = field(default_factory=PilotInput)
    # Limits on what the pilot may ask of the leader (control/envelope.py, docs/envelope.md).
    envelope: EnvelopeSettings = field(default_factory=EnvelopeSettings)
    # Motion capture (rate, latency, noise).
    mocap: MocapSettings = field(default_factory=MocapSettings)
    # Rate at which the ground station sends attitude commands to every drone, Hz.
    command_rate_hz: float = 100.0
    # Time from a mocap frame to the commands computed from it being sent, s.
    compute_delay_s: float = 0.002
    # "sim" (simulated vehicles) or "hardware" (real drones, or `qpdrake hwsim`, over
    # signed MAVLink: see `hardware`).
    vehicles: str = "sim"
    # The ground station's link and safety settings (used when vehicles is "hardware").
    hardware: HardwareSettings = field(default_factory=HardwareSettings)
    # The realtime hardware simulator's settings (`qpdrake hwsim`).
    hwsim: HwsimSettings = field(default_factory=HwsimSettings)
    # Length, integrator and crash rules of a simulated flight (and of hwsim's physics).
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    # Take-off from and landing on the floor (control.phases); off: a flight starts and
    # ends hovering.
    phases: PhaseSettings = field(default_factory=PhaseSettings)
    # How the simulated world differs from the model the gains are designed on (sweeps);
    # nominal by default.
    truth: TruthSettings = field(default_factory=TruthSettings)
    # Calibration inputs added to one drone's commands (qpdrake calibrate writes it;
    # control/excitation.py); step none: off.
    excitation: ExcitationSettings = field(default_factory=ExcitationSettings)

    def link_rates(self):
        """The ground station's timing (LinkRates) for the vehicles block."""
        return LinkRates(command_rate_hz=self.command_rate_hz,
                         compute_delay_s=self.compute_delay_s, mocap_rate_hz=self.mocap.rate_hz)

    def _check_phases(self):
        """Take-off and landing need the physics of slack cables and a floor to stand on
        (the geometry the cables must reach is resolve's to check)."""
        if not self.phases.enabled:
            return
        sim = self.simulation
        if self.vehicles == "sim" and (sim.cables != "hybrid" or not sim.floor_contact.enabled):
            raise ScenarioError(
                "phases.enabled: take-off and landing need simulation.cables: hybrid and "
                "simulation.floor_contact.enabled: true (the quads rest on the floor with "
                f"slack cables); got cables: {sim.cables}, floor_contact.enabled: "
                f"{sim.floor_contact.enabled}")

    def validate(self):
        """Check every field on its own (what needs the mechanism built, a hover it can
        hold, the true world, is resolve.resolve's); returns self."""
        if self.thrust_map not in ("small_angle", "exact"):
            raise ScenarioError(f"thrust_map: expected 'small_angle' or 'exact', got "
                                f"{self.thrust_map!r}")
        try:
            self.envelope.validate("envelope")
            self.gain_design.validate("gain_design")
        except ValueError as e:
            raise ScenarioError(str(e)) from None
        if self.follower_errors not in ("spin_invariant", "plain"):
            raise ScenarioError(f"follower_errors: expected 'spin_invariant' or 'plain', got "
                                f"{self.follower_errors!r}")
        if len(self.target) != 3:
            raise ScenarioError(f"target: expected 3 numbers (m), got {self.target!r}")
        if self.vehicles not in ("sim", "hardware"):
            raise ScenarioError(f"vehicles: expected 'sim' or 'hardware', got {self.vehicles!r}")
        if self.pilot.kind not in ("pilot_model", "recorded", "random_sticks"):
            raise ScenarioError("pilot.kind: expected 'pilot_model', 'recorded' or "
                                f"'random_sticks', got {self.pilot.kind!r}")
        try:
            self.pilot.random_sticks.validate()
        except ValueError as e:
            raise ScenarioError(str(e)) from None
        if self.pilot.kind == "recorded":
            if not self.pilot.recorded_file:
                raise ScenarioError("pilot.recorded_file: needed when pilot.kind is 'recorded'")
            if not os.path.isfile(self.pilot.recorded_file):
                raise ScenarioError(f"pilot.recorded_file: no such file "
                                    f"{self.pilot.recorded_file!r}")
        try:
            waypoint_trajectory(self.pilot.waypoints, self.target)
        except ValueError as e:
            raise ScenarioError(str(e)) from None
        sim = self.simulation
        for name in ("duration", "log_period", "max_slack_s", "cable_contact_m",
                     "cable_clearance_m"):
            if not getattr(sim, name) > 0:
                raise ScenarioError(f"simulation.{name}: must be positive, got "
                                    f"{getattr(sim, name)!r}")
        config = sim.simulator_config
        for name in ("accuracy", "max_step_size"):
            if not getattr(config, name) > 0:
                raise ScenarioError(f"simulation.simulator_config.{name}: must be positive, "
                                    f"got {getattr(config, name)!r}")
        if config.target_realtime_rate < 0:
            raise ScenarioError("simulation.simulator_config.target_realtime_rate: must be >= 0, "
                                f"got {config.target_realtime_rate!r}")
        if config.integration_scheme not in GetIntegrationSchemes():
            raise ScenarioError("simulation.simulator_config.integration_scheme: expected one of "
                                f"{', '.join(GetIntegrationSchemes())}, got "
                                f"{config.integration_scheme!r}")
        if not 0 <= self.compute_delay_s < 1.0 / max(self.command_rate_hz, 1e-9):
            raise ScenarioError("compute_delay_s: must be >= 0 and below one command period, "
                                f"got {self.compute_delay_s!r}")
        if not self.command_rate_hz > 0:
            raise ScenarioError(f"command_rate_hz: must be positive, got {self.command_rate_hz!r}")
        if not self.mocap.rate_hz > 0:
            raise ScenarioError(f"mocap.rate_hz: must be positive, got {self.mocap.rate_hz!r}")
        if self.mocap.latency_frames < 0:
            raise ScenarioError("mocap.latency_frames: must be >= 0, got "
                                f"{self.mocap.latency_frames!r}")
        if sim.cables not in CABLE_MODELS:
            raise ScenarioError(f"simulation.cables: expected one of {', '.join(CABLE_MODELS)}, "
                                f"got {sim.cables!r}")
        try:
            sim.floor_contact.validate("simulation.floor_contact")
        except ValueError as e:
            raise ScenarioError(str(e)) from None
        if not sim.max_touchdown_speed > 0:
            raise ScenarioError("simulation.max_touchdown_speed: must be positive, got "
                                f"{sim.max_touchdown_speed!r}")
        if sim.engine not in ENGINES:
            raise ScenarioError(f"simulation.engine: expected one of {', '.join(ENGINES)}, got "
                                f"{sim.engine!r}")
        if sim.engine == "compiled":
            period = 1.0 / max(self.mocap.rate_hz, 1e-9)
            if not 0 < sim.step_s <= period:
                raise ScenarioError(f"simulation.step_s: must be in (0, {period:g}] s (one "
                                    f"mocap frame), got {sim.step_s!r}")
            if self.vehicles == "sim" and self.command_rate_hz != self.mocap.rate_hz:
                raise ScenarioError(
                    f"simulation.engine: 'compiled' sends one command per mocap frame, but "
                    f"command_rate_hz ({self.command_rate_hz!r}) differs from mocap.rate_hz "
                    f"({self.mocap.rate_hz!r}); set them equal or use engine: drake")
        if self.leader.feedback not in ("leader_position", "payload_position"):
            raise ScenarioError("leader.feedback: expected 'leader_position' or "
                                f"'payload_position', got {self.leader.feedback!r}")
        for name in ("natural_frequency", "damping"):
            values = getattr(self.leader, name)
            if len(values) != 3 or min(values) <= 0:
                raise ScenarioError(f"leader.{name}: expected 3 positive numbers, got {values!r}")
        self._check_phases()
        try:
            self.truth.validate(None)       # its per-quad lists are resolve's to check
        except ParameterError as e:
            raise ScenarioError(str(e)) from None
        if self.truth.link_faults() and self.simulation.engine != "compiled":
            raise ScenarioError("truth.command_loss, command_latency_frames, command_jitter_s, "
                                "thrust_scale: the command link's faults and the motors' error "
                                "are modelled on simulation.engine: compiled only")
        period = 1.0 / max(self.mocap.rate_hz, 1e-9)
        if self.compute_delay_s + self.truth.command_jitter_s >= period:
            raise ScenarioError(f"truth.command_jitter_s: compute_delay_s + jitter must stay "
                                f"below one frame ({period:g} s); use command_latency_frames "
                                "for whole frames")
        try:
            self.hwsim.validate()
        except LinkConfigError as e:
            raise ScenarioError(str(e)) from None
        return self


def _yaml_error(e, where):
    return ScenarioError(f"{where}: {e}")


def load_scenario(scenario_file=None, scenario_name=None, scenario_text=None):
    """Load a named scenario, apply YAML overrides, validate; errors say where. A name
    without a file names one of the shipped scenarios (DEFAULT_SCENARIO_FILE)."""
    scenario = Scenario()
    where = "defaults"
    if scenario_file is None and scenario_name is not None:
        scenario_file = DEFAULT_SCENARIO_FILE
    if scenario_file is not None:
        if not os.path.exists(scenario_file):
            raise ScenarioError(f"--scenario_file: no such file {scenario_file!r}")
        where = f"{scenario_file}" + (f" [{scenario_name}]" if scenario_name else "")
        try:
            raw = yaml_load(filename=scenario_file)
        except RuntimeError as e:
            raise ScenarioError(f"{scenario_file}: not valid YAML: {e}") from None
        if scenario_name is not None:
            if not isinstance(raw, dict) or scenario_name not in raw:
                names = list(raw) if isinstance(raw, dict) else []
                raise ScenarioError(f"--scenario_name: {scenario_name!r} is not in "
                                    f"{scenario_file} (it has {', '.join(names) or 'none'})")
            raw = raw[scenario_name]
        check_fields(raw, Scenario, "", ScenarioError)
        try:
            scenario = yaml_load_typed(schema=Scenario, filename=scenario_file,
                                       child_name=scenario_name, defaults=scenario)
        except (RuntimeError, ValueError, TypeError) as e:
            raise _yaml_error(e, where) from None
    if scenario_text:
        try:
            raw = yaml_load(data=scenario_text)
        except RuntimeError as e:
            raise ScenarioError(f"--scenario_text: not valid YAML: {e}") from None
        try:
            check_fields(raw, Scenario, "", ScenarioError)
        except ScenarioError as e:
            raise ScenarioError(f"--scenario_text: {e}") from None
        try:
            scenario = yaml_load_typed(schema=Scenario, data=scenario_text, defaults=scenario)
        except (RuntimeError, ValueError, TypeError) as e:
            raise _yaml_error(e, "--scenario_text") from None
    folder = os.path.dirname(os.path.abspath(scenario_file)) if scenario_file else os.getcwd()
    recorded = scenario.pilot.recorded_file
    if recorded and not os.path.isabs(recorded):
        scenario.pilot.recorded_file = os.path.join(folder, recorded)
    key = scenario.hardware.key_file
    if key:
        scenario.hardware.key_file = os.path.join(folder, os.path.expanduser(key))
    if scenario.system.quad not in ("plutox",) + CRAZYFLIE_PROFILES:
        scenario.system.quad = os.path.join(folder, os.path.expanduser(scenario.system.quad))
    for drone in scenario.hardware.drones:
        if drone.profile and drone.profile not in CRAZYFLIE_PROFILES:
            drone.profile = os.path.join(folder, os.path.expanduser(drone.profile))
    try:
        return scenario.validate()
    except ScenarioError as e:
        raise ScenarioError(f"{where}: {e}") from None


def scenario_from_log_text(text, where="the log's scenario.yaml"):
    """The Scenario of one named scenario's YAML text as a run wrote it (dump_scenario:
    scenario.yaml, a flight log's attachment; its paths already absolute); errors say where."""
    try:
        raw = yaml_load(data=text)
    except RuntimeError as e:
        raise ScenarioError(f"{where}: not valid YAML: {e}") from None
    if not isinstance(raw, dict) or len(raw) != 1:
        raise ScenarioError(f"{where}: expected one named scenario")
    (name, body), = raw.items()
    check_fields(body, Scenario, "", ScenarioError)
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text, child_name=name,
                                   defaults=Scenario())
    except (RuntimeError, ValueError, TypeError) as e:
        raise _yaml_error(e, where) from None
    try:
        return scenario.validate()
    except ScenarioError as e:
        raise ScenarioError(f"{where}: {e}") from None


def scenario_names(scenario_file):
    """The top-level names in a scenario file."""
    data = yaml_load(filename=scenario_file) or {}
    return list(data) if isinstance(data, dict) else []


def describe_scenarios(scenario_file):
    """[(name, one-line description)] of every scenario in a file, in file order."""
    if not os.path.exists(scenario_file):
        raise ScenarioError(f"--scenario_file: no such file {scenario_file!r}")
    try:
        raw = yaml_load(filename=scenario_file) or {}
    except RuntimeError as e:
        raise ScenarioError(f"{scenario_file}: not valid YAML: {e}") from None
    if not isinstance(raw, dict):
        raise ScenarioError(f"{scenario_file}: expected named scenarios at the top level")
    out = []
    for name, entry in raw.items():
        text = entry.get("description", "") if isinstance(entry, dict) else ""
        out.append((name, " ".join(str(text).split())))
    return out


def dump_scenario(scenario, name):
    """YAML text of one named scenario (e.g. with designed gains filled in)."""
    return yaml_dump_typed(data=scenario, schema=Scenario, child_name=name)


def with_gains(scenario, gains):
    """A copy of the scenario with the given follower gains saved in it."""
    return dataclasses.replace(scenario, gains=gains)
