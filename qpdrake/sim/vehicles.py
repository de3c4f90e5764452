"""The Vehicles contract, and the simulated Vehicles block of the Drake engine (plant +
onboard attitude PIDs + motion capture).

Every Vehicles block (SimulatedVehicles here, sim.compiled_vehicles.CompiledVehicles,
link.hardware_vehicles.HardwareVehicles) has these ports:

- input  ``commands`` (4n): per quad [roll_d (rad), pitch_d (rad), yaw_d (rad), thrust_d (N)],
  what a ground station sends a drone;
- output ``measured_state`` (PayloadQuadsPlant layout): the ground station's estimate,
  rebuilt from mocap poses (mocap.py);
- output ``true_state`` (same layout): ground truth, for logs and metrics only;
- output ``cable_tensions`` (n, N): ground truth, for logs and metrics only;
- output ``cable_stretch`` (n): each cable's |attachment - quad| / length from the mocap
  poses, what the ground station can tell of a cable being taut (1) or slack (< 1);

and declares what else it is in a ``contract`` (VehiclesContract): whether it holds its
commands itself, whether it is hardware, and the further outputs it has. The flight's
Diagram is wired from that declaration (sim.simulate); nothing asks a block by port name
whether it has a port (tests/test_architecture.py holds the rule).
"""

from dataclasses import dataclass

from pydrake.systems.framework import Diagram, DiagramBuilder

from ..model.airframe import add_plant_and_pids
from .mocap import MocapEstimator, MocapSettings

# Ports every Vehicles block has (module docstring).
INPUTS = ("commands",)
OUTPUTS = ("measured_state", "true_state", "cable_tensions", "cable_stretch")
# The further outputs a block may declare, and what each is.
EXTRA_OUTPUTS = {
    "applied_commands": "the commands the drones hold (4n), when the block holds them itself",
    "cable_slack_s": "how long each cable has been slack (n, s), timed at every step",
    "cable_taut": "1 per taut cable, 0 per slack one (n; hybrid cables)",
    "cable_jerks": "per cable [jerks, largest impulse (N s), last time (s), last impulse (N s)]",
    "link_health": "the link's health readout (hardware; HardwareVehicles.health_names)",
}


@dataclass(frozen=True)
class VehiclesContract:
    """What a Vehicles block declares of itself (module docstring)."""

    # True: the block samples its ``commands`` input on the link's schedule and holds it
    # (compiled engine, hardware); False: the flight puts the command link, a ZeroOrderHold,
    # in front of it.
    holds_commands: bool
    # Real drones (or hwsim) over the link: no simulated state to set, realtime only.
    hardware: bool = False
    # Outputs beyond OUTPUTS, each a key of EXTRA_OUTPUTS; the flight logs them all.
    extra_outputs: tuple = ()

    def output_names(self):
        """Every output the block has: OUTPUTS, then extra_outputs."""
        return OUTPUTS + tuple(self.extra_outputs)

    def verify(self, system):
        """Raise TypeError naming the block and the port when ``system`` lacks a port its
        contract promises (the one place that asks a block for a port by name)."""
        unknown = [name for name in self.extra_outputs if name not in EXTRA_OUTPUTS]
        if unknown:
            raise TypeError(f"{system.get_name()}: unknown extra outputs {unknown} (expected "
                            f"some of {', '.join(EXTRA_OUTPUTS)})")
        for name in INPUTS:
            if not system.HasInputPort(name):
                raise TypeError(f"{system.get_name()}: a Vehicles block needs input {name!r}")
        for name in self.output_names():
            if not system.HasOutputPort(name):
                raise TypeError(f"{system.get_name()}: its contract promises output {name!r}")
        return system


class SimulatedVehicles(Diagram):
    """The simulated vehicles of the Drake engine: plant + onboard PIDs + mocap, integrated
    by Drake's Simulator (ports in the module docstring).

    params: the world they are made of (SystemParams); mocap: MocapSettings; hybrid, floor,
    floor_z as PayloadQuadsPlant takes them; wind: a model.wind.WindSettings (None: still
    air); ground_thrust_scales: as CompiledVehicles takes them. A hybrid plant adds the
    outputs ``cable_taut`` and ``cable_jerks`` (model/hybrid.py). ``plant`` is the PayloadQuadsPlant inside, which holds the simulated state."""

    def __init__(self, params, mocap=None, hybrid=False, floor=None, floor_z=0.0, wind=None,
                 ground_thrust_scales=None):
        super().__init__()
        # The thrust_scale the ground believes each quad has (None: the world's own).
        self._ground_scales = ground_thrust_scales
        builder = DiagramBuilder()
        plant, pid = add_plant_and_pids(builder, params, hybrid=hybrid, floor=floor,
                                        floor_z=floor_z, wind=wind)
        estimator = builder.AddNamedSystem("mocap", MocapEstimator(params,
                                                                   mocap or MocapSettings()))
        builder.Connect(plant.GetOutputPort("state"), estimator.GetInputPort("true_state"))
        builder.ExportInput(pid.GetInputPort("commands"), "commands")
        builder.ExportOutput(estimator.GetOutputPort("measured_state"), "measured_state")
        builder.ExportOutput(plant.GetOutputPort("state"), "true_state")
        builder.ExportOutput(plant.GetOutputPort("cable_tensions"), "cable_tensions")
        builder.ExportOutput(estimator.GetOutputPort("cable_stretch"), "cable_stretch")
        extra = ("cable_taut", "cable_jerks") if hybrid else ()
        for name in extra:
            builder.ExportOutput(plant.GetOutputPort(name), name)
        builder.BuildInto(self)
        self.set_name("vehicles")
        self.plant, self.mocap, self.layout, self.pid = plant, estimator, plant.layout, pid
        # Whether the air moves is fixed when built (a Wind source feeds the plant or not).
        self.windy = wind is not None and not wind.is_still()
        self._wind = self.GetSubsystemByName("wind") if self.windy else None
        # What holds and sets the simulated state (sim.simulate.FlightDiagram.physics).
        self.physics = plant
        self.contract = VehiclesContract(holds_commands=False, extra_outputs=extra)


    def SetWorld(self, context, params, truth=None):
        """Fly another world in ``context`` (this Diagram's): params (SystemParams: bodies,
        cables, onboard gains) into the plant, the PIDs and the mocap, and truth's wind
        (TruthSettings; None: still air) into the wind source. Raises ValueError naming the
        field when the world needs another structure (a wind where none was built, or none
        where one was; drag where there was none)."""
        wind = truth.wind if truth is not None else None
        windy = wind is not None and not wind.is_still()
        if windy != self.windy:
            raise ValueError("truth.wind: these vehicles were built " +
                             ("with" if self.windy else "for still air, without") +
                             " a wind source; build them for this world")
        def own(system):
            return self.GetMutableSubsystemContext(system, context)
        self.plant.SetWorld(own(self.plant), params)
        self.pid.SetGains(own(self.pid), params.quads, self._ground_scales)
        self.mocap.SetGeometry(own(self.mocap), params)
        if windy:
            self._wind.SetWind(own(self._wind), wind)
