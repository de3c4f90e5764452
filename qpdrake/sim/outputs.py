"""Everything ``qpdrake simulate`` writes into its output folder (docs/outputs.md)."""

import json
import os
import shutil
import subprocess

import numpy as np

from ..model.switches import JERK_FIELDS
from ..model.linalg import vee
from .metrics import flight_metrics, performance


def draw_diagram(diagram, path):
    """``path`` (.svg) drawn from the built Diagram through Graphviz's ``dot`` (two levels
    deep, so the vehicles' and the followers' blocks show); returns None, or a note when
    ``dot`` is missing or fails. The .dot text is written beside it either way."""
    dot_path = os.path.splitext(path)[0] + ".dot"
    with open(dot_path, "w") as f:
        f.write(diagram.GetGraphvizString(max_depth=2))
    dot_name, svg_name = os.path.basename(dot_path), os.path.basename(path)
    if shutil.which("dot") is None:
        return (f"Graphviz 'dot' not found: wrote {dot_name} only (install Debian's graphviz "
                f"for {svg_name})")
    result = subprocess.run(["dot", "-Tsvg", dot_path, "-o", path], capture_output=True,
                            text=True, timeout=60)
    if result.returncode != 0:
        return f"dot failed ({result.stderr.strip()[:200]}): wrote {dot_name} only"
    return None


def write_diagram_picture(diagram, folder):
    """diagram.svg through Graphviz's ``dot``; diagram.dot (with a message) when it is missing."""
    return draw_diagram(diagram, os.path.join(folder, "diagram.svg"))


def _plots(folder, params, layout, logs):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t, X = logs["true_state"]
    modes = logs["cable_taut"][1] if "cable_taut" in logs else None
    psi_q, psi_R, xq, _ = performance(layout, params, X, modes)
    states = [layout.unpack(x, None if modes is None else modes[k]) for k, x in enumerate(X)]
    n = params.n
    names = ["leader"] + [f"follower {i}" for i in range(1, n)]
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    for k, axis in enumerate("e1 e2 e3".split()):
        for i in range(n):
            ax[k].plot(t, xq[:, i, k], label=names[i], ls="-" if i == 0 else "--")
        ax[k].set_ylabel(f"{axis} [m]")
    ax[0].legend(ncol=min(n, 4))
    ax[0].set_title("quad positions: leader and followers")
    ax[2].set_xlabel("t [s]")
    fig.savefig(os.path.join(folder, "positions.png"), dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    for i in range(n):
        ax[0].plot(t, psi_q[:, i], label=f"cable {i}")
    ax[0].set(ylabel="Psi_q", title="cable attitude error Psi_q = 1 - q_d . q")
    ax[0].legend(ncol=min(n, 4))
    ax[1].plot(t, psi_R)
    ax[1].set(ylabel="Psi_R0", xlabel="t [s]", title="payload attitude error Psi_R0")
    fig.savefig(os.path.join(folder, "errors.png"), dpi=100)
    plt.close(fig)

    angles = [np.degrees(np.arccos(np.clip(-st.q[:, 2], -1, 1))) for st in states]
    e_R = [0.5 * vee(st.R0 - st.R0.T) for st in states]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    ax[0].plot(t, np.degrees(np.array(e_R)))
    ax[0].set(ylabel="deg", title="payload attitude error e_R0")
    ax[0].legend(["roll", "pitch", "yaw"])
    ax[1].plot(t, np.array(angles))
    ax[1].set(ylabel="deg", xlabel="t [s]", title="cable angle from vertical")
    ax[1].legend([f"cable {i}" for i in range(n)], ncol=min(n, 4))
    fig.savefig(os.path.join(folder, "attitudes.png"), dpi=100)
    plt.close(fig)

    x0 = np.array([st.x0 for st in states])
    fig = plt.figure(figsize=(7, 6), constrained_layout=True)
    ax3 = fig.add_subplot(projection="3d")
    ax3.plot(*x0.T, label="payload")
    ax3.plot(*xq[:, 0].T, label="leader", ls="--")
    ax3.set(xlabel="e1 [m]", ylabel="e2 [m]", zlabel="e3 [m]", title="payload path")
    ax3.legend()
    fig.savefig(os.path.join(folder, "path3d.png"), dpi=100)
    plt.close(fig)
    _tension_plot(plt, folder, n, logs)


def _tension_plot(plt, folder, n, logs):
    """tensions.png: each cable's tension over time; where cables go slack (hybrid cables),
    the slack spans shaded and each jerk taut marked, so a lift-off reads at a glance."""
    t_T, T = logs["tension"]
    fig, ax = plt.subplots(1, 1, figsize=(9, 4), constrained_layout=True)
    lines = ax.plot(t_T, T)
    if "cable_taut" in logs:
        t_m, modes = logs["cable_taut"]
        for i, line in enumerate(lines):
            slack = modes[:, i] < 0.5
            if slack.any():
                ax.fill_between(t_m, 0, 1, where=slack, color=line.get_color(), alpha=0.15,
                                transform=ax.get_xaxis_transform(), step="post")
        if "cable_jerks" in logs:
            t_j, jerks = logs["cable_jerks"]
            counts = jerks[:, 0::JERK_FIELDS]
            for i, line in enumerate(lines):
                at = t_j[1:][np.diff(counts[:, i]) > 0]
                ax.plot(at, np.zeros_like(at), "v", color=line.get_color(), ms=6)
    if "phase" in logs:
        # Where each phase of take-off and landing begins (control.phases).
        from ..control.phases import PHASE_NAMES
        t_p, phase = logs["phase"]
        code = phase[:, 0].round().astype(int)
        for k in np.flatnonzero(np.diff(code)) + 1:
            ax.axvline(t_p[k], color="0.6", lw=0.8, ls=":")
            ax.text(t_p[k], 1.0, " " + PHASE_NAMES[code[k]], rotation=90, va="top", fontsize=7,
                    color="0.4", transform=ax.get_xaxis_transform())
    ax.set(xlabel="t [s]", ylabel="T [N]",
           title="cable tensions (shaded: slack; triangles: jerks taut; dotted: phases)")
    ax.legend([f"cable {i}" for i in range(n)], ncol=min(n, 4))
    fig.savefig(os.path.join(folder, "tensions.png"), dpi=100)
    plt.close(fig)


# What a run reports beyond its logs, copied into metrics.json (phase_events: take-off and
# landing; the rest: hardware only).
RUN_KEYS = ("phase_events", "preflight_wall_s", "link", "safety_events", "safety_log",
            "kernels_compiled_in_flight")


def judge_and_plot(folder, params, layout, logs, info, scenario_name, floor_z=0.0,
                   envelope=None):
    """metrics.json's content (docs/outputs.md) from a flight's ``logs`` and its run
    ``info`` (sim/run_tail.py), and its plots written into ``folder``: what ``qpdrake
    simulate`` and ``qpdrake plot`` (a flight.mcap read back) both write. params: the world
    it is judged on; floor_z, envelope: as in sim.metrics.flight_metrics."""
    metrics = flight_metrics(layout, params, logs, info, floor_z, envelope)
    metrics["scenario"] = scenario_name
    for key in RUN_KEYS:
        if key in info:
            metrics[key] = info[key]
    _plots(folder, params, layout, logs)
    return metrics


def write_outputs(folder, scenario_name, flight, logs, info, replay=True, scenario_text=None):
    """Write metrics.json, trajectory.npz, the plots, replay.html, the diagram and
    flight.mcap (sim/flight_log.py; ``scenario_text``, the scenario as run, attached to it)
    into ``folder``; returns (metrics dict, a note on the diagram picture or None). The
    scenario itself is written one layer up (flight.write_outputs)."""
    os.makedirs(folder, exist_ok=True)
    layout = flight.layout
    metrics = judge_and_plot(folder, flight.params, layout, logs, info, scenario_name,
                             flight.floor_z, flight.envelope)
    t, X = logs["true_state"]
    modes = logs["cable_taut"][1] if "cable_taut" in logs else None
    psi_q, psi_R, _, _ = performance(layout, flight.params, X, modes)
    arrays = dict(t=t, true_state=X, state_names=np.array(layout.names()), psi_q=psi_q,
                  psi_R0=psi_R)
    for name in ("measured_state", "tension", "commands", "link_health", "cable_taut",
                 "cable_jerks", "phase"):
        # link_health: on hardware only; cable_*: hybrid cables; phase: take-off and landing
        if name in logs:
            arrays[f"{name}_t"], arrays[name] = logs[name]
    health = flight.vehicles.health_names() if "link_health" in logs else None
    if health is not None:
        arrays["link_health_names"] = np.array(health)
    np.savez(os.path.join(folder, "trajectory.npz"), **arrays)
    if replay:
        from .replay import write_replay_html
        write_replay_html(os.path.join(folder, "replay.html"), flight.params, layout, t, X,
                          modes=modes)
    message = write_diagram_picture(flight.diagram, folder)
    if message:
        metrics["diagram_note"] = message
    with open(os.path.join(folder, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=2)
    from .flight_log import write_flight_log
    # The hardware's records of what came in (link/ground.py), when it flew.
    records = {k: info[k] for k in ("mocap_frames", "telemetry") if k in info}
    write_flight_log(os.path.join(folder, "flight.mcap"), flight.params, layout, logs,
                     scenario_text=scenario_text, scenario_name=scenario_name,
                     metrics=metrics, start_unix_s=info.get("start_unix_s"),
                     health_names=health, records=records)
    return metrics, message
