"""Reading a flight.mcap back (sim/flight_log.py wrote it): the same logs the run had.

    log = read_flight_log("out/rod/flight.mcap")
    t, X = log.logs["true_state"]          # as sim.outputs.write_outputs got them

Every logger's channel names its logger and columns in its metadata, so the logs come back
whichever there were; their numbers are the logged ones bit for bit (flight_log.py says
why). Anything wrong with the file is a ValueError naming it and what is wrong.
"""

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .flight_log import FRAME_FIELDS, TELEMETRY_FIELDS


@dataclass
class FlightLog:
    """A flight log read back."""

    path: str                  # the file read
    logs: dict                 # {logger name: (t (k,) s, samples (k, m))}
    state_names: list          # the state entries' names (model/state.py StateLayout.names)
    metadata: dict             # the ``qpdrake`` record: version, source, n, log period ...
    scenario_text: str = None  # the scenario as run (YAML), if attached
    metrics: dict = None       # metrics.json's content, if recorded
    health_names: list = None  # the link_health entries' names (hardware)
    mocap_frames: dict = None  # hardware: every mocap frame as received, as arrays
    telemetry: dict = None     # hardware: heartbeat changes, battery, STATUSTEXT, as arrays
    records: dict = field(default_factory=dict)   # every metadata record, by name

    @property
    def n(self):
        """Number of quads."""
        return int(self.metadata["n"])


def _float(v):
    """A JSON field as a float ("NaN", "Infinity", "-Infinity" too: flight_log's stand-ins)."""
    return float(v)


def _read(path):
    """(metadata records, attachments, {topic: (channel metadata, [messages' JSON])},
    {topic: message count}) of an MCAP file."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        if "qpdrake" not in records:
            raise ValueError(f"{path}: an MCAP file, but not a qpdrake flight log (it has no "
                             f"'qpdrake' metadata record)")
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        channels = {}
        for _schema, channel, message in reader.iter_messages():
            entry = channels.setdefault(channel.topic, (dict(channel.metadata), []))
            if channel.message_encoding == "json":
                entry[1].append(message.data)
    return records, attachments, channels


def _log_arrays(columns, messages):
    """(t (k,), samples (k, len(columns))) of a logger's messages."""
    t = np.empty(len(messages))
    data = np.empty((len(messages), len(columns)))
    for k, raw in enumerate(messages):
        m = json.loads(raw)
        t[k] = _float(m["t"])
        data[k] = [_float(m[c]) for c in columns]
    return t, data


def _frames(messages):
    """/mocap/frames as arrays: t (arrival, flight s), body, capture_s, arrival_unix_s,
    latency_s, gap, stale (k,), position (k, 3), quaternion (k, 4) [w, x, y, z]."""
    rows = [json.loads(raw) for raw in messages]
    a = {f: np.array([_float(r[f]) for r in rows]) for f in ("t",) + FRAME_FIELDS}
    out = dict(t=a["t"], body=a["body"].astype(int), capture_s=a["capture_s"],
               arrival_unix_s=a["arrival_unix_s"], latency_s=a["latency_s"],
               gap=a["gap"].astype(int), stale=a["stale"].astype(bool))
    out["position"] = np.stack([a["x"], a["y"], a["z"]], axis=-1).reshape(-1, 3)
    out["quaternion"] = np.stack([a["qw"], a["qx"], a["qy"], a["qz"]], axis=-1).reshape(-1, 4)
    return out


def _telemetry(messages):
    """/telemetry as arrays: t (arrival, flight s), drone, kind, armed, failsafe, battery_v,
    text (k,)."""
    rows = [json.loads(raw) for raw in messages]
    out = {f: np.array([_float(r[f]) for r in rows]) for f in ("t",) + TELEMETRY_FIELDS}
    out["drone"] = out["drone"].astype(int)
    out["kind"] = np.array([r["kind"] for r in rows], dtype=str)
    out["text"] = np.array([r["text"] for r in rows], dtype=str)
    return out


def read_flight_log(path):
    """The FlightLog in ``path`` (a flight.mcap); a ValueError naming the file and what is
    wrong for a missing file, one that is not MCAP, a damaged or truncated one, or an MCAP
    file that is not a qpdrake flight log."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    with open(path, "rb") as f:
        magic = f.read(8)
    if magic != b"\x89MCAP0\r\n":
        raise ValueError(f"{path}: not an MCAP file (it does not start with MCAP's magic "
                         f"bytes)")
    try:
        records, attachments, channels = _read(path)
    except ValueError as e:
        if str(e).startswith(path):
            raise
        raise ValueError(f"{path}: a damaged or truncated MCAP file ({e})") from None
    except Exception as e:             # the mcap reader's, zstd's, struct's, ... errors
        raise ValueError(f"{path}: a damaged or truncated MCAP file "
                         f"({type(e).__name__}: {e})") from None
    head = records["qpdrake"]
    try:
        logs = {}
        for meta, messages in channels.values():
            if "qpdrake_log" in meta:
                logs[meta["qpdrake_log"]] = _log_arrays(json.loads(meta["columns"]), messages)
        if "true_state" not in logs:
            raise KeyError("no /state/true channel")
        frames = _frames(channels["/mocap/frames"][1]) if "/mocap/frames" in channels else None
        tele = _telemetry(channels["/telemetry"][1]) if "/telemetry" in channels else None
        metrics = json.loads(records["metrics"]["json"]) if "metrics" in records else None
        state_names = json.loads(head["state_names"])
        health = json.loads(head["health_names"]) if "health_names" in head else None
    except (KeyError, ValueError, TypeError, IndexError) as e:
        raise ValueError(f"{path}: a qpdrake flight log with a malformed part "
                         f"({type(e).__name__}: {e})") from None
    text = attachments.get("scenario.yaml")
    return FlightLog(path=path, logs=logs, state_names=state_names, metadata=head,
                     scenario_text=None if text is None else text.decode(), metrics=metrics,
                     health_names=health, mocap_frames=frames, telemetry=tele,
                     records=records)
