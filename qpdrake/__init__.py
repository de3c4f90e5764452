"""qpdrake: several quadcopters carrying one cable-suspended payload, on Drake.

The package is layered along the data flow (docs/architecture.md); each layer imports
only from those before it:

    common   what is not physics: typed YAML file loading, the compiled kernels' cache
    model    parameters, presets, state layout, equations of motion, plant, hover,
             onboard attitude PID, crash rules
    control  thrust map, follower (PAC + CAC) and leader controllers, loop assembly
    design   linearization, controllability, gain design, full-loop verification
    pilot    who flies the leader: pilot model, recorded sticks, gamepad, keyboard
    sim      simulated vehicles, mocap, simulation, monitors, metrics, outputs, replay
    link     the ground's real link: signed MAVLink, hardware vehicles, safety, ground run
    bridges  to the drones (PlutoX over MSP) and the motion capture
    hwsim    the realtime hardware simulator and its firmware models
    top      scenario, resolve (the set-up, gains asked for), flight (sim or hardware),
             live flight, command line

The names below are the public API; import them from ``qpdrake`` directly.
"""

from .model.params import (AttitudePidGains, CableParams, ParameterError, PayloadParams, QuadParams,
                           SystemParams, load_system_params)
from .model.presets import (attitude_pid_for_bandwidth, box_payload, make_system, mdf_strip_payload,
                            paper_rod_system, paper_triangle_system, plutox_quad, point_payload,
                            regular_polygon_payload, triangle_plate_payload)
from .model.hover import HoverEquilibrium, HoverInfeasibleError, hover_equilibrium, static_tension_split
from .model.state import PlantState, StateLayout
from .model.plant import PayloadQuadsPlant, PayloadQuadsPlant_
from .model.attitude_pid import AttitudePid, AttitudePid_
from .model.crash import CrashRules
from .control.thrust_map import ThrustToAttitude, ThrustToAttitude_
from .control.follower import make_follower_controller
from .control.leader import make_leader_pilot
from .control.loop import build_closed_loop

from .design.coordinates import MinimalLayout
from .control.gains import FollowerGains, LeaderModel
from .design.gains import GainDesignSettings, design_follower_gains
from .design.analysis import analyze_scenario
from .sim.monitors import CrashMonitor, SlackCableMonitor
from .sim.metrics import flight_metrics, performance
from .scenario import Scenario, ScenarioError, load_scenario
from .resolve import FlightSetup, design_gains, prepare, resolve
from .flight import build_diagram, fly, write_outputs

__version__ = "0.1.0"

__all__ = [
    "AttitudePidGains", "CableParams", "ParameterError", "PayloadParams", "QuadParams",
    "SystemParams", "load_system_params", "attitude_pid_for_bandwidth", "box_payload",
    "make_system", "mdf_strip_payload", "paper_rod_system", "paper_triangle_system",
    "plutox_quad", "point_payload", "regular_polygon_payload", "triangle_plate_payload",
    "HoverEquilibrium", "HoverInfeasibleError", "hover_equilibrium", "static_tension_split",
    "PlantState", "StateLayout", "PayloadQuadsPlant", "PayloadQuadsPlant_", "AttitudePid",
    "AttitudePid_", "CrashRules", "ThrustToAttitude", "ThrustToAttitude_",
    "make_follower_controller", "make_leader_pilot", "build_closed_loop", "MinimalLayout",
    "FollowerGains", "GainDesignSettings", "LeaderModel", "design_follower_gains",
    "analyze_scenario", "FlightSetup", "design_gains", "prepare", "resolve", "CrashMonitor", "SlackCableMonitor", "flight_metrics",
    "performance", "Scenario", "ScenarioError", "load_scenario", "build_diagram", "fly",
    "write_outputs", "__version__"
]
