"""flight.mcap: a flight's logs in one MCAP file for Foxglove and PlotJuggler (docs/outputs.md,
"Flight logs"), and the message builders the live view publishes with (sim/live_log.py),
one per channel, so the file and the live stream can never differ.

Channels (each message's log time: the run's start on the unix clock plus its flight time):

- ``/tf`` (foxglove.FrameTransforms, protobuf): world -> ``payload``, world -> ``quad{i}``
  at every sample of true_state;
- ``/scene`` (foxglove.SceneUpdate, protobuf): the payload's box (a small ball without
  ``half_extents``), each quad's rotor disc, each cable from its quad to its attachment point
  coloured by tension (grey slack, blue to red over [0, the payload's weight]), at most
  SCENE_HZ;
- JSON channels (schema encoding jsonschema): one object of named numbers per sample, with
  its flight time ``t`` (s): one per logger (LOG_TOPICS; any other logger on
  ``/logs/<name>``), and the hardware's records ``/mocap/frames`` and ``/telemetry``. Each
  logger's channel names it and its columns in its metadata (``qpdrake_log``, ``columns``),
  which is how sim/logs.py reads the logs back.

JSON has no NaN or infinity: such a number is written as the string "NaN", "Infinity" or
"-Infinity", which Python's float() reads back exactly (every finite float round-trips
exactly through json, so the logs read back are the logged ones bit for bit).
"""

import heapq
import json
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ..control.envelope import LIMITS
from ..control.phases import PHASE_NAMES
from ..model import dynamics

SCENE_HZ = 20.0          # the most /scene updates a second (the file stays small)

# Each logger's topic (sim/simulate.py add_loggers names the loggers).
LOG_TOPICS = {"true_state": "/state/true", "measured_state": "/state/measured",
              "tension": "/cables", "commands": "/commands", "commands_sent": "/commands/sent",
              "phase": "/phase", "envelope": "/envelope", "cable_taut": "/cable_modes",
              "cable_jerks": "/cable_jerks", "cable_stretch": "/cable_stretch",
              "link_health": "/link_health"}
COMMAND_FIELDS = (("roll", "rad"), ("pitch", "rad"), ("yaw", "rad"), ("thrust", "N"))
# model/switches.py JERK_FIELDS, in its order.
JERK_NAMES = (("jerks", "jerks taut so far"), ("max_impulse_Ns", "largest jerk's impulse, N s"),
              ("last_jerk_s", "time of the last jerk, s"),
              ("last_impulse_Ns", "the last jerk's impulse, N s"))
# A state entry's unit by its block (model/state.py).
STATE_UNITS = {"x0": "m", "q": "unit vector (r_i when slack)", "quat0": "quaternion",
               "quat": "quaternion", "v0": "m/s", "Omega0": "rad/s (body)",
               "omega": "rad/s", "Omega": "rad/s (body)"}
# The hardware's records (link/ground.py hardware_records): numbers, then strings.
FRAME_FIELDS = ("body", "capture_s", "arrival_unix_s", "latency_s", "gap", "stale",
                "x", "y", "z", "qw", "qx", "qy", "qz")
TELEMETRY_FIELDS = ("drone", "armed", "failsafe", "battery_v")
_FRAME_UNITS = ("0 payload, 1 + i quad i", "capture time stamp, s (the mocap's clock)",
                "arrival at the ground, unix s", "arrival - capture, s",
                "frames missing before this one", "1: out of order or a duplicate",
                "m", "m", "m", "", "", "", "")
_TELEMETRY_UNITS = ("drone index", "1 armed (heartbeat)", "1 failsafe (heartbeat)",
                    "battery, V")


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: its topic, its schema and how its messages are encoded."""

    topic: str                 # e.g. /state/true
    schema_name: str           # e.g. foxglove.FrameTransforms, qpdrake.State
    schema_encoding: str       # "protobuf" or "jsonschema"
    schema_data: bytes         # a FileDescriptorSet, or the JSON schema's text
    message_encoding: str      # "protobuf" or "json"
    metadata: dict = field(default_factory=dict)   # a logger's: qpdrake_log, columns (JSON)


def field_name(name):
    """A state or health name as a JSON field PlotJuggler and Foxglove paths take:
    'q[1].x' -> 'q_1_x', 'quat0.w' -> 'quat0_w', 'quad 0.frames' -> 'quad_0_frames'."""
    return name.replace("[", "_").replace("]", "").replace(".", "_").replace(" ", "_")


def _finite(v):
    """``v`` (a float), or JSON's stand-in string for one that is not finite."""
    if math.isfinite(v):
        return v
    return "NaN" if v != v else ("Infinity" if v > 0 else "-Infinity")


def json_bytes(message):
    """A JSON message's bytes (no NaN may slip through: JSON has none)."""
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()


def row_dict(t, columns, row):
    """{"t": t, column: value ...} of one sample ``row`` at flight time ``t`` (s)."""
    values = row.tolist() if isinstance(row, np.ndarray) else [float(v) for v in row]
    if not all(map(math.isfinite, values)):
        values = [_finite(v) for v in values]
    message = {"t": float(t)}
    message.update(zip(columns, values))
    return message


def row_message(t, columns, row, **strings):
    """row_dict with ``strings`` (more fields, text) as JSON bytes."""
    message = row_dict(t, columns, row)
    message.update(strings)
    return json_bytes(message)


def _json_spec(topic, title, fields, strings=(), log=None, columns=()):
    """A JSON channel of number ``fields`` [(name, description)] and string ones; a
    logger's (``log``) names its ``columns``, the fields it reads back."""
    props = {"t": {"type": "number", "description": "flight time, s"}}
    props.update({f: {"type": "number", "description": d} for f, d in fields})
    props.update({f: {"type": "string", "description": d} for f, d in strings})
    schema = {"title": title, "type": "object", "properties": props}
    meta = {} if log is None else {"qpdrake_log": log,
                                   "columns": json.dumps(list(columns))}
    return ChannelSpec(topic, title, "jsonschema", json.dumps(schema).encode(), "json", meta)


def log_fields(name, width, n, state_names=None, health_names=None):
    """[(field, description)] of logger ``name``'s channel, ``width`` values a sample."""
    if name in ("true_state", "measured_state"):
        fields = [(field_name(s), STATE_UNITS.get(s.split(".")[0].split("[")[0], ""))
                  for s in state_names]
    elif name == "tension":
        fields = [(f"cable{i}_tension", "N (negative: would be slack)") for i in range(n)]
    elif name in ("commands", "commands_sent"):
        fields = [(f"quad{i}_{c}", u) for i in range(n) for c, u in COMMAND_FIELDS]
    elif name == "phase":
        fields = [("code", "FlightPhases code, control/phases.py")]
    elif name == "envelope":
        fields = [(k, "1: this limit acted on the leader's command") for k in LIMITS]
    elif name == "cable_taut":
        fields = [(f"cable{i}_taut", "1 taut, 0 slack") for i in range(n)]
    elif name == "cable_stretch":
        fields = [(f"cable{i}_stretch", "|attachment - quad| / length: 1 taut, < 1 slack")
                  for i in range(n)]
    elif name == "cable_jerks":
        fields = [(f"cable{i}_{f}", d) for i in range(n) for f, d in JERK_NAMES]
    elif name == "link_health" and health_names is not None:
        fields = [(field_name(h), "HardwareVehicles.health_names") for h in health_names]
    else:
        fields = [(f"v{j}", "") for j in range(width)]
    if len(fields) != width or len({f for f, _ in fields}) != width:
        raise ValueError(f"flight log: logger {name!r} has {width} values a sample, its "
                         f"channel {len(fields)} distinct fields")
    return fields


def _protobuf_spec(topic, cls):
    schema = cls.get_schema()
    return ChannelSpec(topic, schema.name, schema.encoding, bytes(schema.data), "protobuf")


def body_poses(layout, p, X, taut=None):
    """Every body's pose for each row of X (k, layout.size), world frame: x0 (k, 3), quat0
    (k, 4) [w, x, y, z], xq (k, n, 3), quat (k, n, 4), attach (k, n, 3) and each cable's
    direction quad -> attachment (k, n, 3), unit; ``taut`` (k, n) the rows' cable modes. A
    row that is not finite (a crash) gives poses that are not either, silently."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return _body_poses(layout, p, X, taut)


def _body_poses(layout, p, X, taut):
    """body_poses, numpy's warnings on rows that are not finite left to the caller."""
    st = layout.unpack_all(X, taut)
    X = np.asarray(X, float).reshape(len(st.x0), layout.size)
    quats = X[:, layout.all_quaternions].reshape(len(X), -1, 4)
    quats = quats / np.linalg.norm(quats, axis=-1, keepdims=True)
    attach = dynamics.attachment_points(p, st)
    xq = dynamics.quad_positions(p, st)
    d = attach - xq
    direction = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    quat = quats[:, 1:] if layout.quad_attitudes else np.broadcast_to(
        np.array([1.0, 0.0, 0.0, 0.0]), xq.shape[:2] + (4,))
    return dict(x0=st.x0, quat0=quats[:, 0], xq=xq, quat=quat, attach=attach,
                direction=direction)


def pose_row(poses, k):
    """Row k of body_poses."""
    return {key: v[k] for key, v in poses.items()}


def tension_colour(tension, taut, scale):
    """(r, g, b) of a cable: grey slack, blue (0 N) to red (``scale`` N and above) taut."""
    if not taut or not tension > 0:
        return 0.6, 0.6, 0.6
    f = min(tension / scale, 1.0)
    return f, 0.15, 1.0 - f


class FlightChannels:
    """The channels of one flight and one message builder per channel (module docstring)."""

    def __init__(self, params, layout, widths, health_names=None, records=()):
        """params: SystemParams (geometry); layout: StateLayout of the state logs; widths:
        {logger name: values a sample} of the logs there are; health_names: the link_health
        entries' names (hardware); records: which hardware records there are
        ("mocap_frames", "telemetry")."""
        from foxglove.messages import FrameTransforms, SceneUpdate
        self.n, self.layout, self.p = params.n, layout, params.arrays()
        self.half_extents = [float(v) for v in params.payload.half_extents]
        self.rotor_radii = [float(q.rotor_radius) for q in params.quads]
        self.tension_scale = max(params.payload.mass * params.gravity, 1e-6)   # N
        self.specs = {"tf": _protobuf_spec("/tf", FrameTransforms),
                      "scene": _protobuf_spec("/scene", SceneUpdate)}
        self.columns = {}
        names = layout.names()
        for name, width in widths.items():
            fields = log_fields(name, width, self.n, names, health_names)
            self.columns[name] = [f for f, _ in fields]
            strings, extra = (), []
            if name == "tension":        # each cable's direction and mode beside its tension
                extra = [(f"cable{i}_{c}", "direction quad -> attachment") for i in range(self.n)
                         for c in ("dx", "dy", "dz")] + \
                    [(f"cable{i}_taut", "1 taut, 0 slack") for i in range(self.n)]
            if name == "phase":
                strings = [("name", "the phase's name")]
            # The log's columns are read back; the rest is there to plot.
            self.specs[name] = _json_spec(LOG_TOPICS.get(name, f"/logs/{name}"),
                                          f"qpdrake.{name}", fields + extra, strings, log=name,
                                          columns=self.columns[name])
        if "mocap_frames" in records:
            self.specs["mocap_frames"] = _json_spec(
                "/mocap/frames", "qpdrake.MocapFrame", list(zip(FRAME_FIELDS, _FRAME_UNITS)),
                [("body_name", "payload or quad{i}")])
        if "telemetry" in records:
            self.specs["telemetry"] = _json_spec(
                "/telemetry", "qpdrake.Telemetry", list(zip(TELEMETRY_FIELDS, _TELEMETRY_UNITS)),
                [("kind", "heartbeat, battery or statustext"), ("text", "STATUSTEXT")])

    # --- protobuf ----------------------------------------------------------------------

    def tf(self, t_ns, pose):
        """/tf: world -> payload and world -> quad{i}, ``pose`` a pose_row."""
        from foxglove.messages import (FrameTransform, FrameTransforms, Quaternion, Timestamp,
                                       Vector3)
        stamp = Timestamp(sec=t_ns // 10**9, nsec=t_ns % 10**9)

        def frame(child, x, q):
            x, q = x.tolist(), q.tolist()
            return FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id=child,
                                  translation=Vector3(x=x[0], y=x[1], z=x[2]),
                                  rotation=Quaternion(x=q[1], y=q[2], z=q[3], w=q[0]))

        frames = [frame("payload", pose["x0"], pose["quat0"])]
        frames += [frame(f"quad{i}", pose["xq"][i], pose["quat"][i]) for i in range(self.n)]
        return FrameTransforms(transforms=frames).encode()

    def scene(self, t_ns, pose, tension, taut=None):
        """/scene: the bodies in their frames (from /tf) and the cables in the world's,
        each cable coloured by ``tension`` (n, N) and ``taut`` (n, 1 taut; None: all)."""
        from foxglove.messages import (Color, CubePrimitive, CylinderPrimitive, LinePrimitive,
                                       LinePrimitiveLineType, Point3, Pose, Quaternion,
                                       SceneEntity, SceneUpdate, SpherePrimitive, Timestamp,
                                       Vector3)
        stamp = Timestamp(sec=t_ns // 10**9, nsec=t_ns % 10**9)
        origin = Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                      orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        brown = Color(r=0.7, g=0.5, b=0.25, a=1.0)
        h = self.half_extents
        if any(h):
            body = dict(cubes=[CubePrimitive(pose=origin, color=brown,
                                             size=Vector3(x=2 * h[0], y=2 * h[1], z=2 * h[2]))])
        else:
            body = dict(spheres=[SpherePrimitive(pose=origin, color=brown,
                                                 size=Vector3(x=0.03, y=0.03, z=0.03))])
        entities = [SceneEntity(timestamp=stamp, frame_id="payload", id="payload", **body)]
        for i, r in enumerate(self.rotor_radii):
            colour = Color(r=0.85, g=0.2, b=0.2, a=0.8) if i == 0 else \
                Color(r=0.2, g=0.4, b=0.85, a=0.8)
            entities.append(SceneEntity(timestamp=stamp, frame_id=f"quad{i}", id=f"quad{i}",
                                        cylinders=[CylinderPrimitive(
                                            pose=origin, size=Vector3(x=2 * r, y=2 * r, z=0.02),
                                            bottom_scale=1.0, top_scale=1.0, color=colour)]))
        for i in range(self.n):
            a, b = pose["xq"][i].tolist(), pose["attach"][i].tolist()
            red, green, blue = tension_colour(float(tension[i]),
                                              True if taut is None else taut[i] > 0.5,
                                              self.tension_scale)
            entities.append(SceneEntity(timestamp=stamp, frame_id="world", id=f"cable{i}",
                                        lines=[LinePrimitive(
                                            type=LinePrimitiveLineType.LineStrip, pose=origin,
                                            thickness=0.004, scale_invariant=False,
                                            points=[Point3(x=a[0], y=a[1], z=a[2]),
                                                    Point3(x=b[0], y=b[1], z=b[2])],
                                            color=Color(r=red, g=green, b=blue, a=1.0))]))
        return SceneUpdate(entities=entities).encode()

    # --- JSON --------------------------------------------------------------------------

    def log(self, name, t, row, pose=None, taut=None):
        """Logger ``name``'s message of one sample ``row`` at flight time ``t`` (s); the
        cables' (/cables) with their directions from ``pose`` (a pose_row of the same
        instant) and their modes ``taut`` when there are."""
        columns = self.columns[name]
        if name == "tension":
            message = row_dict(t, columns, row)
            if pose is not None:
                for i, d in enumerate(pose["direction"].tolist()):
                    message.update(zip((f"cable{i}_dx", f"cable{i}_dy", f"cable{i}_dz"),
                                       map(_finite, d)))
            if taut is not None:
                message.update({f"cable{i}_taut": _finite(float(v)) for i, v in enumerate(taut)})
            return json_bytes(message)
        if name == "phase":
            code = round(float(row[0])) if math.isfinite(float(row[0])) else -1
            return row_message(t, columns, row,
                               name=PHASE_NAMES[code] if 0 <= code < len(PHASE_NAMES) else "?")
        return row_message(t, columns, row)

    def mocap_frame(self, frames, k):
        """/mocap/frames: frame k of the hardware's record (link/ground.py hardware_records)."""
        f = frames
        body = int(f["body"][k])
        row = [body, f["capture_s"][k], f["arrival_unix_s"][k],
               f["arrival_unix_s"][k] - f["capture_s"][k], f["gap"][k], f["stale"][k],
               *f["position"][k], *f["quaternion"][k]]
        return row_message(f["t"][k], FRAME_FIELDS, [float(v) for v in row],
                           body_name="payload" if body == 0 else f"quad{body - 1}")

    def telemetry(self, items, k):
        """/telemetry: item k of the hardware's record (link/ground.py hardware_records)."""
        return row_message(items["t"][k], TELEMETRY_FIELDS,
                           [float(items[f][k]) for f in TELEMETRY_FIELDS],
                           kind=str(items["kind"][k]), text=str(items["text"][k]))


def scene_samples(t, hz=SCENE_HZ):
    """The indices of the samples at times ``t`` (s) that get a /scene: the first, then each
    one at least 1/hz after the last taken (a millionth of that early still counts)."""
    out, last = [], -math.inf
    step = 1.0 / hz * (1 - 1e-6)
    for k, tk in enumerate(np.asarray(t, float).tolist()):
        if tk - last >= step:
            out.append(k)
            last = tk
    return out


def _aligned(logs, name, t):
    """Logger ``name``'s samples when taken at exactly the times ``t``, else None."""
    if name in logs and np.array_equal(logs[name][0], t):
        return logs[name][1]
    return None


def _streams(channels, logs, records, start_ns):
    """One iterator per channel of (log time ns, channel key, message bytes), in time order."""
    def stamp(t):
        return start_ns + round(t * 1e9)

    t, X = logs["true_state"]
    taut = _aligned(logs, "cable_taut", t)
    poses = body_poses(channels.layout, channels.p, X, taut)
    tension = _aligned(logs, "tension", t)

    def tf():
        for k in range(len(t)):
            yield stamp(t[k]), "tf", channels.tf(stamp(t[k]), pose_row(poses, k))

    def scene():
        for k in scene_samples(t) if tension is not None else ():
            yield stamp(t[k]), "scene", channels.scene(
                stamp(t[k]), pose_row(poses, k), tension[k], None if taut is None else taut[k])

    def log(name):
        tn, data = logs[name]
        same = np.array_equal(tn, t)
        modes = _aligned(logs, "cable_taut", tn) if name == "tension" else None
        for k in range(len(tn)):
            yield stamp(tn[k]), name, channels.log(
                name, tn[k], data[k], pose_row(poses, k) if name == "tension" and same else None,
                None if modes is None else modes[k])

    def record(key, build):
        rec = records[key]
        for k in range(len(rec["t"])):
            yield stamp(rec["t"][k]), key, build(rec, k)

    out = [tf(), scene()] + [log(name) for name in logs]
    if "mocap_frames" in records:
        out.append(record("mocap_frames", channels.mocap_frame))
    if "telemetry" in records:
        out.append(record("telemetry", channels.telemetry))
    return out


def write_flight_log(path, params, layout, logs, scenario_text=None, scenario_name=None,
                     metrics=None, start_unix_s=None, health_names=None, records=None,
                     metadata=None, source="flight"):
    """Write ``logs`` ({logger name: (t (k,) s, samples (k, m))}, as sim.run_tail gives them;
    true_state needed) of a flight of ``params`` (SystemParams) with states in ``layout``
    (StateLayout) to ``path`` (flight.mcap; written beside and moved in place, so a failed
    write leaves no half file under the name); returns the file's size in bytes.

    scenario_text: the scenario as run (YAML), attached as scenario.yaml; scenario_name: its
    name; metrics: metrics.json's content (metadata record ``metrics``); start_unix_s: the
    unix time of flight time 0 (default: now less the flight's length); health_names: the
    link_health entries' names; records: the hardware's {"mocap_frames": ..., "telemetry":
    ...} (link/ground.py hardware_records); metadata: more records {name: JSON text}, each
    written as {"json": text}; source: what flew ("flight", "hwsim")."""
    from mcap.writer import CompressionType, Writer
    records = {k: v for k, v in (records or {}).items() if v is not None}
    t = logs["true_state"][0]
    if start_unix_s is None:
        start_unix_s = time.time() - (float(t[-1]) if len(t) else 0.0)
    start_ns = round(start_unix_s * 1e9)
    channels = FlightChannels(params, layout, {k: v[1].shape[1] for k, v in logs.items()},
                              health_names, records)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    head = dict(version=_version(), source=source, n=str(params.n),
                quad_attitudes=json.dumps(layout.quad_attitudes),
                log_period_s=repr(period), start_unix_s=repr(float(start_unix_s)),
                state_names=json.dumps(layout.names()))
    if scenario_name is not None:
        head["scenario"] = str(scenario_name)
    if health_names is not None:
        head["health_names"] = json.dumps(list(health_names))
    part = path + ".part"
    with open(part, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"qpdrake {head['version']}")
        ids = {}
        for key, spec in channels.specs.items():
            schema = writer.register_schema(spec.schema_name, spec.schema_encoding,
                                            spec.schema_data)
            ids[key] = writer.register_channel(spec.topic, spec.message_encoding, schema,
                                               spec.metadata)
        writer.add_metadata("qpdrake", head)
        if metrics is not None:
            writer.add_metadata("metrics", {"json": json.dumps(metrics)})
        for name, text in (metadata or {}).items():
            writer.add_metadata(name, {"json": text})
        if scenario_text is not None:
            writer.add_attachment(create_time=time.time_ns(), log_time=start_ns,
                                  name="scenario.yaml", media_type="application/yaml",
                                  data=scenario_text.encode())
        counts = dict.fromkeys(ids, 0)
        streams = _streams(channels, logs, records, start_ns)
        for log_time, key, data in heapq.merge(*streams, key=lambda m: m[0]):
            writer.add_message(ids[key], log_time, data, log_time, counts[key])
            counts[key] += 1
        writer.finish()
    os.replace(part, path)
    return os.path.getsize(path)


def _version():
    """qpdrake's installed version (the package root is the top layer's to import)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("qpdrake")
    except PackageNotFoundError:
        return "unknown"
