"""PAC/CAC gains designed on the loop that flies, not only on the paper's design model.

The design model assumes each thrust vector follows its command instantly. Real
quads tilt through their onboard attitude PID (about 25 rad/s for the PlutoX),
and design-model gains that are cheap in thrust can close a fast loop through
that lag: the follower's roll rate goes unstable near 19 rad/s for the paper's
rod. So the gains are refined on Drake's linearization of the full loop:

    z' = (A_base - B_f K_err C_f) z

where z are the reduced full-loop coordinates (full_loop.full_loop_names),
K_err holds PAC/CAC in exactly the paper's pattern acting on the online errors
(FollowerErrors), B_f is the effect of the followers' thrust-vector deviations
through ThrustToAttitude and the PIDs, and A_base is everything else (vehicles,
PIDs, leader pilot). Every piece is a Drake ``Linearize`` of the real systems.

The refinement (refine_structured_lqr) solves structured_lqr's problem faster by using
that A_base - B_f K C_f is affine in K: the reachable subspace of (A, B_f) and the
unobservable one of (A, C_f) are invariant whatever K is. In a basis adapted to them the
loop is block triangular and only one diagonal block moves with K (_FlagLoop). The others
hold the quads' yaw loops (yaw, its rate and its PID integral: -0.26 and -6.3 +- 4.6j 1/s,
which no thrust vector reaches) and some of the delay states (-2/tau). The slowest caps
the decay rate at 0.26 - margin = 0.21 1/s for these loops; the plain iteration finds that
by stalling (about 60 % of its cost evaluations at n = 8), here it is known up front.
"""

import contextlib
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.linalg.lapack import dtrsyl as _trsyl
from pydrake.systems.primitives import Linearize
from threadpoolctl import threadpool_limits

from .controllability import controllable_subspace
from .coordinates import MinimalLayout
from .full_loop import full_loop_names, linearize_vehicles
from ..control.follower import ErrorLayout, FollowerErrors, error_gain
from ..control.leader import make_leader_pilot
from ..control.gains import FollowerGains
from .gains import _cost_and_grad, _lbfgs, structured_lqr
from ..model.hover import hover_equilibrium
from ..model.plant import PayloadQuadsPlant
from ..control.thrust_map import ThrustToAttitude


@dataclass
class LoopModel:
    """Linear full loop as a function of the PAC/CAC gains on the errors."""

    A_base: np.ndarray   # reduced full loop with PAC/CAC off
    B_f: np.ndarray      # followers' thrust-vector deviation (3(n-1)) -> z'
    C_f: np.ndarray      # z -> online errors (ErrorLayout(n).size)
    names: list
    decomposition: object  # Kalman decomposition of the vehicles (uncontrollable modes)

    def A(self, K_err):
        """Closed-loop reduced A (1/s) for PAC/CAC K_err on the errors."""
        return self.A_base - self.B_f @ K_err @ self.C_f


def gains_from_error_gain(K_err, n):
    """FollowerGains (N/rad, N s/rad) from K_err on the errors (the inverse of error_gain)."""
    E = ErrorLayout(n)
    return FollowerGains.from_columns(K_err, n, E.e_R0, E.e_Omega0, E.e_q, E.e_omega)


def error_pattern(n):
    """Boolean mask of the K_err entries PAC/CAC may use: the payload's errors and its own."""
    E = ErrorLayout(n)
    mask = np.zeros((3 * E.num_followers, E.size), dtype=bool)
    for j in range(E.num_followers):
        rows = slice(3 * j, 3 * j + 3)
        for part in (E.payload, E.e_q(j), E.e_omega(j)):
            mask[rows, part] = True
    return mask


def _stateless_jacobian(system, inputs, input_index=0):
    """D = d output / d input ``input_index`` of a stateless system at the given inputs."""
    context = system.CreateDefaultContext()
    for k, value in enumerate(inputs):
        system.get_input_port(k).FixValue(context, value)
    lin = Linearize(system, context, input_port_index=system.get_input_port(input_index).get_index(),
                    output_port_index=system.get_output_port(0).get_index())
    return lin.D()


def loop_model(scenario, params=None):
    """Assemble LoopModel for a scenario from Drake linearizations of its systems."""
    params = params or scenario.system.build()
    n = params.n
    target = np.asarray(scenario.target, float)
    plant = PayloadQuadsPlant(params)
    x_hover = plant.layout.pack(plant.HoverState(x0=target))
    hover = hover_equilibrium(params, check_thrust_limits=False)
    vehicles = linearize_vehicles(params, target)
    A_v, B_v, T_plant = vehicles.A, vehicles.B, vehicles.T_plant
    leader = make_leader_pilot(params, scenario.leader, scenario.thrust_map)
    D_leader = _stateless_jacobian(leader, [x_hover, target], 0)
    # The spin-invariant errors differ from the plain ones only along the uncontrollable
    # spin, which the design leaves out, so the plain errors' Jacobian serves both.
    errors = FollowerErrors(n)
    C_e = _stateless_jacobian(errors, [x_hover], 0)
    to_attitude = ThrustToAttitude(params.quads[1:], hover.thrusts[1:], mode=scenario.thrust_map)
    D_map = _stateless_jacobian(to_attitude, [hover.thrust_vectors[1:].ravel()], 0)
    A_base = A_v + B_v[:, :4] @ D_leader @ T_plant
    B_f = B_v[:, 4:] @ D_map
    C_f = C_e @ T_plant
    return LoopModel(A_base=A_base, B_f=B_f, C_f=C_f, names=full_loop_names(n),
                     decomposition=vehicles.decomposition)


def loop_weights(params, settings):
    """Q on the reduced full-loop coordinates, R on the followers' thrust deviations."""
    n = params.n
    L = MinimalLayout(n, quad_attitudes=True, pid_integrals=True)
    q = np.zeros(L.size)
    q[L.dx0] = settings.position ** -2
    q[L.eta0] = settings.payload_attitude ** -2
    q[L.s] = settings.cable_angle ** -2
    q[L.zeta] = settings.quad_attitude ** -2
    q[L.dx0_rate] = settings.velocity ** -2
    q[L.eta0_rate] = settings.angular_rate ** -2
    q[L.s_rate] = settings.angular_rate ** -2
    q[L.zeta_rate] = settings.quad_rate ** -2
    # PID integrals (rad s) weighted like a quad tilt held for 1 s.
    q[L.pid] = settings.quad_attitude ** -2
    return np.diag(q), np.identity(3 * (n - 1)) * settings.thrust ** -2


@contextlib.contextmanager
def _single_threaded_blas():
    """BLAS on one thread inside the block (threadpoolctl), restored after.

    The refinement's matrices (100-300 states) are too small for threads to pay. On the
    2-core benchmark machine (min of 5): a cost evaluation at n = 16 takes 49 ms on one
    thread and 146 ms on two; the n = 8 refinement 1.5 s against 6-15 s on two threads
    while another process keeps a core busy.
    """
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _invariant_flag(A, B, C, tol=1e-6):
    """Orthonormal [W1, W2, W3, W4] in which A - B K C is block upper triangular for every K.

    W1 spans reachable-and-unobservable, W1 + W2 the reachable subspace of (A, B), W1..W3
    its sum with the unobservable one of (A, C). C W1 = 0 and B has nothing on W3, W4, so
    the W1, W3 and W4 diagonal blocks are the same whatever K is.
    """
    N = A.shape[0]
    reach = controllable_subspace(A, B)
    observable = controllable_subspace(A.T, C.T)
    W1 = W3 = np.zeros((N, 0))
    if observable.shape[1] < N:
        unobs = scipy.linalg.null_space(observable.T)
        outside, s, Vt = np.linalg.svd(unobs - reach @ (reach.T @ unobs), full_matrices=False)
        W1 = np.linalg.qr(unobs @ Vt[s <= tol].T)[0]
        W3 = outside[:, s > tol]
    W2 = reach @ scipy.linalg.null_space((reach.T @ W1).T) if W1.shape[1] else reach
    W123 = np.hstack([W1, W2, W3])
    W4 = scipy.linalg.null_space(W123.T) if W123.shape[1] < N else np.zeros((N, 0))
    return [W1, W2, W3, W4]


def _lyapunov_tri(T, F, transpose):
    """Symmetric X with T^T X + X T = F (transpose) or T X + X T^T = F; T in real Schur form.

    Halving T (recursive blocking, Jonsson & Kagstrom) leaves trsyl the diagonal blocks
    and the off-diagonal Sylvester pieces and does the rest as matrix products; with the
    symmetry, 1.6 (150 states) to 3 (290) times faster than one trsyl call, measured.
    Only F's diagonal blocks and upper off-diagonal block are read.
    """
    n = T.shape[0]
    if n <= 64:
        trans = ("T", "N") if transpose else ("N", "T")
        X, scale, info = _trsyl(T, T, F, trana=trans[0], tranb=trans[1])
        if info < 0:
            raise np.linalg.LinAlgError(f"trsyl: illegal argument {-info}")
        return X / scale
    k = n // 2 + (1 if T[n // 2, n // 2 - 1] != 0.0 else 0)    # never cut a 2x2 block
    T11, T12, T22 = T[:k, :k], T[:k, k:], T[k:, k:]
    X = np.empty_like(F)
    first, last = (slice(0, k), slice(k, n)) if transpose else (slice(k, n), slice(0, k))
    X[first, first] = _lyapunov_tri(T[first, first], F[first, first], transpose)
    if transpose:       # T11^T X12 + X12 T22 = F12 - X11 T12
        rhs, trans = F[:k, k:] - X[:k, :k] @ T12, ("T", "N")
    else:               # T11 X12 + X12 T22^T = F12 - T12 X22
        rhs, trans = F[:k, k:] - T12 @ X[k:, k:], ("N", "T")
    X12, scale, info = _trsyl(T11, T22, rhs, trana=trans[0], tranb=trans[1])
    if info < 0:
        raise np.linalg.LinAlgError(f"trsyl: illegal argument {-info}")
    X[:k, k:] = X12 / scale
    X[k:, :k] = X[:k, k:].T
    W = T12.T @ X[:k, k:] if transpose else T12 @ X[k:, :k]
    X[last, last] = _lyapunov_tri(T[last, last], F[last, last] - W - W.T, transpose)
    return X


class _FlagLoop:
    """_cost_and_grad's cost and gradient of A - B K C - sigma I, in the invariant flag.

    The fixed diagonal blocks are put in real Schur form once; per evaluation only the
    K-dependent block is, and the Lyapunov equations use the blocked solver.
    """

    def __init__(self, A, B, C, Q, R, Sigma, leak_tol=1e-8):
        """Change to flag coordinates, check the structure holds, factor the fixed blocks."""
        N = A.shape[0]
        W = _invariant_flag(A, B, C)
        dims = [w.shape[1] for w in W]
        W = np.hstack(W)
        At, Bt, Ct = W.T @ A @ W, W.T @ B, C @ W
        edges = np.cumsum([0] + dims)
        blocks = [slice(edges[i], edges[i + 1]) for i in range(4)]
        below = np.zeros((N, N), bool)
        for i in range(4):
            for j in range(i):
                below[blocks[i], blocks[j]] = True
        leak = max(np.abs(At[below]).max(initial=0.0) / max(np.abs(A).max(), 1e-300),
                   np.abs(Bt[edges[2]:]).max(initial=0.0) / max(np.abs(B).max(), 1e-300),
                   np.abs(Ct[:, blocks[0]]).max(initial=0.0) / max(np.abs(C).max(), 1e-300))
        if leak > leak_tol:     # subspaces not resolved cleanly: everything is movable
            W, dims, below = np.identity(N), [0, N, 0, 0], np.zeros((N, N), bool)
            At, Bt, Ct = A.copy(), B.copy(), C.copy()
            blocks = [slice(0, 0), slice(0, N), slice(N, N), slice(N, N)]
        # What is left below the blocks is rounding in the subspaces (1e-10 of A); zeroing
        # it makes the structure exact, so cost and gradient stay consistent.
        At[below] = 0.0
        Bt[blocks[2].start:] = 0.0
        Ct[:, blocks[0]] = 0.0
        self.A, self.B, self.C, self.R = At, Bt, Ct, R
        self.Q, self.Sigma = W.T @ Q @ W, W.T @ Sigma @ W
        # W is orthonormal to rounding, so an identity Sigma stays one.
        self.sigma_is_identity = np.array_equal(Sigma, np.identity(N))
        self.dims, self.blocks, self.below, self.movable_block = dims, blocks, below, blocks[1]
        self.U_fixed, self.T_fixed = np.zeros((N, N)), {}
        for i in (0, 2, 3):
            if dims[i]:
                T, U = scipy.linalg.schur(At[blocks[i], blocks[i]], output="real")
                self.T_fixed[i] = T
                self.U_fixed[blocks[i], blocks[i]] = U
        # Spectral abscissa of the modes no K moves (-inf if none), 1/s.
        self.fixed_abscissa = max([float(np.max(np.linalg.eigvals(T).real))
                                   for T in self.T_fixed.values()], default=-np.inf)

    def movable_abscissa(self, K):
        """Spectral abscissa (1/s) of the diagonal block K moves."""
        m = self.movable_block
        return float(np.max(np.linalg.eigvals(self.A[m, m] - self.B[m] @ K @ self.C[:, m]).real))

    def __call__(self, K, sigma):
        """(cost, gradient, info), cost inf and gradient None when not stable.

        info: the movable block's spectral abscissa (of A - B K C) and, when stable,
        M = C L C^T (L the state covariance) for the preconditioner.
        """
        m, N = self.movable_block, self.A.shape[0]
        Acl = self.A - self.B @ K @ self.C - sigma * np.identity(N)
        T2, U2 = scipy.linalg.schur(Acl[m, m], output="real")
        info = dict(abscissa=float(np.max(np.diag(T2))) + sigma)
        if np.max(np.diag(T2)) >= -1e-9 or self.fixed_abscissa - sigma >= -1e-9:
            return np.inf, None, info
        U = self.U_fixed.copy()
        U[m, m] = U2
        T = U.T @ Acl @ U
        # Exact Schur blocks back in: trsyl reads the subdiagonal to find 2x2 blocks, so
        # the rounding the products leave below the diagonal must not reach it.
        T[self.below] = 0.0
        T[m, m] = T2
        for i, Ti in self.T_fixed.items():
            T[self.blocks[i], self.blocks[i]] = Ti - sigma * np.identity(Ti.shape[0])
        Kp = K @ self.C
        X = _lyapunov_tri(T, -(U.T @ (self.Q + Kp.T @ self.R @ Kp) @ U), transpose=True)
        S = np.identity(N) if self.sigma_is_identity else U.T @ self.Sigma @ U
        Y = _lyapunov_tri(T, -S, transpose=False)
        Cu = self.C @ U
        YC = Y @ Cu.T
        info["M"] = Cu @ YC
        grad = 2.0 * (self.R @ K @ Cu - (U.T @ self.B).T @ X) @ YC
        return float(np.sum(X * S)), grad, info


def _gauss_newton_preconditioner(R, mask):
    """info -> inverse of 2 (R kron C L C^T) on the pattern: the curvature at fixed P and L.

    Its step is Anderson and Moore's for structured output feedback. As L-BFGS's initial
    Hessian it puts the gains' scales (N/rad and N s/rad on errors of different sizes) on
    one footing, so the full step is usually accepted.
    """
    rows, cols = np.nonzero(mask)
    R_pattern = R[np.ix_(rows, rows)]

    def precondition(info):
        """The inverse as a function of a vector, or None where there is no curvature."""
        if "M" not in info:
            return None
        try:
            factor = scipy.linalg.cho_factor(2.0 * R_pattern * info["M"][np.ix_(cols, cols)])
        except np.linalg.LinAlgError:
            return None
        return lambda v: scipy.linalg.cho_solve(factor, v)

    return precondition


def refine_structured_lqr(A, B, C, Q, R, mask, starts, decay_rate, margin=0.05,
                          max_iterations=150, what="the full loop"):
    """structured_lqr's problem, arguments and return value, solved many times faster.

    Measured on bench_design's loops: the modes no gain moves (_FlagLoop.fixed_abscissa)
    fix beta before any iteration, where the plain iteration spends most of its
    evaluations stalling against them; a shifted round shifts only 0.1 1/s past the
    movable modes, which pulls the slowest harder than a far shift, and stops once they
    moved 0.3 1/s or reached the target (a handful of iterations instead of hundreds);
    the Anderson-Moore preconditioner ends the same iteration cap at a lower cost; each
    evaluation factors only the K-dependent block (_FlagLoop), on one BLAS thread. The
    costs and spectral abscissa returned are computed on the original matrices, the way
    structured_lqr computes them.
    """
    with _single_threaded_blas():
        eye = np.identity(A.shape[0])
        loop = _FlagLoop(A, B, C, Q, R, eye)
        precondition = _gauss_newton_preconditioner(R, mask)

        def minimise(K, sigma, iterations, stop=None, settle=0.0):
            """(K, iterations) of preconditioned L-BFGS on the cost of A - B K C - sigma I."""
            def fun(theta):
                """Cost, gradient on the pattern and info at the pattern entries theta."""
                Kf = np.zeros(mask.shape)
                Kf[mask] = theta
                J, grad, info = loop(Kf, sigma)
                return (J, grad[mask] if grad is not None else None, info)

            theta, _, it = _lbfgs(fun, K[mask], iterations, precondition=precondition,
                                  stop=stop, settle=settle)
            Kf = np.zeros(mask.shape)
            Kf[mask] = theta
            return Kf, it

        fixed, beta = loop.fixed_abscissa, float(decay_rate)
        if fixed >= -margin:
            raise RuntimeError(f"structured LQR: {what} has modes no gain moves at spectral "
                               f"abscissa {fixed:.3g} 1/s")
        # A decay the fixed modes forbid: settle for theirs (the plain iteration ends at
        # the same beta, by stalling).
        beta = min(beta, -fixed - margin)
        how, K = min(starts, key=lambda c: loop.movable_abscissa(np.where(mask, c[1], 0.0)))
        K = np.where(mask, K, 0.0)
        target = -beta - margin
        total = rounds = 0
        inner = 100
        while (before := loop.movable_abscissa(K)) > target:
            rounds += 1
            if rounds > 60:
                raise RuntimeError(f"structured LQR: could not stabilise {what} (spectral "
                                   f"abscissa still {before:.3g} 1/s)")
            goal = max(target, before - 0.3)
            K_new, it = minimise(K, before + 0.1, inner,
                                 stop=lambda J, info, goal=goal: info["abscissa"] < goal)
            total += it
            after = loop.movable_abscissa(K_new)
            if after > before - 1e-3:
                if inner < 1600:          # slow progress: let the optimiser run longer
                    inner *= 2
                    K = K_new
                    continue
                if after < -margin:
                    # Stable, but the requested decay is out of reach with this leader:
                    # settle for the fastest decay found (reported as decay_rate).
                    K, beta = K_new, -max(after, fixed) - margin
                    break
                raise RuntimeError(f"structured LQR: stabilising {what} stalled at spectral "
                                   f"abscissa {after:.3g} 1/s")
            K = K_new
        if rounds:
            how += f", stabilised in {rounds} shifted rounds"
        shifted = (C, A + beta * eye, B, Q, R, eye)
        J0, _ = _cost_and_grad(K, shifted)
        # Five iterations lowering the cost by under 1e-7 of it: converged for any use.
        K, it = minimise(K, -beta, max_iterations, settle=1e-7)
        J, _ = _cost_and_grad(K, shifted)
        abscissa = float(np.max(np.linalg.eigvals(A - B @ K @ C).real))
    return K, J, J0, how, total + it, abscissa, beta


def refinement_problem(scenario, start_gains, params=None, settings=None):
    """(A, B, C, Q, R, mask, starts): what design_on_full_loop hands to the solver.

    The full loop on the vehicles' controllable subspace with the delay model appended,
    the PAC/CAC pattern on the errors, and the design-model gains scaled as starts.
    """
    params = params or scenario.system.build()
    settings = settings or scenario.gain_design
    n = params.n
    model = loop_model(scenario, params)
    Vc = model.decomposition.Vc
    Q, R = loop_weights(params, settings)
    A = Vc.T @ model.A_base @ Vc
    B = Vc.T @ model.B_f
    C = model.C_f @ Vc
    Qc = Vc.T @ Q @ Vc
    tau = float(settings.design_delay_s)
    if tau > 0:
        # Pade(1,1) of the delay on each error e: y = 2 v - e, v' = (2/tau)(e - v).
        m, k = C.shape[0], A.shape[0]
        A = np.block([[A, np.zeros((k, m))], [(2 / tau) * C, -(2 / tau) * np.identity(m)]])
        B = np.vstack([B, np.zeros((m, B.shape[1]))])
        C = np.hstack([-C, 2 * np.identity(m)])
        Qc = np.block([[Qc, np.zeros((k, m))], [np.zeros((m, k)), np.zeros((m, m))]])
    # The design-model gains can be too stiff for the attitude loop; scaled-down copies
    # are often stable on the full loop already, which spares the shifted rounds.
    K0 = error_gain(start_gains, n)
    starts = [("design-model gains" + (f" x{f:g}" if f != 1 else ""), f * K0)
              for f in (1.0, 0.5, 0.25, 0.125)]
    return A, B, C, Qc, R, error_pattern(n), starts


def design_on_full_loop(scenario, start_gains, params=None, settings=None, margin=0.05,
                        plain=False):
    """Refine PAC/CAC on the full loop; returns (FollowerGains, report dict).

    plain=True runs gains.structured_lqr instead of refine_structured_lqr: the plain
    iteration this replaced, the benchmark's reference (minutes from n = 8 on).
    """
    params = params or scenario.system.build()
    settings = settings or scenario.gain_design
    A, B, C, Qc, R, mask, starts = refinement_problem(scenario, start_gains, params, settings)
    solve = structured_lqr if plain else refine_structured_lqr
    K, J, J0, how, iterations, abscissa, beta = solve(
        A, B, C, Qc, R, mask, starts, settings.decay_rate, margin,
        settings.refine_iterations, "the full loop")
    report = dict(cost=J, initial_cost=J0, initialisation=how, iterations=iterations,
                  full_loop_spectral_abscissa=abscissa, decay_rate=beta)
    return gains_from_error_gain(K, params.n), report
