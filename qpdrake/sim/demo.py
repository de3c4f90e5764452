"""The plant demonstration: the paper's rod released from a swinging state under hover thrust.

With level quads, hover thrust and no moments, every u_i is a constant
inertial vector, so E - sum u_i . x_i must stay constant: the run measures how
well it does (a physics check anyone can repeat) and writes plots, metrics, the
trajectory log and a 3-D replay.
"""

import json
import os
import time

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from ..model import dynamics
from ..model.plant import PayloadQuadsPlant
from .monitors import SlackCableMonitor
from ..model.presets import paper_rod_system
from .progress import Progress


def swinging_state(plant, swing_deg=15.0, twist_rate=0.4):
    """The hover state with each cable tilted by swing_deg and a little motion everywhere."""
    st = plant.HoverState()
    n = plant.n
    tilt = np.radians(swing_deg)
    for i in range(n):
        # Alternate the swing direction so the payload both sways and rocks.
        phi = (i + 0.5) * np.pi / max(n, 1)
        st.q[i] = [np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), -np.cos(tilt)]
    st.omega[:] = 0.0
    st.Omega0 = np.array([0.0, 0.0, twist_rate])
    return st


def run_release_demo(output_dir, duration=10.0, accuracy=1e-8, params=None, replay=True):
    """Simulate, then write metrics.json, trajectory.npz, demo.png and replay.html.

    Returns the metrics dict. The strip swings in a vacuum (no air drag), so its
    conserved quantity measures the integrator alone.
    """
    params = (params or paper_rod_system()).in_vacuum()
    builder = DiagramBuilder()
    plant = builder.AddSystem(PayloadQuadsPlant(params))
    plant.set_name("plant")
    source = builder.AddSystem(ConstantVectorSource(plant.HoverInput()))
    builder.Connect(source.get_output_port(), plant.get_input_port())
    period = 0.01
    state_log = LogVectorOutput(plant.GetOutputPort("state"), builder, period)
    tension_log = LogVectorOutput(plant.GetOutputPort("cable_tensions"), builder, period)
    diagram = builder.Build()

    simulator = Simulator(diagram)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta5", max_step_size=0.01,
                                         accuracy=accuracy), simulator)
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyContextFromRoot(context)
    plant.SetState(plant_context, swinging_state(plant))
    slack = SlackCableMonitor(plant, action="stop")
    progress = Progress(duration)

    def monitor(root_context):
        progress(root_context.get_time())
        return slack(root_context)

    simulator.set_monitor(monitor)
    p = params.arrays()
    u = plant.HoverInput().reshape(-1, 4)[:, :1] * np.array([[0.0, 0.0, 1.0]])

    def conserved(x):
        st = plant.layout.unpack(x)
        return dynamics.energy(p, st) - np.sum(u * dynamics.quad_positions(p, st))

    x_start = plant_context.get_continuous_state_vector().CopyToVector()
    # The energy in the oscillation (above resting hover) is the scale drift is judged on.
    swing_energy = conserved(x_start) - conserved(plant.layout.pack(plant.HoverState()))
    simulator.Initialize()
    wall = time.perf_counter()
    simulator.AdvanceTo(duration)
    progress.close()
    wall = time.perf_counter() - wall

    slog = state_log.FindLog(context)
    tlog = tension_log.FindLog(context)
    times, states = slog.sample_times(), slog.data().T
    drift = np.array([conserved(x) for x in states]) - conserved(x_start)
    L = plant.layout
    s_norm = np.linalg.norm(states[:, L["q"]].reshape(len(times), -1, 3), axis=2)
    quat_norm = np.linalg.norm(states[:, L.all_quaternions].reshape(len(times), -1, 4), axis=2)
    t_end = context.get_time()
    metrics = dict(
        scenario="rod_release_demo",
        duration_s=float(t_end),
        wall_s=wall,
        realtime_factor=float(t_end / wall) if wall > 0 else None,
        integrator="runge_kutta5",
        target_accuracy=accuracy,
        swing_energy_J=float(swing_energy),
        conserved_quantity_drift_rel=float(np.max(np.abs(drift)) / swing_energy),
        max_stored_cable_norm_error=float(np.max(np.abs(s_norm - 1))),
        max_stored_quaternion_norm_error=float(np.max(np.abs(quat_norm - 1))),
        min_tension_N=float(tlog.data().min()),
        slack_events=[dict(time_s=t, cable=i, tension_N=T) for t, i, T in slack.events],
        derivative_evaluations=int(simulator.get_integrator().get_num_derivative_evaluations()),
    )
    os.makedirs(output_dir, exist_ok=True)
    with open(os.path.join(output_dir, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=2)
    np.savez(os.path.join(output_dir, "trajectory.npz"), t=times, state=states,
             state_names=np.array(L.names()), tension_t=tlog.sample_times(),
             tension=tlog.data().T)
    _plot(os.path.join(output_dir, "demo.png"), params, L, times, states, drift / swing_energy,
          tlog.sample_times(), tlog.data().T)
    if replay:
        from .replay import write_replay_html
        write_replay_html(os.path.join(output_dir, "replay.html"), params, L, times, states)
    return metrics


def _plot(path, params, layout, times, states, drift_rel, t_tension, tension):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    p = params.arrays()
    unpacked = [layout.unpack(x) for x in states]
    x0 = np.array([s.x0 for s in unpacked])
    angles = np.degrees(np.arccos(np.clip(-np.array([s.q[:, 2] for s in unpacked]), -1, 1)))
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    ax[0, 0].plot(times, x0 - x0[0])
    ax[0, 0].set(title="payload position change", xlabel="t [s]", ylabel="m")
    ax[0, 0].legend(["e1", "e2", "e3"])
    ax[0, 1].plot(times, angles)
    ax[0, 1].set(title="cable angle from vertical", xlabel="t [s]", ylabel="deg")
    ax[0, 1].legend([f"cable {i}" for i in range(params.n)])
    ax[1, 0].plot(t_tension, tension)
    ax[1, 0].axhline(0, color="k", lw=0.5)
    ax[1, 0].set(title="cable tensions", xlabel="t [s]", ylabel="N")
    ax[1, 1].semilogy(times, np.abs(drift_rel) + 1e-17)
    ax[1, 1].set(title="|drift of E - sum u.x| / swing energy", xlabel="t [s]")
    fig.suptitle(f"{params.payload.name}, {params.n} quads, hover thrust, released swinging "
                 f"(m0 = {p['m0']*1e3:.0f} g)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
