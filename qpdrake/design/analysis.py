"""A scenario's gains and the verification report ``qpdrake linearize`` prints.

``gains_for`` returns the scenario's saved gains or designs them (design model, then
refined on the full loop); ``analyze_scenario`` linearizes the whole nonlinear loop with
Drake at hover, removes the named uncontrollable modes (found on the vehicles alone, so no
feedback can move them) and reports the rest.
"""

import copy
import dataclasses
import functools
import hashlib
import json
import os
from pathlib import Path

import numpy as np

from ..common.keys import canonical_key, json_ready
from ..control.loop import build_closed_loop
from .controllability import kalman_decomposition, uncontrollable_rotation_axis
from .coordinates import MinimalLayout
from .full_loop import describe_modes, full_loop_names, linearize_closed_loop, linearize_vehicles
from ..control.gains import FollowerGains
from .gains import baseline_follower_gains, design_follower_gains, gains_from_matrix
from .linearize import analytic_design_model
from .loop_design import design_on_full_loop
from .robust_design import robust_design


def _pairs(eigs):
    return [[float(e.real), float(e.imag)] for e in sorted(eigs, key=lambda e: (-e.real, e.imag))]


def uncontrollable_spin_axis(params):
    """The payload-frame axis the cables cannot turn the payload about (the rod's), from the
    Kalman decomposition of the design model; zeros when every rotation is controllable."""
    dm = analytic_design_model(params)
    dec = kalman_decomposition(dm.A0, dm.B0, dm.names, params.arrays()["rho"])
    return uncontrollable_rotation_axis(dec, dm.names)


@dataclasses.dataclass(frozen=True)
class DesignInputs:
    """Everything a follower-gain design depends on, and nothing else: the design cache's
    key (design_key). A scenario field that changes the design belongs here."""

    nominal: object               # SystemParams the design is made on
    saved: object                 # the scenario's saved FollowerGains (used when not empty)
    pac_cac: bool                 # False: zero gains (followers hold hover)
    settings: object              # GainDesignSettings
    leader: object                # LeaderModel (the loop the full-loop refinement closes)
    thrust_map: str               # "small_angle" or "exact"
    target: tuple                 # payload hover point, m
    follower_errors: str          # "spin_invariant" or "plain"

    @classmethod
    def of(cls, scenario, nominal):
        """The inputs ``scenario``'s design on ``nominal`` reads."""
        return cls(nominal=nominal, saved=scenario.gains, pac_cac=scenario.pac_cac,
                   settings=scenario.gain_design, leader=scenario.leader,
                   thrust_map=scenario.thrust_map,
                   target=tuple(float(v) for v in scenario.target),
                   follower_errors=scenario.follower_errors)

    @property
    def designs(self):
        """True when gains_for designs (rather than copies saved gains or zeros)."""
        return self.pac_cac and not self.saved.num_followers and self.nominal.n >= 2


def design_key(inputs):
    """The cache key of a design: its inputs (DesignInputs) as canonical JSON (common.keys)."""
    return canonical_key(inputs)


# The design cache. Designs take 3 s (rod) to 6 s (triangle), and a test run, a session of
# flights or a sweep asks for the same gains many times, so each design is remembered by its
# key (design_key): in this process (the newest _MEMORY_ENTRIES), and on disk, shared by
# every process (a sweep's workers, the ground station, a second CLI run), in
# design_cache_dir(). A disk entry is also keyed on the source of the whole package, so an
# edit anywhere in qpdrake designs afresh; an unreadable or unwritable entry is ignored.
_DESIGNED = {}
_MEMORY_ENTRIES = 32
_DISK_ENTRIES = 256          # the newest kept on disk


def design_cache_dir():
    """The folder of designs remembered on disk (module comment)."""
    root = os.environ.get("QPDRAKE_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "qpdrake")
    return Path(root) / "designs"


@functools.cache
def _source_digest():
    """sha256 of every module of the package (paths and contents)."""
    digest = hashlib.sha256()
    package = Path(__file__).resolve().parents[1]
    for path in sorted(package.rglob("*.py")):
        digest.update(str(path.relative_to(package)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def _disk_path(key):
    return design_cache_dir() / (hashlib.sha256(
        (key + _source_digest()).encode()).hexdigest()[:32] + ".json")


def _load_design(key):
    try:
        with open(_disk_path(key)) as f:
            entry = json.load(f)
        if entry.get("key") != key:          # a hash collision, or another file
            return None
        return FollowerGains(**entry["gains"]), entry["report"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _store_design(key, gains, report):
    path = _disk_path(key)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        temp = path.with_suffix(f".{os.getpid()}.tmp")
        temp.write_text(json.dumps(dict(key=key, gains=json_ready(gains),
                                        report=json_ready(report))))
        os.replace(temp, path)              # whole or not at all, for a reader elsewhere
        entries = sorted(path.parent.glob("*.json"), key=lambda p: p.stat().st_mtime)
        for old in entries[:-_DISK_ENTRIES]:
            old.unlink(missing_ok=True)
    except OSError:
        pass


def gains_for(scenario, nominal):
    """The follower gains ``scenario`` flies on the model ``nominal``: its saved ones, zeros
    when PAC/CAC is off, else designed (remembered in the design cache above), with the axis
    whose spin their errors leave out (FollowerGains.invariant_axis) taken from the
    mechanism. Only the top layer calls this (qpdrake.resolve.design_gains).

    Returns (gains, report): report is None for saved or baseline gains, else a
    dict with the design-model result and, when refined, the full-loop result.
    """
    inputs = DesignInputs.of(scenario, nominal)
    key = design_key(inputs)
    if key not in _DESIGNED:
        stored = _load_design(key) if inputs.designs else None
        if stored is None:
            gains, report = _make_gains(scenario, nominal)
            axis = (uncontrollable_spin_axis(nominal)
                    if scenario.follower_errors == "spin_invariant" else np.zeros(3))
            stored = dataclasses.replace(gains, invariant_axis=axis.tolist()), report
            if inputs.designs:
                _store_design(key, *stored)
        _DESIGNED[key] = stored
        while len(_DESIGNED) > _MEMORY_ENTRIES:
            _DESIGNED.pop(next(iter(_DESIGNED)))
    return copy.deepcopy(_DESIGNED[key])


def _make_gains(scenario, params):
    if scenario.gains.num_followers:
        return scenario.gains, None
    if params.n < 2 or not scenario.pac_cac:
        zero = np.zeros((3 * max(params.n - 1, 0), MinimalLayout(params.n).size))
        return gains_from_matrix(zero, params.n), None
    settings = scenario.gain_design.validate()
    if settings.method == "baseline":
        return baseline_follower_gains(params, settings), None
    result = design_follower_gains(params, scenario.leader, settings)
    report = dict(design_model=dict(
        cost=result.cost, initial_cost=result.initial_cost, initialisation=result.initialisation,
        iterations=result.iterations, decay_rate=result.decay_rate,
        spectral_abscissa=result.spectral_abscissa))
    gains = result.gains
    if settings.refine_on_full_loop and settings.models == "robust":
        gains, report["robust"] = robust_design(scenario, gains, params, settings)
    elif settings.refine_on_full_loop:
        gains, report["full_loop"] = design_on_full_loop(scenario, gains, params, settings)
    return gains, report


def analyze_scenario(setup, margin=0.1):
    """Everything ``qpdrake linearize`` reports on a resolved set-up with its gains
    (qpdrake.resolve: scenario, nominal, gains, design_report), as a JSON-ready dict.

    margin (1/s): the closed loop counts as verified when every eigenvalue other
    than the named uncontrollable ones has real part below -margin.
    """
    scenario, params, gains, design = (setup.scenario, setup.nominal, setup.gains,
                                       setup.design_report)
    dm = analytic_design_model(params)
    design_dec = kalman_decomposition(dm.A0, dm.B0, dm.names, params.arrays()["rho"])
    loop = build_closed_loop(scenario, params, gains)
    A, invariance = linearize_closed_loop(loop, scenario.target)
    dec = linearize_vehicles(params, scenario.target).decomposition
    names = full_loop_names(params.n)
    controllable = np.linalg.eigvals(dec.restrict(A))
    abscissa = float(np.max(controllable.real))
    slowest = controllable[np.argmax(controllable.real)]
    damping = float(-slowest.real / abs(slowest)) if abs(slowest) > 0 else None
    oscillatory = controllable[np.abs(controllable.imag) > 1e-6]
    slow_osc = oscillatory[np.argmax(oscillatory.real)] if len(oscillatory) else None
    report = dict(
        n=params.n,
        open_loop_eigenvalues=_pairs(np.linalg.eigvals(dm.A0)),
        closed_loop_eigenvalues=_pairs(np.linalg.eigvals(A)),
        closed_loop_controllable_eigenvalues=_pairs(controllable),
        spectral_abscissa=abscissa,
        slowest_mode=dict(eigenvalue=[float(slowest.real), float(slowest.imag)],
                          damping_ratio=damping),
        slowest_oscillatory_mode=None if slow_osc is None else dict(
            eigenvalue=[float(slow_osc.real), abs(float(slow_osc.imag))],
            damping_ratio=float(-slow_osc.real / abs(slow_osc))),
        margin=margin,
        verified=bool(abscissa < -margin),
        failing_modes=describe_modes(A, dec.Vc, names, -margin),
        uncontrollable_modes=[m.as_dict() for m in design_dec.modes],
        full_loop_uncontrollable_eigenvalues=_pairs(np.linalg.eigvals(dec.uncontrollable_block(A)))
        if dec.num_uncontrollable else [],
        tangent_invariance_error=invariance,
        pac_cac=scenario.pac_cac,
        gains=dict(K_eta0=gains.K_eta0, K_eta0dot=gains.K_eta0dot, K_xi=gains.K_xi,
                   K_xidot=gains.K_xidot),
        gain_source="scenario" if scenario.gains.num_followers
        else "none (PAC/CAC off)" if not scenario.pac_cac else scenario.gain_design.method,
    )
    if design is not None:
        report["design"] = design
    return report
