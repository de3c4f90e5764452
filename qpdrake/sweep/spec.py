"""Sweep files: which scenario fields to perturb, how, and how many samples.

    rod_robustness:
      description: ...
      samples: 200            # random draws (per grid point when there are grids)
      seed: 1                 # sample k draws from (seed, k): the same on every machine
      parameters:
        truth.payload_mass_scale: {uniform: [0.8, 1.2]}
        truth.cable_length_scale: {normal: [1.0, 0.05]}
        mocap.latency_frames: {choice: [0, 1, 2, 3]}
        leader.natural_frequency: {grid: [[1, 1, 1.5], [2, 2, 3]]}
        pilot.random_sticks.seed: {integers: [0, 999999]}     # a whole number, inclusive

A parameter's key is a scenario field path (dots between names); its value is set on top
of the scenario (and its --scenario_text) for each sample. Grid parameters combine as a
product; sample k sits at grid point k // samples and draws its random parameters, in the
order written, from numpy's default_rng([seed, k]).
"""

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.yaml import yaml_dump, yaml_load

from .roa import RegionSettings

KINDS = ("uniform", "normal", "choice", "grid", "integers")


class SweepError(ValueError):
    """A sweep file or field is wrong; the message names the file, the sweep and the field."""


@dataclass
class Parameter:
    """One swept scenario field: its path, how it is drawn, and the numbers that say so."""

    path: str          # scenario field path, e.g. "truth.payload_mass_scale"
    kind: str          # one of KINDS
    values: list       # [lo, hi] (uniform, and integers: whole numbers, both inclusive),
                       # [mean, std] (normal), the options (choice, grid)


@dataclass
class SweepSpec:
    """A named sweep of a sweep file."""

    name: str
    samples: int
    seed: int
    parameters: list = field(default_factory=list)     # Parameter, in the file's order
    description: str = ""
    region: RegionSettings = None   # a region-of-attraction analysis of the rows, or None

    @property
    def grids(self):
        return [p for p in self.parameters if p.kind == "grid"]

    @property
    def size(self):
        """How many samples the sweep has: samples x the grid product."""
        return self.samples * math.prod(len(p.values) for p in self.grids)

    def values(self, k):
        """Sample k's value of every parameter: {path: value} (plain Python numbers, strings
        or lists, ready for YAML)."""
        if not 0 <= k < self.size:
            raise SweepError(f"sweep {self.name}: sample {k} out of range (0..{self.size - 1})")
        grids = self.grids
        points = list(itertools.product(*[range(len(p.values)) for p in grids]))
        point = dict(zip([p.path for p in grids], points[k // self.samples] if grids else ()))
        rng = np.random.default_rng([self.seed, k])
        out = {}
        for p in self.parameters:
            if p.kind == "grid":
                v = p.values[point[p.path]]
            elif p.kind == "uniform":
                v = float(rng.uniform(p.values[0], p.values[1]))
            elif p.kind == "normal":
                v = float(rng.normal(p.values[0], p.values[1]))
            elif p.kind == "integers":
                v = int(rng.integers(p.values[0], p.values[1] + 1))
            else:
                v = p.values[int(rng.integers(len(p.values)))]
            out[p.path] = v
        return out

    def overrides(self, k):
        """Sample k's values as a nested dict of scenario fields."""
        return nest(self.values(k))


def nest(flat):
    """{"a.b.c": v} -> {"a": {"b": {"c": v}}} (paths sharing a prefix share the dict)."""
    out = {}
    for path, v in flat.items():
        node = out
        names = path.split(".")
        for name in names[:-1]:
            node = node.setdefault(name, {})
        node[names[-1]] = v
    return out


def merge(base, top):
    """A copy of nested dict ``base`` with ``top`` laid over it (dicts merge, the rest
    replaces)."""
    out = dict(base)
    for k, v in top.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def scenario_text(base_text, overrides):
    """One --scenario_text: the YAML ``base_text`` (or None) with ``overrides`` over it."""
    base = yaml_load(data=base_text) if base_text else {}
    if base is None:
        base = {}
    if not isinstance(base, dict):
        raise SweepError(f"--scenario_text: expected a YAML mapping, got {base_text!r}")
    return flow(merge(base, overrides))


def flow(value):
    """``value`` as one-line YAML flow text (what --scenario_text takes on a command line)."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {flow(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(flow(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, np.integer, np.floating)):
        return repr(float(value)) if isinstance(value, (float, np.floating)) else str(int(value))
    return yaml_dump(str(value)).strip().removesuffix("...").strip()


def _parameter(where, path, spec):
    if not isinstance(path, str) or not path or any(not part for part in path.split(".")):
        raise SweepError(f"{where}: {path!r} is not a scenario field path (names joined by dots)")
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in KINDS:
        raise SweepError(f"{where}.{path}: expected one of {{uniform: [lo, hi]}}, "
                         f"{{normal: [mean, std]}}, {{choice: [...]}}, {{grid: [...]}}, "
                         f"{{integers: [lo, hi]}}; got {spec!r}")
    kind, values = next(iter(spec.items()))
    here = f"{where}.{path}.{kind}"
    if not isinstance(values, list) or not values:
        raise SweepError(f"{here}: expected a non-empty list, got {values!r}")
    if kind in ("uniform", "normal"):
        if len(values) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                       and math.isfinite(v) for v in values):
            raise SweepError(f"{here}: expected two finite numbers, got {values!r}")
        if kind == "uniform" and not values[0] < values[1]:
            raise SweepError(f"{here}: need lo < hi, got {values!r}")
        if kind == "normal" and not values[1] > 0:
            raise SweepError(f"{here}: the standard deviation must be positive, got {values[1]!r}")
        values = [float(v) for v in values]
    if kind == "integers":
        if len(values) != 2 or not all(isinstance(v, int) and not isinstance(v, bool)
                                       for v in values) or not values[0] <= values[1]:
            raise SweepError(f"{here}: expected two whole numbers lo <= hi, got {values!r}")
    return Parameter(path=path, kind=kind, values=values)


def _region(where, body, params):
    if body is None:
        return None
    if not isinstance(body, dict) or set(body) - {"parameter", "recovered_error", "rate"}:
        raise SweepError(f"{where}: expected {{parameter, recovered_error, rate}}, got {body!r}")
    region = RegionSettings(**body) if "parameter" in body else None
    if region is None or not isinstance(params.get(region.parameter), dict) or \
            "grid" not in params[region.parameter]:
        raise SweepError(f"{where}.parameter: must name one of the sweep's grid parameters, "
                         f"got {body.get('parameter')!r}")
    if not region.recovered_error > 0 or not 0 < region.rate < 1:
        raise SweepError(f"{where}: need recovered_error > 0 and 0 < rate < 1, got {body!r}")
    return region


def parse_sweeps(data, source):
    """{name: SweepSpec} from a loaded sweep file's mapping; errors name ``source``."""
    if not isinstance(data, dict) or not data:
        raise SweepError(f"{source}: expected a mapping of sweep names to sweeps")
    sweeps = {}
    for name, body in data.items():
        where = f"{source} [{name}]"
        if not isinstance(body, dict):
            raise SweepError(f"{where}: expected a mapping with samples, seed, parameters")
        unknown = set(body) - {"samples", "seed", "parameters", "description",
                               "region_of_attraction"}
        if unknown:
            raise SweepError(f"{where}: unknown field(s) {sorted(unknown)} (a sweep has "
                             "samples, seed, parameters, description, region_of_attraction)")
        samples, seed = body.get("samples", 1), body.get("seed", 0)
        if not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
            raise SweepError(f"{where}.samples: must be a whole number >= 1, got {samples!r}")
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise SweepError(f"{where}.seed: must be a whole number >= 0, got {seed!r}")
        params = body.get("parameters") or {}
        if not isinstance(params, dict) or not params:
            raise SweepError(f"{where}.parameters: expected a mapping of scenario field paths "
                             "to distributions")
        sweeps[name] = SweepSpec(
            name=name, samples=samples, seed=seed, description=str(body.get("description", "")),
            parameters=[_parameter(f"{where}.parameters", p, s) for p, s in params.items()],
            region=_region(f"{where}.region_of_attraction", body.get("region_of_attraction"),
                           params))
    return sweeps


def load_sweep(sweep_file, sweep_name, sweep_text=None):
    """The named SweepSpec of a sweep file, with ``sweep_text`` (YAML) laid over its entry."""
    try:
        data = yaml_load(filename=sweep_file)
    except (OSError, RuntimeError) as e:
        raise SweepError(f"{sweep_file}: cannot read it as YAML ({e})") from None
    if not isinstance(data, dict) or sweep_name not in data:
        names = ", ".join(data) if isinstance(data, dict) else "none"
        raise SweepError(f"{sweep_file}: no sweep {sweep_name!r} (it has {names})")
    body = data[sweep_name]
    if sweep_text:
        try:
            top = yaml_load(data=sweep_text)
        except RuntimeError as e:
            raise SweepError(f"--sweep_text: not YAML ({e})") from None
        if not isinstance(top, dict):
            raise SweepError(f"--sweep_text: expected a YAML mapping, got {sweep_text!r}")
        body = merge(body if isinstance(body, dict) else {}, top)
    return parse_sweeps({sweep_name: body}, sweep_file)[sweep_name]
