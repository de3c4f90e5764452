"""PAC/CAC gains refined on several loops at once, so one design holds on the lab's link.

A single-model refinement (loop_design.design_on_full_loop) tolerates the delay it was
designed for and little more: on two_quad_rod, refined for 30 ms the rod flies 40 ms of
mocap latency and crashes at 50 ms; refined for 90 ms it flies 70 ms but settles about
twice as slowly at zero latency. Which works depends on the lab's WiFi.

The robust design minimises the sum of the full-loop costs of a set of models with the
same gains (Moerder & Calise's multi-model output feedback):

    min_K  sum_i J_i(K) / J_i(K_start),   J_i the cost of A_i - B_i K C_i shifted by beta

one model per delay in ``robust_delays_s`` (a Pade(1,1) on every error, as the single
design) for the nominal mechanism and for the payload mass (with its inertia, a heavier
payload of the same shape) and every cable's length each off by +-``robust_spread``. The
zero-delay model keeps the gains fast where the link is good, the long delays keep them
stable where it is not, the perturbations keep them stable with a payload that is not
quite the one on file. Normalising by the start's cost gives each model the same say.

It starts from the single-model design at the longest delay. Where that start is not
stable on a model (at 80 ms, the short cables), rounds shift each model's cost just past
its own slowest mode until every model is stable (refine_structured_lqr's rounds, for all
at once; a clear error names the models if 30 rounds do not do it). Every model must end
Hurwitz with the design margin: ``robust_design`` verifies that and reports each model's
spectral abscissa. docs/linearization.md section 7 gives what it measured.
"""

import dataclasses

import numpy as np

from ..control.follower import error_gain
from .gains import _lbfgs
from ..model.truth import TruthSettings
from .loop_design import (_FlagLoop, _gauss_newton_preconditioner, _single_threaded_blas,
                          design_on_full_loop, gains_from_error_gain, refinement_problem)


@dataclasses.dataclass
class DesignPoint:
    """One model the robust design holds on."""

    label: str        # e.g. "delay 40 ms, payload mass x1.2"
    params: object    # the SystemParams of the mechanism, perturbed
    delay_s: float    # the Pade-modelled delay on every error, s


# Rounds of shifted costs before the design gives up on stabilising every model.
MAX_ROUNDS = 30


def design_points(params, settings):
    """Every delay of ``settings.robust_delays_s`` with the nominal mechanism and with the
    payload mass and the cable lengths each scaled by 1 -+ settings.robust_spread."""
    spread = float(settings.robust_spread)
    mechanisms = [("nominal", params)]
    if spread > 0:
        for s in (1.0 - spread, 1.0 + spread):
            mechanisms += [
                (f"payload mass x{s:g}",
                 TruthSettings(payload_mass_scale=s, payload_inertia_scale=s).apply(params)),
                (f"cable length x{s:g}", TruthSettings(cable_length_scale=s).apply(params))]
    return [DesignPoint(f"delay {1000 * d:g} ms, {label}", p, float(d))
            for d in settings.robust_delays_s for label, p in mechanisms]


class _Sum:
    """sum_i w_i J_i(K) on the PAC/CAC pattern and its gradient; info carries the weighted
    sum of the models' C L C^T (for loop_design's Gauss-Newton preconditioner) and each
    model's spectral abscissa."""

    def __init__(self, loops, sigmas, weights, mask):
        self.loops, self.sigmas, self.weights, self.mask = loops, sigmas, weights, mask

    def full(self, theta):
        """K on every follower row from the pattern entries theta."""
        K = np.zeros(self.mask.shape)
        K[self.mask] = theta
        return K

    def __call__(self, theta):
        """(cost, gradient, info): cost inf (gradient None) if any model is not stable."""
        K = self.full(theta)
        total, grad, M, abscissas = 0.0, np.zeros(self.mask.shape), 0.0, []
        for loop, sigma, w in zip(self.loops, self.sigmas, self.weights):
            J, g, info = loop(K, sigma)
            if not np.isfinite(J):
                return np.inf, None, {}
            total += w * J
            grad += w * g
            M = M + w * info["M"]
            abscissas.append(info["abscissa"])
        return total, grad[self.mask], dict(M=M, abscissas=abscissas)


def robust_design(scenario, start_gains, params=None, settings=None, margin=0.05):
    """Refine PAC/CAC on every design point at once; returns (FollowerGains, report dict).

    start_gains: the design-model gains (what the single-model refinement starts from).
    """
    params = params or scenario.system.build()
    settings = settings or scenario.gain_design
    settings.validate()
    longest = max(settings.robust_delays_s)
    start, start_report = design_on_full_loop(
        scenario, start_gains, params, dataclasses.replace(settings, design_delay_s=longest),
        margin)
    points = design_points(params, settings)
    with _single_threaded_blas():
        loops, mask, R = [], None, None
        for p in points:
            A, B, C, Q, R, mask, _ = refinement_problem(
                scenario, start_gains, p.params, dataclasses.replace(settings,
                                                                     design_delay_s=p.delay_s))
            loops.append(_FlagLoop(A, B, C, Q, R, np.identity(A.shape[0])))
        K0 = error_gain(start, params.n)
        # The summed curvature of every model: each's Anderson-Moore curvature, weighted.
        precondition = _gauss_newton_preconditioner(R, mask)
        fixed = max(loop.fixed_abscissa for loop in loops)
        beta = min(float(settings.decay_rate), -fixed - margin)
        start_abscissa = [loop.movable_abscissa(K0) for loop in loops]
        K, iterations, rounds = K0, 0, 0
        while True:
            abscissa = [loop.movable_abscissa(K) for loop in loops]
            final = all(a < -margin for a in abscissa)
            if not final and rounds >= MAX_ROUNDS:
                raise RuntimeError(
                    "robust gain design: could not stabilise every model: " + "; ".join(
                        f"{p.label} ({a:.3g} 1/s)" for p, a in zip(points, abscissa)
                        if a >= -margin) + "; narrow gain_design.robust_delays_s or "
                    "robust_spread")
            rounds += 1
            # Each model's cost is weighted by exp(2 beta t) or, where the gains decay more
            # slowly than beta (or not at all), shifted just past its own slowest mode:
            # finite, and minimising it pulls that mode left (refine_structured_lqr's rounds,
            # here for all models at once) until every model is stable.
            sigmas = [max(-beta, a + 0.1) for a in abscissa]
            if final:       # a finite cost then keeps every model inside the margin
                sigmas = [min(s, -margin) for s in sigmas]
            objective = _Sum(loops, sigmas, [1.0 / loop(K, s)[0] for loop, s in
                                             zip(loops, sigmas)], mask)
            theta, total, it = _lbfgs(
                objective, K[mask], settings.refine_iterations if final else 100,
                precondition=precondition, settle=1e-7 if final else 0.0,
                stop=None if final else lambda J, info: max(info["abscissas"]) < -margin)
            iterations += it
            K = objective.full(theta)
            if final:
                break
        abscissas = [loop.movable_abscissa(K) for loop in loops]
        full_abscissas = [max(a, loop.fixed_abscissa) for a, loop in zip(abscissas, loops)]
    failing = [(p.label, a) for p, a in zip(points, full_abscissas) if a >= -margin]
    if failing:
        raise RuntimeError("robust gain design: not Hurwitz with margin "
                           f"{margin:g} 1/s on " + "; ".join(
                               f"{label} ({a:.3g} 1/s)" for label, a in failing))
    report = dict(
        start=dict(delay_s=longest, **start_report),
        cost=float(total), iterations=iterations, rounds=rounds,
        robust_spread=float(settings.robust_spread),
        decay_rate=beta,
        models=[dict(label=p.label, delay_s=p.delay_s, start_spectral_abscissa=a0,
                     spectral_abscissa=a)
                for p, a0, a in zip(points, start_abscissa, full_abscissas)],
        full_loop_spectral_abscissa=max(full_abscissas))
    return gains_from_error_gain(K, params.n), report
