"""A scenario's gains and the verification report ``qpdrake linearize`` prints.

``resolve_gains`` returns the scenario's saved gains or designs them (design model, then
refined on the full loop); ``analyze_scenario`` linearizes the whole nonlinear loop with
Drake at hover, removes the named uncontrollable modes (found on the vehicles alone, so no
feedback can move them) and reports the rest.
"""

import copy
import dataclasses

import numpy as np

from ..control.loop import build_closed_loop
from .controllability import kalman_decomposition, uncontrollable_rotation_axis
from .coordinates import MinimalLayout
from .full_loop import describe_modes, full_loop_names, linearize_closed_loop, linearize_vehicles
from .gains import FollowerGains, baseline_follower_gains, design_follower_gains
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


# Designs already made in this process, by everything they depend on: the robust design
# takes 1.5-3 s, and a test run or a session of flights asks for the same gains many times.
_DESIGNED = {}


def resolve_gains(scenario, params):
    """The scenario's saved gains, or freshly designed ones, with the axis whose spin their
    errors leave out (FollowerGains.invariant_axis) taken from the mechanism.

    Returns (gains, report): report is None for saved or baseline gains, else a
    dict with the design-model result and, when refined, the full-loop result.
    """
    key = repr((params, scenario.gains, scenario.pac_cac, scenario.gain_design,
                scenario.leader, scenario.thrust_map, list(scenario.target),
                scenario.follower_errors))
    if key not in _DESIGNED:
        gains, report = _resolve_gains(scenario, params)
        axis = (uncontrollable_spin_axis(params) if scenario.follower_errors == "spin_invariant"
                else np.zeros(3))
        _DESIGNED[key] = dataclasses.replace(gains, invariant_axis=axis.tolist()), report
        while len(_DESIGNED) > 32:
            _DESIGNED.pop(next(iter(_DESIGNED)))
    return copy.deepcopy(_DESIGNED[key])


def _resolve_gains(scenario, params):
    if scenario.gains.num_followers:
        return scenario.gains, None
    if params.n < 2 or not scenario.pac_cac:
        zero = np.zeros((3 * max(params.n - 1, 0), MinimalLayout(params.n).size))
        return FollowerGains.from_matrix(zero, params.n), None
    settings = scenario.gain_design.check()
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


def analyze_scenario(scenario, margin=0.1):
    """Everything ``qpdrake linearize`` reports, as a JSON-ready dict.

    margin (1/s): the closed loop counts as verified when every eigenvalue other
    than the named uncontrollable ones has real part below -margin.
    """
    params = scenario.system.build()
    gains, design = resolve_gains(scenario, params)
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
    return report, gains
