"""Small YAML files (profiles, configs) loaded with Drake's typed loader, errors naming the file."""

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
