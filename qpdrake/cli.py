"""The ``qpdrake`` command line: it parses arguments and calls the library, nothing more."""

import argparse
import json
import sys


def _positive_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def _parser():
    parser = argparse.ArgumentParser(prog="qpdrake", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="the paper's rod released swinging under hover thrust; "
                          "writes metrics.json, trajectory.npz, demo.png, replay.html")
    demo.add_argument("--output_dir", required=True, help="folder for the results")
    demo.add_argument("--duration", type=_positive_float, default=10.0,
                      help="simulated time, s (default 10)")
    demo.add_argument("--accuracy", type=_positive_float, default=1e-8,
                      help="integrator target accuracy (default 1e-8)")
    demo.add_argument("--no_replay", action="store_true", help="skip the 3-D replay HTML")
    return parser


def main(argv=None):
    args = _parser().parse_args(argv)
    if args.command == "demo":
        from .demo import run_release_demo
        print(f"qpdrake demo: simulating {args.duration:g} s ...", file=sys.stderr)
        metrics = run_release_demo(args.output_dir, duration=args.duration,
                                   accuracy=args.accuracy, replay=not args.no_replay)
        print(json.dumps(metrics, indent=2))
        print(f"wrote {args.output_dir}/metrics.json, trajectory.npz, demo.png"
              + ("" if args.no_replay else ", replay.html"), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
