"""Cache keys that say what they are made of: values as canonical JSON.

A cache (the gain designs, the envelope's models) is keyed on its inputs written out as
JSON with sorted keys: dataclasses by their fields, numpy arrays and scalars as plain
numbers, Drake's structs by their ``__fields__``, every float exact (JSON writes a float's shortest round-tripping repr). Two keys
are equal exactly when the inputs are.
"""

import dataclasses
import json

import numpy as np


def json_ready(value):
    """``value`` with dataclasses, tuples and numpy values turned into JSON's own types."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return json_ready(dataclasses.asdict(value))
    if hasattr(type(value), "__fields__") and not isinstance(value, type):
        # A Drake struct (SimulatorConfig, ...): its serialized fields, as Drake's YAML has them.
        return {f.name: json_ready(getattr(value, f.name)) for f in type(value).__fields__}
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def canonical_key(value):
    """The cache key of ``value`` (module docstring)."""
    return json.dumps(json_ready(value), sort_keys=True, separators=(",", ":"))
