"""The qpdrake command line: it parses arguments and calls the library, nothing more
(what a user reads is DESCRIPTION and each command's help)."""

import argparse
import json
import sys

from .cli_args import load as _load
from .cli_args import scenario_arguments as _scenario_arguments


def _positive(kind, noun):
    """An argparse type: text read as ``kind`` (int or float) and checked to be > 0."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {noun}, got {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
        return value
    return parse


_positive_int = _positive(int, "a whole number")
_positive_float = _positive(float, "a number")


DESCRIPTION = """\
Several quadcopters carrying one cable-suspended payload: the leader flown by a person
(or a pilot model), the followers on PAC + CAC. Simulate a scenario, design and verify
the followers' gains, fly the leader yourself, or fly real drones over signed MAVLink
with the same diagram."""

EPILOG = """\
examples:
  qpdrake scenarios                                    list the scenarios you can fly
  qpdrake simulate --scenario_name two_quad_rod --output_dir out/rod
  qpdrake linearize --scenario_name three_quad_triangle
  qpdrake fly --scenario_name two_quad_rod --input keyboard
  qpdrake sweep --scenario_name two_quad_rod_airborne --sweep_name rod_robustness --output_dir out/sweep

'qpdrake COMMAND --help' tells more about each command; the README and docs/ the rest."""


def _parser():
    from . import __version__
    from .cli_logs import add_foxglove_argument, add_parsers
    parser = argparse.ArgumentParser(prog="qpdrake", description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"qpdrake {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    scen = sub.add_parser("scenarios", help="list the scenarios of a scenario file, with their "
                          "descriptions")
    scen.add_argument("--scenario_file", default=None,
                      help="scenario YAML (default: the packaged paper.yaml)")
    demo = sub.add_parser("demo", help="the paper's rod released swinging under hover thrust; "
                          "writes metrics.json, trajectory.npz, demo.png, replay.html")
    demo.add_argument("--output_dir", required=True, help="folder for the results")
    demo.add_argument("--duration", type=_positive_float, default=10.0,
                      help="simulated time, s (default 10)")
    demo.add_argument("--accuracy", type=_positive_float, default=1e-8,
                      help="integrator target accuracy (default 1e-8)")
    demo.add_argument("--no_replay", action="store_true", help="skip the 3-D replay HTML")

    lin = sub.add_parser("linearize", help="linearize a scenario at hover, design or load the "
                         "PAC/CAC gains, verify the full closed loop")
    _scenario_arguments(lin)
    lin.add_argument("--json", action="store_true", help="print the report as JSON")
    lin.add_argument("--margin", type=_positive_float, default=0.1,
                     help="required stability margin, 1/s (default 0.1)")
    lin.add_argument("--hover_headroom", type=_positive_float, default=None,
                     help="thrust ratio over hover each drone must keep under the ground's "
                          "clamp (hardware.max_thrust_fraction); default 1.25 "
                          "(model/hover.py HOVER_HEADROOM)")
    lin.add_argument("--save_scenario", metavar="FILE",
                     help="write the scenario with its gains filled in, to rerun exactly")

    sim = sub.add_parser("simulate", help="fly a scenario (pilot model or recorded input on the "
                         "leader, PAC/CAC on the followers) and write metrics, logs, plots, "
                         "a 3-D replay and the block diagram")
    _scenario_arguments(sim)
    sim.add_argument("--output_dir", required=True, help="folder for the results")
    sim.add_argument("--no_replay", action="store_true", help="skip the 3-D replay HTML")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    add_foxglove_argument(sim)

    sw = sub.add_parser("sweep", help="fly a scenario many times against a perturbed world "
                        "(a sweep file's samples) on Dask; writes runs.parquet and report.md")
    _scenario_arguments(sw)
    sw.add_argument("--sweep_file", default=None,
                    help="sweep YAML (default: the packaged sweeps.yaml, diagrams/sweeps.yaml "
                    "in the repository)")
    sw.add_argument("--sweep_name", required=True, help="which named sweep in the file")
    sw.add_argument("--sweep_text", default=None,
                    help="YAML applied on top of the sweep, e.g. '{samples: 20}'")
    sw.add_argument("--output_dir", required=True,
                    help="folder for runs.parquet, report.md and plots; rerun into the same "
                    "folder to finish an interrupted sweep")
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    where.add_argument("--workers", type=_positive_int, default=None,
                       help="worker processes of the local cluster (default: one per core)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")

    hw = sub.add_parser("hwsim", help="the realtime hardware simulator: the plant and each "
                        "drone's firmware behind the same signed MAVLink as real drones and mocap")
    _scenario_arguments(hw)
    hw.add_argument("--duration", type=_positive_float, default=3600.0,
                    help="seconds of flight before it stops (default 3600)")
    hw.add_argument("--output_dir", default=None,
                    help="write hwsim.json and hwsim_trajectory.npz here at the end")
    hw.add_argument("--cut_link", action="append", default=[], metavar="DRONE@SECONDS[:telemetry]",
                    help="cut drone DRONE's link (or 'mocap') at that flight time; repeatable")
    hw.add_argument("--attacks_hz", type=float, default=0.0,
                    help="also send hostile datagrams (unsigned, wrong key, replayed, foreign "
                    "address) at this rate, for security rehearsals")
    hw.add_argument("--meshcat", action="store_true", help="live Meshcat view (URL printed)")

    fly = sub.add_parser("fly", help="fly the leader yourself in realtime (gamepad, keyboard, or "
                         "a replayed recording), with a live 3-D view; records your sticks")
    _scenario_arguments(fly)
    fly.add_argument("--input", nargs="+", default=["gamepad"], metavar="KIND",
                     help="gamepad (default), keyboard, or replay FILE")
    fly.add_argument("--profile", default=None,
                     help="gamepad profile YAML (default: mode 2, hardware/gamepad_mode2.yaml)")
    fly.add_argument("--duration", type=_positive_float, default=300.0,
                     help="longest flight, s (default 300; q or Ctrl-C ends it sooner)")
    fly.add_argument("--output_dir", default="out/fly", help="folder for the results and "
                     "sticks.csv (default out/fly)")
    fly.add_argument("--no_meshcat", action="store_true", help="no live 3-D view")
    add_foxglove_argument(fly)

    pb = sub.add_parser("pluto-bridge", help="drive PlutoX drones over MSP/TCP from the ground's "
                        "signed MAVLink (one bridge per drone, all in this process)")
    _scenario_arguments(pb)
    pb.add_argument("--drone", type=int, action="append", default=None, metavar="I",
                    help="bridge only quad I (repeatable; default: every quad)")
    pb.add_argument("--duration", type=_positive_float, default=None,
                    help="stop after this many seconds (default: until Ctrl-C)")
    pb.add_argument("--output_dir", default=None, help="write pluto_bridge.json here at the end")

    cb = sub.add_parser("crazyflie-bridge", help="drive Crazyflies over cflib (radio or UDP) from "
                        "the ground's signed MAVLink (one bridge per drone, all in this process)")
    _scenario_arguments(cb)
    cb.add_argument("--drone", type=int, action="append", default=None, metavar="I",
                    help="bridge only quad I (repeatable; default: every quad)")
    cb.add_argument("--duration", type=_positive_float, default=None,
                    help="stop after this many seconds, landing first (default: until Ctrl-C)")
    cb.add_argument("--output_dir", default=None, help="write crazyflie_bridge.json here")
    cb.add_argument("--cache_dir", default="~/.cache/qpdrake/cflib",
                    help="cflib's TOC cache, created if missing (default %(default)s)")

    mb = sub.add_parser("mocap-bridge", help="poses from the motion capture (motioncapture "
                        "package) to the ground as signed ATT_POS_MOCAP")
    _scenario_arguments(mb)
    mb.add_argument("--config", required=True,
                    help="mocap YAML: backend, server, rigid-body names (hardware/mocap.example.yaml)")
    mb.add_argument("--duration", type=_positive_float, default=None,
                    help="stop after this many seconds (default: until Ctrl-C)")
    mb.add_argument("--output_dir", default=None, help="write mocap_bridge.json here at the end")

    dg = sub.add_parser("diagram", help="draw a scenario's flight Diagram as it is built "
                        "(Graphviz); docs/architecture.md shows diagrams/flight_*.svg drawn so")
    _scenario_arguments(dg)
    dg.add_argument("--output", required=True, metavar="FILE.svg",
                    help="the picture to write (FILE.dot beside it when Graphviz is missing)")

    key = sub.add_parser("keygen", help="create a new MAVLink signing key file (mode 600)")
    key.add_argument("file", help="where to write it (must not exist; keep it out of the repo)")
    add_parsers(sub)                     # the flight-log commands (cli_logs.py)
    return parser


def _print_report(report):
    def eigs(pairs, k=None):
        pairs = pairs[:k] if k else pairs
        return ", ".join(f"{re:+.4g}{im:+.4g}j" for re, im in pairs)
    print(f"quads: {report['n']}, PAC/CAC {'on' if report['pac_cac'] else 'off'}, "
          f"gains from {report['gain_source']}")
    print(f"open loop (design model), rightmost: {eigs(report['open_loop_eigenvalues'], 6)}")
    print(f"full closed loop, rightmost (controllable part): "
          f"{eigs(report['closed_loop_controllable_eigenvalues'], 6)}")
    print(f"spectral abscissa: {report['spectral_abscissa']:.4g} 1/s "
          f"(required below {-report['margin']:.3g}): "
          f"{'VERIFIED' if report['verified'] else 'NOT asymptotically stable'}")
    slow = report["slowest_oscillatory_mode"]
    if slow:
        print(f"slowest oscillatory mode: {slow['eigenvalue'][0]:.4g} +- {slow['eigenvalue'][1]:.4g}j,"
              f" damping ratio {slow['damping_ratio']:.3f}")
    robust = report.get("design", {}).get("robust")
    if robust:
        delays = sorted({m["delay_s"] for m in robust["models"]})
        worst = max(robust["models"], key=lambda m: m["spectral_abscissa"])
        print(f"designed on {len(robust['models'])} models at once (delays "
              f"{', '.join(f'{1000 * d:g}' for d in delays)} ms, each with the payload mass "
              f"and the cable lengths off by +-{100 * robust['robust_spread']:g} %): every one "
              f"Hurwitz, the slowest "
              f"{worst['spectral_abscissa']:.4g} 1/s ({worst['label']})")
    for m in report["uncontrollable_modes"]:
        print(f"uncontrollable (excluded): {eigs(m['eigenvalues'])} in "
              f"{', '.join(m['coordinates'])}: {m['reason']}")
    for m in report["failing_modes"]:
        re, im = m["eigenvalue"]
        print(f"failing mode {re:+.4g}{im:+.4g}j in {m['main_coordinates']}")


def _scenarios(args):
    from .scenario import DEFAULT_SCENARIO_FILE, ScenarioError, describe_scenarios
    path = args.scenario_file or DEFAULT_SCENARIO_FILE
    try:
        entries = describe_scenarios(path)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"scenarios in {path}:")
    width = max((len(name) for name, _ in entries), default=0)
    for name, description in entries:
        print(f"  {name:<{width}}  {description or '(no description)'}")
    return 0


def main(argv=None):
    args = _parser().parse_args(argv)
    from .cli_logs import run
    status = run(args)
    if status is not None:
        return status
    if args.command == "scenarios":
        return _scenarios(args)
    if args.command == "linearize":
        return _linearize(args)
    if args.command == "simulate":
        return _simulate(args)
    if args.command == "sweep":
        from .sweep.main import sweep_command
        return sweep_command(args)
    if args.command == "hwsim":
        return _hwsim(args)
    if args.command == "fly":
        return _fly(args)
    if args.command == "pluto-bridge":
        return _pluto_bridge(args)
    if args.command == "crazyflie-bridge":
        return _crazyflie_bridge(args)
    if args.command == "mocap-bridge":
        return _mocap_bridge(args)
    if args.command == "diagram":
        return _diagram(args)
    if args.command == "keygen":
        from .link.mavwire import write_key
        try:
            write_key(args.file)
        except OSError as e:
            print(f"qpdrake keygen: cannot create {args.file!r}: {e.strerror}", file=sys.stderr)
            return 1
        print(f"wrote a new signing key to {args.file} (mode 600); name it in the scenario's "
              "hardware.key_file", file=sys.stderr)
        return 0
    if args.command == "demo":
        from .sim.demo import run_release_demo
        print(f"qpdrake demo: simulating {args.duration:g} s ...", file=sys.stderr)
        metrics = run_release_demo(args.output_dir, duration=args.duration,
                                   accuracy=args.accuracy, replay=not args.no_replay)
        print(json.dumps(metrics, indent=2))
        print(f"wrote {args.output_dir}/metrics.json, trajectory.npz, demo.png"
              + ("" if args.no_replay else ", replay.html"), file=sys.stderr)
    return 0


def _load_or_report(args):
    """(FlightSetup, None): the scenario loaded and resolved once (qpdrake.resolve), or
    (None, 2) after printing what is wrong with it."""
    from .resolve import resolve
    from .scenario import ScenarioError
    try:
        return resolve(_load(args)), None
    except ScenarioError as e:
        print(f"qpdrake {args.command}: {e}", file=sys.stderr)
        return None, 2


def _simulate(args):
    from .flight import write_outputs
    from .live_flight import fly_viewed
    from .resolve import design_gains
    setup, status = _load_or_report(args)
    if setup is None:
        return status
    scenario = setup.scenario
    name = args.scenario_name or "scenario"
    print(f"qpdrake simulate: {name}, {scenario.simulation.duration:g} s", file=sys.stderr)
    try:
        flight, logs, info = fly_viewed(design_gains(setup), args.foxglove, not args.quiet)
    except (RuntimeError, ValueError) as e:       # incl. LinkError, LinkConfigError
        print(f"qpdrake simulate: {e}", file=sys.stderr)
        return 1
    try:
        metrics, note = write_outputs(args.output_dir, scenario, name, flight, logs, info,
                                      replay=not args.no_replay)
    except OSError as e:
        print(f"qpdrake simulate: --output_dir: cannot write {args.output_dir!r} ({e.strerror})",
              file=sys.stderr)
        return 1
    if note:
        print(f"qpdrake simulate: {note}", file=sys.stderr)
    print(json.dumps(metrics, indent=2))
    print(f"wrote {args.output_dir}/ (metrics.json, trajectory.npz, flight.mcap, *.png, "
          f"{'' if args.no_replay else 'replay.html, '}diagram, scenario.yaml)", file=sys.stderr)
    return 0


def _fly(args):
    from .live_flight import fly_live
    from .pilot.gamepad import GamepadError
    from .pilot.human_input import RecordedInputError
    from .pilot.sticks import StickProfileError, load_stick_profile
    setup, status = _load_or_report(args)
    if setup is None:
        return status
    scenario = setup.scenario
    kind, rest = args.input[0], args.input[1:]
    if kind not in ("gamepad", "keyboard", "replay") or (kind == "replay") != (len(rest) == 1) \
            or (kind != "replay" and rest):
        print(f"qpdrake fly: --input: expected 'gamepad', 'keyboard' or 'replay FILE', got "
              f"{' '.join(args.input)!r}", file=sys.stderr)
        return 2
    try:
        profile = load_stick_profile(args.profile) if args.profile else None
        if kind == "keyboard":
            print("qpdrake fly: keys w/s forward/back, a/d left/right, r/f up/down (0.1 m/s a "
                  "press), c stop, q quit" + ("; t take off, l land" if scenario.phases.enabled
                                                     else "") + ("; x or space: EMERGENCY STOP"
                                               if scenario.vehicles == "hardware" else ""),
                  file=sys.stderr)
        metrics, info, _ = fly_live(setup, kind, args.output_dir,
                                    replay_file=rest[0] if rest else None, profile=profile,
                                    duration=args.duration, meshcat=not args.no_meshcat,
                                    scenario_name=args.scenario_name or "fly",
                                    foxglove=args.foxglove)
    except (GamepadError, StickProfileError, RecordedInputError, RuntimeError,
            ValueError) as e:
        print(f"qpdrake fly: {e}", file=sys.stderr)
        return 1
    print(json.dumps({k: metrics[k] for k in ("duration_s", "max_cable_error",
                                              "max_payload_error", "crashed", "crash_reason",
                                              "stopped_by")}, indent=2))
    print(f"wrote {args.output_dir}/ (sticks.csv: replay with qpdrake simulate --scenario_text "
          f"\"{{pilot: {{kind: recorded, recorded_file: {args.output_dir}/sticks.csv}}}}\")",
          file=sys.stderr)
    return 0


def _hwsim(args):
    from .hwsim.server import parse_cut, serve
    from .link.mavwire import LinkConfigError
    setup, status = _load_or_report(args)
    if setup is None:
        return status
    scenario = setup.scenario
    try:
        cuts = [parse_cut(c) for c in args.cut_link]
        if not args.attacks_hz >= 0:
            raise ValueError(f"--attacks_hz: must be >= 0, got {args.attacks_hz}")
        summary = serve(scenario, args.duration, args.output_dir, cuts, args.attacks_hz,
                        args.meshcat)
    except (LinkConfigError, ValueError) as e:
        print(f"qpdrake hwsim: {e}", file=sys.stderr)
        return 2
    return 1 if summary["crashed"] else 0


def _pluto_bridge(args):
    import math
    from .bridges.pluto_bridge import make_bridges, run
    setup, status = _load_or_report(args)
    if setup is None:
        return status
    scenario = setup.scenario
    try:
        bridges = make_bridges(scenario, args.drone)
    except (ValueError, OSError) as e:
        print(f"qpdrake pluto-bridge: {e}", file=sys.stderr)
        return 2
    try:
        summary = run(bridges, args.duration or math.inf, args.output_dir,
                      priority=scenario.hardware.realtime_priority)
    finally:
        for b in bridges:
            b.close()
    for d in summary["drones"]:
        print(f"pluto-bridge: drone {d['drone']}: {d['rc_frames_sent']} stick frames at "
              f"{d['rc_rate_hz'] or 0:.1f} Hz, {d['tcp_drops']} TCP drops, "
              f"{d['tcp_connects']} connects", file=sys.stderr)
    return 0


def _crazyflie_bridge(args):
    """``qpdrake crazyflie-bridge`` (bridges/crazyflie_bridge.py ``serve``)."""
    from .bridges.crazyflie_bridge import serve
    setup, status = _load_or_report(args)
    return status if setup is None else serve(setup.scenario, args.drone, args.duration,
                                              args.output_dir, args.cache_dir)


def _mocap_bridge(args):
    import math
    from .bridges.mocap_bridge import MocapError, load_mocap_config, serve
    setup, status = _load_or_report(args)
    if setup is None:
        return status
    scenario = setup.scenario
    try:
        config = load_mocap_config(args.config, setup.n)
        summary = serve(scenario, config, args.duration or math.inf, args.output_dir)
    except (MocapError, ValueError, OSError) as e:
        print(f"qpdrake mocap-bridge: {e}", file=sys.stderr)
        return 2
    print(f"mocap-bridge: {summary['frames']} frames from {summary['source']}; "
          f"{len(summary['stale_periods'])} stale periods", file=sys.stderr)
    return 0


def _diagram(args):
    from .flight import build_diagram
    from .resolve import design_gains
    from .sim.outputs import draw_diagram
    setup, status = _load_or_report(args)
    if setup is None:
        return status
    try:
        note = draw_diagram(build_diagram(design_gains(setup)).diagram, args.output)
    except OSError as e:
        print(f"qpdrake diagram: --output: cannot write {args.output!r} ({e.strerror})",
              file=sys.stderr)
        return 1
    if note:
        print(f"qpdrake diagram: {note}", file=sys.stderr)
        return 1
    print(f"wrote {args.output}", file=sys.stderr)
    return 0


def _linearize(args):
    from .design.analysis import analyze_scenario
    from .resolve import design_gains
    from .scenario import dump_scenario, with_gains
    setup, status = _load_or_report(args)
    if setup is None:
        return status
    scenario = setup.scenario
    from .model.hover import HOVER_HEADROOM, hover_headroom_refusal
    refused = hover_headroom_refusal(setup.nominal, setup.scenario.hardware.max_thrust_fraction,
                                     args.hover_headroom or HOVER_HEADROOM)
    if refused:
        print(f"qpdrake linearize: {refused}", file=sys.stderr)
        return 1
    try:
        setup = design_gains(setup)
        report, gains = analyze_scenario(setup, margin=args.margin), setup.gains
    except (RuntimeError, ValueError) as e:
        print(f"qpdrake linearize: {e}", file=sys.stderr)
        return 1
    if args.save_scenario:
        with open(args.save_scenario, "w") as f:
            f.write(dump_scenario(with_gains(scenario, gains), args.scenario_name or "scenario"))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_report(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
