"""Small YAML files (profiles, configs) loaded with Drake's typed loader, errors naming the file;
and the field check that names a bad field before Drake's loader sees it."""

import dataclasses
import typing

from pydrake.common.yaml import yaml_load_typed


def load_typed_file(schema, path, error, what):
    """``schema`` from the YAML file ``path``; ``error`` (an exception class) names ``what``
    when the file cannot be read, and the file and field when its content is wrong."""
    try:
        return yaml_load_typed(schema=schema, filename=path)
    except OSError as e:
        raise error(f"cannot read {what} {path!r} ({e.strerror})") from None
    except (RuntimeError, ValueError, TypeError) as e:
        raise error(f"{path}: {e}") from None


def check_fields(data, schema, path="", error=ValueError):
    """Walk raw YAML data against a dataclass schema; raise ``error`` naming the field.

    Drake's typed loader reports an unknown field or a bad number without saying
    where it sits; this finds it first and says e.g. ``leader.dampin``.
    """
    if data is None:
        return
    origin = typing.get_origin(schema)
    args = typing.get_args(schema)
    if origin is typing.Union:   # Optional[X]
        inner = [a for a in args if a is not type(None)]
        return check_fields(data, inner[0], path, error)
    if dataclasses.is_dataclass(schema) or hasattr(schema, "__fields__"):
        if not isinstance(data, dict):
            raise error(f"{path or 'scenario'}: expected a mapping of fields, got {data!r}")
        # Drake's own config structs (SimulatorConfig) list their fields in __fields__.
        hints = (typing.get_type_hints(schema) if dataclasses.is_dataclass(schema)
                 else {f.name: f.type for f in schema.__fields__})
        for key, value in data.items():
            where = f"{path}.{key}" if path else str(key)
            if key not in hints:
                raise error(f"{where}: unknown field (known: {', '.join(hints)})")
            check_fields(value, hints[key], where, error)
        return
    if origin is list:
        if not isinstance(data, list):
            raise error(f"{path}: expected a list, got {data!r}")
        for k, item in enumerate(data):
            check_fields(item, args[0] if args else typing.Any, f"{path}[{k}]", error)
        return
    if schema is float or schema is int:
        if isinstance(data, str):
            # YAML 1.1 reads "1e-5" (no decimal point) as text; Drake's loader accepts it.
            try:
                data = float(data)
            except ValueError:
                raise error(f"{path}: expected a number, got {data!r}") from None
        if isinstance(data, bool) or not isinstance(data, (int, float)):
            raise error(f"{path}: expected a number, got {data!r}")
        if schema is int and isinstance(data, float) and not data.is_integer():
            raise error(f"{path}: expected a whole number, got {data!r}")
    elif schema is bool and not isinstance(data, bool):
        raise error(f"{path}: expected true or false, got {data!r}")
    elif schema is str and not isinstance(data, str):
        raise error(f"{path}: expected text, got {data!r}")
