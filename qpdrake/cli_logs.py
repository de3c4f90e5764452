"""The qpdrake commands on flight logs (flight.mcap, docs/outputs.md "Flight logs"), and the
``--foxglove`` option of the commands that fly; cli.py adds them (``add_parsers``,
``add_foxglove_argument``) and runs them (``run``). Like cli.py, it parses arguments and
calls the library, nothing more.

    qpdrake plot LOG.mcap --output_dir D     the plots and metrics.json of a logged flight
    qpdrake calibrate --step S --drone i ...  one calibration flight, logged (calibrate.py)
    qpdrake identify LOG.mcap ... --scenario_name S --output_dir D
                                             the model's numbers from calibration flights
                                             (identify/), as a scenario patch and report
"""

import argparse
import json
import os
import sys

from .cli_args import scenario_arguments


def _port(text):
    """An argparse type: a TCP port, 0 (any free one) to 65535."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0 to 65535, got {text!r}")
    return port


def add_foxglove_argument(parser):
    """``--foxglove [PORT]`` on a command that flies: flight.mcap's channels live."""
    from .sim.live_log import DEFAULT_PORT
    parser.add_argument("--foxglove", nargs="?", const=DEFAULT_PORT, default=None, type=_port,
                        metavar="PORT", help="serve the flight's channels live to Foxglove on "
                        f"127.0.0.1:PORT (default {DEFAULT_PORT}; off without the flag)")


def add_parsers(sub):
    """The flight-log commands, on cli._parser's subparsers ``sub``."""
    plot = sub.add_parser("plot", help="the plots and metrics.json of a logged flight "
                          "(flight.mcap, simulated or real), as qpdrake simulate writes them")
    plot.add_argument("log", metavar="LOG.mcap", help="the flight log (a run's flight.mcap)")
    plot.add_argument("--output_dir", required=True, help="folder for the plots, metrics.json "
                      "and the scenario.yaml the log carries")


    cal = sub.add_parser("calibrate", help="fly one calibration flight of a scenario (its "
                         "vehicles: simulated, hwsim or real drones) and log it for identify")
    scenario_arguments(cal)
    cal.add_argument("--step", required=True, choices=["hover", "thrust", "attitude", "yaw"],
                     help="what to excite: hover holds at three heights, thrust steps, roll "
                     "and pitch doublets, or yaw steps (docs/identification.md)")
    cal.add_argument("--drone", type=int, default=0, help="the drone excited (default 0)")
    cal.add_argument("--output_dir", required=True, help="folder for the run's files "
                     "(flight.mcap among them)")
    cal.add_argument("--quiet", action="store_true", help="no progress bar")
    ide = sub.add_parser("identify", help="estimate the model's numbers (thrust maps, "
                         "onboard loops, delay, payload mass, cable lengths, mocap noise) "
                         "with 95 %% intervals from calibration logs; write a scenario patch")
    ide.add_argument("logs", nargs="+", metavar="LOG.mcap", help="calibration flights' logs")
    scenario_arguments(ide)
    ide.add_argument("--output_dir", required=True, help="folder for patch.yaml, report.md, "
                     "estimates.json and residuals.png")


def run(args):
    """Run the flight-log command ``args.command``; None if it is not one of them."""
    command = COMMANDS.get(args.command)
    return None if command is None else command(args)


def _run_info(log):
    """A run's info (sim/run_tail.py) as its log recorded it: from its metrics (what the
    run reported beyond its logs), else from hwsim's summary, else from the logs alone."""
    from .sim.outputs import RUN_KEYS
    t = log.logs["true_state"][0]
    duration = float(t[-1]) if len(t) else 0.0
    if log.metrics is not None:
        m = log.metrics
        info = dict(duration_s=m["duration_s"], wall_s=m["wall_s"], crashed=m["crashed"],
                    crash_reason=m["crash_reason"], crash_time_s=m["crash_time_s"])
        info.update({k: m[k] for k in RUN_KEYS if k in m})
        return info
    summary = json.loads(log.records["hwsim"]["json"]) if "hwsim" in log.records else {}
    return dict(duration_s=summary.get("flight_s", duration), wall_s=duration,
                crashed=summary.get("crashed", False),
                crash_reason=summary.get("crash_reason"),
                crash_time_s=summary.get("crash_time_s"))


def _scenario(text, folder):
    """The Scenario of a log's scenario text, loaded as ``qpdrake simulate --scenario_file``
    loads it (written to folder/scenario.yaml: the log's scenario, to fly again)."""
    from pydrake.common.yaml import yaml_load
    from .scenario import ScenarioError, load_scenario
    try:
        names = list(yaml_load(data=text) or {})
    except RuntimeError as e:
        raise ScenarioError(f"the log's scenario.yaml is not valid YAML: {e}") from None
    if len(names) != 1:
        raise ScenarioError(f"the log's scenario.yaml names {len(names)} scenarios, not one")
    path = os.path.join(folder, "scenario.yaml")
    with open(path, "w") as f:
        f.write(text)
    return load_scenario(path, names[0])


def plot_log(path, folder):
    """The plots and metrics.json of the flight log ``path`` into ``folder`` (what ``qpdrake
    simulate`` writes of them, by the same code: sim.outputs.judge_and_plot); returns the
    metrics. ValueError (a ScenarioError among them) for a log that cannot be plotted."""
    from .model.state import StateLayout
    from .resolve import resolve
    from .sim.logs import read_flight_log
    from .sim.outputs import judge_and_plot
    log = read_flight_log(path)
    if log.scenario_text is None:
        raise ValueError(f"{path}: the log carries no scenario.yaml (its world and settings)")
    os.makedirs(folder, exist_ok=True)
    setup = resolve(_scenario(log.scenario_text, folder))
    sc = setup.scenario
    layout = StateLayout(setup.n, json.loads(log.metadata.get("quad_attitudes", "true")))
    if layout.names() != log.state_names:
        raise ValueError(f"{path}: its states ({len(log.state_names)}) are not the layout of "
                         f"its scenario's {setup.n} quads ({layout.size})")
    metrics = judge_and_plot(folder, setup.world, layout, log.logs, _run_info(log),
                             log.metadata.get("scenario"), sc.simulation.floor_z,
                             sc.envelope if sc.envelope.enabled else None)
    # What the run said beyond its logs and its judgement (the diagram's note, say).
    for key, value in (log.metrics or {}).items():
        metrics.setdefault(key, value)
    with open(os.path.join(folder, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=2)
    return metrics


def _plot(args):
    try:
        metrics = plot_log(args.log, args.output_dir)
    except ValueError as e:
        print(f"qpdrake plot: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"qpdrake plot: --output_dir: cannot write {args.output_dir!r} ({e.strerror})",
              file=sys.stderr)
        return 1
    print(json.dumps(metrics, indent=2))
    print(f"wrote {args.output_dir}/ (metrics.json, positions.png, errors.png, attitudes.png, "
          f"path3d.png, tensions.png, scenario.yaml)", file=sys.stderr)
    return 0


def _calibrate(args):
    from .calibrate import calibration_scenario
    from .cli_args import load as _load
    from .flight import fly, write_outputs
    from .resolve import prepare
    from .scenario import ScenarioError
    try:
        scenario = calibration_scenario(_load(args), args.step, args.drone)
        setup = prepare(scenario)
    except (ScenarioError, ValueError) as e:
        print(f"qpdrake calibrate: {e}", file=sys.stderr)
        return 2
    ex = scenario.excitation
    print(f"qpdrake calibrate: {args.step} on drone {args.drone}: excitation from "
          f"{ex.start_s:g} s for {ex.duration_s():g} s of the pilot's clock, "
          f"{scenario.simulation.duration:g} s in all", file=sys.stderr)
    try:
        flight, logs, info = fly(setup, progress=not args.quiet)
    except (RuntimeError, ValueError) as e:       # incl. the link's errors
        print(f"qpdrake calibrate: {e}", file=sys.stderr)
        return 1
    name = f"{args.scenario_name or 'scenario'}_calibrate_{args.step}_{args.drone}"
    try:
        metrics, _ = write_outputs(args.output_dir, scenario, name, flight, logs, info,
                                   replay=False)
    except OSError as e:
        print(f"qpdrake calibrate: --output_dir: cannot write {args.output_dir!r} "
              f"({e.strerror})", file=sys.stderr)
        return 1
    if metrics["crashed"]:
        print(f"qpdrake calibrate: the flight crashed ({metrics['crash_reason']}); identify "
              "will not use it", file=sys.stderr)
        return 1
    print(f"wrote {args.output_dir}/flight.mcap (and the run's files); next: qpdrake identify "
          f"{args.output_dir}/flight.mcap ...", file=sys.stderr)
    return 0


def _identify(args):
    from .cli_args import load as _load
    from .identify.flights import identify_logs
    from .identify.patch import write_identification
    from .scenario import ScenarioError
    try:
        scenario = _load(args)
        result, params = identify_logs(args.logs, scenario)
    except (ScenarioError, ValueError) as e:
        print(f"qpdrake identify: {e}", file=sys.stderr)
        return 2
    try:
        patch = write_identification(args.output_dir, result, params, scenario.gain_design,
                                     args.logs, scenario.mocap.rate_hz)
    except OSError as e:
        print(f"qpdrake identify: --output_dir: cannot write {args.output_dir!r} "
              f"({e.strerror})", file=sys.stderr)
        return 1
    for name, e in sorted(result.pooled.items()):
        print(f"  {e}")
    for w in result.warnings:
        print(f"qpdrake identify: warning: {w}", file=sys.stderr)
    print(json.dumps(patch))
    print(f"wrote {args.output_dir}/ (patch.yaml, report.md, estimates.json, residuals.png); "
          "redesign with --scenario_text \"$(cat patch.yaml)\"", file=sys.stderr)
    return 0


# Each flight-log command's function (args -> exit status).
COMMANDS = {"plot": _plot, "calibrate": _calibrate, "identify": _identify}
