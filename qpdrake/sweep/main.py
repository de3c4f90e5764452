"""``qpdrake sweep``: load the sweep, run it (sweep.run), write its report (sweep.report)."""

import importlib.resources
import json
import os
import sys

from .run import SweepRunError, rerun_command, run_sweep
from .spec import SweepError, load_sweep

# The shipped sweeps, inside the package (diagrams/sweeps.yaml in the repository links here).
DEFAULT_SWEEP_FILE = str(importlib.resources.files("qpdrake").joinpath("scenarios",
                                                                   "sweeps.yaml"))


def sweep_command(args):
    """Run the CLI's sweep; returns the exit code (0 done, 1 the sweep failed to run, 2 bad
    arguments), the message naming what was wrong."""
    from ..resolve import resolve
    from ..scenario import DEFAULT_SCENARIO_FILE, ScenarioError, load_scenario
    from .report import write_report
    scenario_file = args.scenario_file or DEFAULT_SCENARIO_FILE
    sweep_file = args.sweep_file or DEFAULT_SWEEP_FILE
    try:
        spec = load_sweep(sweep_file, args.sweep_name, args.sweep_text)
        # The nominal scenario must load; a sample's own errors are its rows.
        nominal = resolve(load_scenario(scenario_file, args.scenario_name,
                                        args.scenario_text)).scenario
    except (SweepError, ScenarioError) as e:
        print(f"qpdrake sweep: {e}", file=sys.stderr)
        return 2
    print(f"qpdrake sweep: {spec.name}, {spec.size} flights of {args.scenario_name} "
          f"({', '.join(p.path for p in spec.parameters)})", file=sys.stderr)
    try:
        rows = run_sweep(args.output_dir, scenario_file, args.scenario_name, spec,
                         scenario_text=args.scenario_text, scheduler=args.scheduler,
                         workers=args.workers, progress=not args.quiet)
        # Seeds drawn per sample (integers) are tabled by nobody: a range of them means nothing.
        summary = write_report(os.path.join(args.output_dir, "runs.parquet"), args.output_dir,
                               [p.path for p in spec.parameters if p.kind != "integers"],
                               grids=[p.path for p in spec.grids],
                               choices=[p.path for p in spec.parameters if p.kind == "choice"],
                               rerun_command=lambda row: rerun_command(
                                   args.output_dir, args.scenario_name, spec, row["sample"]),
                               title=f"sweep {spec.name} of {args.scenario_name}")
        if nominal.envelope.enabled:
            from .report import limits_section
            text, summary["envelope_limits"] = limits_section(list(rows.values()),
                                                              nominal.envelope)
            with open(os.path.join(args.output_dir, "report.md"), "a") as f:
                f.write(text)
        if spec.region is not None:
            from .roa import write_region
            text, region = write_region(args.output_dir, list(rows.values()), spec.region)
            with open(os.path.join(args.output_dir, "report.md"), "a") as f:
                f.write(text)
            summary["region_of_attraction"] = region
    except SweepRunError as e:
        print(f"qpdrake sweep: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"qpdrake sweep: --output_dir: cannot write {args.output_dir!r} ({e})",
              file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.output_dir}/ (runs.parquet, report.md, plots) from {len(rows)} "
          "flights", file=sys.stderr)
    return 0
