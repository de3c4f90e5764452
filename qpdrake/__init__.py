"""qpdrake: several quadcopters carrying one cable-suspended payload, on Drake."""

from .params import (AttitudePidGains, CableParams, ParameterError, PayloadParams, QuadParams, SystemParams,
                     load_system_params)
from .presets import (attitude_pid_for_bandwidth, box_payload, make_system, mdf_strip_payload, paper_rod_system,
                      paper_triangle_system, plutox_quad, point_payload,
                      regular_polygon_payload, triangle_plate_payload)
from .hover import HoverEquilibrium, HoverInfeasibleError, hover_equilibrium, static_tension_split
from .state import PlantState, StateLayout
from .plant import PayloadQuadsPlant, PayloadQuadsPlant_, SlackCableMonitor
from .attitude_pid import AttitudePid, AttitudePid_
from .thrust_map import ThrustToAttitude, ThrustToAttitude_
from .gains import FollowerGains, GainDesignSettings, LeaderModel
from .scenario import Scenario, ScenarioError, load_scenario

__version__ = "0.1.0"
