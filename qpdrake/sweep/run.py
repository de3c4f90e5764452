"""Running a sweep: every sample one flight, on Dask, streamed to D/runs.parquet, resumable.

    qpdrake sweep --scenario_file F --scenario_name S --sweep_file W --sweep_name K
                  --output_dir D [--scenario_text T] [--sweep_text Y]
                  [--scheduler tcp://host:port | --workers N]

- The gains are designed once, on the nominal scenario (S with T), and written with it to
  ``D/nominal.yaml``; every sample flies that file with its own overrides on top, so no
  sample redesigns anything (docs/sweeps.md).
- Dask runs the samples: a ``LocalCluster`` of N worker processes by default, or the cluster
  behind ``--scheduler``. A task sends only the sample's number and the texts; each worker
  builds its own Diagram (Drake systems do not pickle), once per structure: samples that
  differ only in the truth's parameters (FlightSetup.structure) fly one built Diagram, each
  its own world set in a fresh Context (docs/sweeps.md).
- Each finished sample is appended to ``D/runs.jsonl`` at once (flushed), and
  ``D/runs.parquet`` is rewritten from it every few seconds and at the end, one row per
  sample. A rerun with the same arguments skips the samples already there; Dask reruns the
  tasks of a worker that died; a sample that raises is a row with its ``error``.
"""

import json
import os
import socket
import sys
import time
import traceback

from .spec import flow, nest

# The metrics a row keeps (metrics.json's names and units, docs/outputs.md).
METRICS = ("duration_s", "max_cable_error", "max_payload_error", "final_cable_error",
           "final_payload_error", "min_tension_N", "max_tilt_deg", "crash_time_s",
           "max_touchdown_speed_mps", "max_com_speed_mps", "max_climb_mps", "max_sink_mps",
           "max_lean_asked_deg", "max_leader_tilt_deg", "max_payload_rate_deg_s",
           "floor_clearance_lost_m", "geofence_excess_m")
PARQUET_EVERY_S = 5.0
# Built flights a worker keeps, by FlightSetup.structure (the newest; a sweep of mocap
# latencies needs one per latency).
KEEP_BUILT = 8
_built = {}


def built_flight(setup):
    """The FlightDiagram this process built for ``setup.structure``, built now if none
    (the oldest of KEEP_BUILT dropped)."""
    from ..flight import build_diagram
    key = setup.structure
    if key not in _built:
        if len(_built) >= KEEP_BUILT:
            del _built[next(iter(_built))]
        _built[key] = build_diagram(setup)
    return _built[key]


class SweepRunError(RuntimeError):
    """The sweep cannot run (a finished sweep of other arguments in D, no cluster, ...)."""


def _cell(v):
    """A swept value as a Parquet cell: numbers and strings as they are, lists as YAML."""
    if isinstance(v, (list, tuple, dict)):
        return flow(v)
    return v


def sample_text(spec, k):
    """Sample k's --scenario_text (its overrides, as one line of YAML)."""
    return flow(spec.overrides(k))


def run_sample(nominal_file, scenario_name, spec, k, reuse=True):
    """Fly sample k of ``spec`` on the nominal scenario file; returns its row (a dict).
    reuse: fly it on this process's built flight of its structure (built_flight); False
    builds its own (the same flight, bit for bit; benchmarks/bench_sweep.py compares).

    Never raises: a sample whose scenario is invalid or whose flight raises is a row with
    ``error`` (the message's first line names the field), neither crashed nor a success."""
    from ..flight import build_diagram, fly
    from ..resolve import prepare
    from ..scenario import load_scenario
    from ..sim.metrics import flight_metrics
    started = time.perf_counter()
    values = spec.values(k)
    row = dict(sample=k, **{p: _cell(v) for p, v in values.items()}, crashed=False,
               crash_reason=None, error=None, **dict.fromkeys(METRICS), flight_wall_s=None)
    try:
        scenario = load_scenario(nominal_file, scenario_name, sample_text(spec, k))
        setup = prepare(scenario)
        flight, logs, info = fly(setup, progress=False, flight=built_flight(setup) if reuse
                                 else build_diagram(setup))
        m = flight_metrics(flight.layout, flight.params, logs, info, flight.floor_z,
                           flight.envelope)
        # flight_wall_s: the simulation alone (s), against wall_s, the whole sample's.
        row.update(crashed=bool(m["crashed"]), crash_reason=m["crash_reason"],
                   flight_wall_s=float(info["wall_s"]),
                   **{name: m.get(name) for name in METRICS})
    except Exception as e:                  # noqa: BLE001 - a sample's failure is a result
        text = str(e).strip() or type(e).__name__
        row["error"] = f"{type(e).__name__}: {text.splitlines()[0]}"
        row["traceback"] = traceback.format_exc(limit=4)
    row.update(wall_s=time.perf_counter() - started,
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


def rerun_command(output_dir, scenario_name, spec, k):
    """The shell command that flies sample k alone, with every output written."""
    text = sample_text(spec, k).replace("'", "'\"'\"'")
    return (f"qpdrake simulate --scenario_file {os.path.join(output_dir, 'nominal.yaml')} "
            f"--scenario_name {scenario_name} --scenario_text '{text}' "
            f"--output_dir {os.path.join(output_dir, f'sample_{k}')}")


def _arguments(scenario_file, scenario_name, scenario_text, spec):
    """What makes two sweeps the same sweep (for a rerun to resume, not mix)."""
    return dict(scenario_file=os.path.abspath(scenario_file), scenario_name=scenario_name,
                scenario_text=scenario_text or "", sweep=spec.name, samples=spec.samples,
                seed=spec.seed, size=spec.size,
                parameters=[[p.path, p.kind, _cell(p.values)] for p in spec.parameters])


def prepare(output_dir, scenario_file, scenario_name, scenario_text, spec):
    """Design the gains on the nominal scenario, write D/nominal.yaml and D/sweep.json;
    returns the rows already done (a resumed sweep), by sample."""
    from ..resolve import prepare
    from ..scenario import dump_scenario, load_scenario, with_gains
    os.makedirs(output_dir, exist_ok=True)
    args = _arguments(scenario_file, scenario_name, scenario_text, spec)
    meta = os.path.join(output_dir, "sweep.json")
    if os.path.exists(meta):
        with open(meta) as f:
            before = json.load(f)
        if before != args:
            changed = sorted(k for k in args if before.get(k) != args[k])
            raise SweepRunError(f"{output_dir} holds a sweep with other arguments (they differ "
                                f"in {', '.join(changed)}); give another --output_dir")
    nominal = os.path.join(output_dir, "nominal.yaml")
    if not os.path.exists(nominal):
        scenario = load_scenario(scenario_file, scenario_name, scenario_text)
        gains = prepare(scenario).gains
        tmp = nominal + ".tmp"
        with open(tmp, "w") as f:
            f.write(dump_scenario(with_gains(scenario, gains), scenario_name))
        os.replace(tmp, nominal)
    with open(meta, "w") as f:
        json.dump(args, f, indent=1)
    return read_journal(output_dir)


def read_journal(output_dir):
    """{sample: row} from D/runs.jsonl (a line cut short by a kill is ignored)."""
    rows = {}
    path = os.path.join(output_dir, "runs.jsonl")
    if os.path.exists(path):
        with open(path) as f:
            for line in f:
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue
                rows[row["sample"]] = row
    return rows


def write_parquet(output_dir, rows):
    """D/runs.parquet from the rows (sorted by sample), replaced atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    ordered = [{k: v for k, v in rows[s].items() if k != "traceback"} for s in sorted(rows)]
    path = os.path.join(output_dir, "runs.parquet")
    tmp = path + ".tmp"
    pq.write_table(pa.Table.from_pylist(ordered), tmp)
    os.replace(tmp, path)
    return path


def _client(scheduler, workers):
    from distributed import Client, LocalCluster
    if scheduler:
        try:
            return Client(scheduler, timeout=20), None
        except (OSError, TimeoutError) as e:
            raise SweepRunError(f"--scheduler {scheduler}: cannot reach it ({e})") from None
    # Processes, one thread each: a flight is pure Python plus compiled code holding the GIL.
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=None,
                           scheduler_kwargs=dict(dashboard=False))
    return Client(cluster), cluster


def run_sweep(output_dir, scenario_file, scenario_name, spec, scenario_text=None,
              scheduler=None, workers=None, progress=True):
    """Run every sample of ``spec`` not yet in ``output_dir``; returns {sample: row}."""
    from distributed import as_completed
    from tqdm import tqdm
    rows = prepare(output_dir, scenario_file, scenario_name, scenario_text, spec)
    todo = [k for k in range(spec.size) if k not in rows]
    nominal = os.path.join(output_dir, "nominal.yaml")
    bar = tqdm(total=spec.size, initial=spec.size - len(todo), desc=f"sweep {spec.name}",
               unit="flight", file=sys.stderr, disable=not progress, dynamic_ncols=True)
    if todo:
        client, cluster = _client(scheduler, workers or max(1, (os.cpu_count() or 2)))
        try:
            futures = [client.submit(run_sample, nominal, scenario_name, spec, k, pure=False,
                                     key=f"qpdrake-sweep-{spec.name}-{k}-{os.getpid()}")
                       for k in todo]
            by_key = {f.key: k for f, k in zip(futures, todo)}
            last_write = time.monotonic()
            path = os.path.join(output_dir, "runs.jsonl")
            with open(path, "a+") as journal:
                # A line cut short by a kill must not swallow the next row.
                journal.seek(0, os.SEEK_END)
                if journal.tell():
                    journal.seek(journal.tell() - 1)
                    if journal.read(1) != "\n":
                        journal.write("\n")
                for fut in as_completed(futures):
                    k = by_key[fut.key]
                    try:
                        row = fut.result()
                    except Exception as e:     # noqa: BLE001 - e.g. KilledWorker, retries spent
                        row = dict(sample=k, **{p: _cell(v) for p, v in spec.values(k).items()},
                                   crashed=False, crash_reason=None,
                                   error=f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}",
                                   **dict.fromkeys(METRICS), flight_wall_s=None, wall_s=None,
                                   worker=None)
                    rows[k] = row
                    journal.write(json.dumps(row) + "\n")
                    journal.flush()
                    bar.update(1)
                    bar.set_postfix(crashed=sum(r["crashed"] for r in rows.values()),
                                    errors=sum(r["error"] is not None for r in rows.values()),
                                    refresh=False)
                    if time.monotonic() - last_write > PARQUET_EVERY_S:
                        write_parquet(output_dir, rows)
                        last_write = time.monotonic()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    bar.close()
    write_parquet(output_dir, rows)
    return rows
