"""The one equations-of-motion kernel: compiled float path against its own Python path.

kernel.eom is compiled by numba for floats and run as plain Python for AutoDiffXd;
these tests tie the two together (values to 1e-12, AutoDiff gradients against
central differences of the compiled path) at states off the manifolds, so the
normalisation on read and the stabilising terms are exercised. That the kernel is
the right physics is checked elsewhere, independently: test_cross_check_mbp.py
(MultibodyPlant), test_energy.py, test_hover.py, test_linearize.py.
"""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from helpers import asymmetric_system, random_state
from qpdrake.model import kernel, pid_kernel
from qpdrake.model.state import StateLayout

K_STAB = 10.0
CASES = [(n, mode) for n in (1, 2, 3, 5) for mode in ("thrust_moment", "thrust_vector")]


def _off_manifold_case(n, mode, seed):
    """Packed parameters, layout, a state off the manifolds and a random input."""
    rng = np.random.default_rng(seed)
    sysp = asymmetric_system(n, seed=seed)
    layout = StateLayout(n, quad_attitudes=(mode == "thrust_moment"))
    x = layout.pack(random_state(rng, n, quad_attitudes=layout.quad_attitudes))
    # Quaternions and cable vectors of any norm, cable rates with a part along q_i.
    x[layout.all_quaternions] *= np.repeat(rng.uniform(0.6, 1.4, (1 + n if layout.quad_attitudes
                                                                  else 1)), 4)
    q = x[layout["q"]].reshape(n, 3)
    x[layout["q"]] *= np.repeat(rng.uniform(0.6, 1.4, n), 3)
    x[layout["omega"]] += (rng.normal(size=n)[:, None] * q).ravel()
    m, g = sysp.arrays()["m"], sysp.gravity
    if layout.quad_attitudes:
        u = np.column_stack([m * g * rng.uniform(1.0, 1.6, n), rng.normal(size=(n, 3)) * 1e-3])
    else:
        u = rng.normal(size=(n, 3)) * 0.3 + np.outer(m * g * 1.3, [0, 0, 1])
    return kernel.pack_params(sysp.arrays()), layout, x, u.ravel()


def _compiled(prm, layout, x, u):
    """[xdot (per s), T_i (N)] from the compiled kernel, called directly."""
    xdot, tension = np.empty(layout.size), np.empty(layout.n)
    kernel.compiled()(x, u, prm, layout.n, layout.quad_attitudes, K_STAB, xdot, tension,
                      np.empty(kernel.work_size(layout.n)))
    return np.concatenate([xdot, tension])


@pytest.mark.parametrize("n,mode", CASES)
def test_autodiff_path_matches_compiled_values_and_differences(n, mode):
    prm, layout, x, u = _off_manifold_case(n, mode, seed=10 + n)
    nx, nu = len(x), len(u)
    z = InitializeAutoDiff(np.concatenate([x, u])).ravel()
    xdot_ad, tension_ad = kernel.evaluate(z[:nx], z[nx:], prm, n, layout.quad_attitudes, K_STAB)
    assert xdot_ad.dtype == object and len(xdot_ad) == nx and len(tension_ad) == n
    out_ad = np.concatenate([xdot_ad, tension_ad])
    out = _compiled(prm, layout, x, u)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(ExtractValue(out_ad).ravel(), out, rtol=1e-12, atol=1e-12)

    jac = ExtractGradient(out_ad)
    h = 1e-6
    fd = np.zeros((nx + n, nx + nu))
    for k in range(nx + nu):
        dz = np.zeros(nx + nu)
        dz[k] = h
        plus = _compiled(prm, layout, x + dz[:nx], u + dz[nx:])
        minus = _compiled(prm, layout, x - dz[:nx], u - dz[nx:])
        fd[:, k] = (plus - minus) / (2 * h)
    scale = np.max(np.abs(jac))
    assert scale > 1.0  # the Jacobian is far from trivial
    np.testing.assert_allclose(jac, fd, atol=1e-6 * scale)


@pytest.mark.parametrize("mode", ["thrust_moment", "thrust_vector"])
def test_evaluate_dispatches_floats_to_the_compiled_kernel(mode):
    prm, layout, x, u = _off_manifold_case(3, mode, seed=3)
    xdot, tension = kernel.evaluate(x, u, prm, 3, layout.quad_attitudes, K_STAB)
    assert xdot.dtype == float and tension.dtype == float
    np.testing.assert_array_equal(np.concatenate([xdot, tension]), _compiled(prm, layout, x, u))
    # Read-only inputs (the plant passes views of the context's vectors) use the same
    # single compiled signature as writable ones.
    x_ro, u_ro = x.copy(), u.copy()
    x_ro.flags.writeable = u_ro.flags.writeable = False
    np.testing.assert_array_equal(
        kernel.evaluate(x_ro, u_ro, prm, 3, layout.quad_attitudes, K_STAB)[0], xdot)
    assert len(kernel.compiled().signatures) == 1


def test_import_does_not_compile_and_a_second_start_loads_the_cache():
    _compiled(*_off_manifold_case(2, "thrust_vector", seed=0))   # the cache is on disk now
    script = textwrap.dedent("""
        import sys
        import numpy as np
        import qpdrake
        from qpdrake.model import kernel
        from qpdrake.model.state import StateLayout
        assert "numba" not in sys.modules, "importing qpdrake imported numba"
        sysp = qpdrake.paper_rod_system()
        plant = qpdrake.PayloadQuadsPlant(sysp, input_mode="thrust_vector")
        layout = plant.layout
        x = layout.pack(plant.HoverState())
        eom = kernel.compiled()
        eom(x, plant.HoverInput(), kernel.pack_params(sysp.arrays()), 2, False, 10.0,
            np.empty(layout.size), np.empty(2), np.empty(kernel.work_size(2)))
        print(sum(eom.stats.cache_hits.values()), sum(eom.stats.cache_misses.values()))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    hits, misses = map(int, out.stdout.split())
    assert (hits, misses) == (1, 0)


def test_a_zero_quaternion_fails_alike_on_both_paths():
    prm, layout, x, u = _off_manifold_case(2, "thrust_moment", seed=1)
    x[layout["quat0"]] = 0.0
    z = InitializeAutoDiff(x).ravel()
    for state in (x, z):
        with pytest.raises(ValueError, match="not positive definite or not finite"):
            kernel.evaluate(state, u, prm, 2, True, K_STAB)


def _pid_case(n, seed):
    """Packed PID parameters, layout, a state (quaternions of any norm), commands, integrals:
    some integrals past their limits and some moments large enough to saturate."""
    rng = np.random.default_rng(seed)
    sysp = asymmetric_system(n, seed=seed)
    layout = StateLayout(n, quad_attitudes=True)
    x = layout.pack(random_state(rng, n, quad_attitudes=True))
    x[layout["quat"]] *= np.repeat(rng.uniform(0.6, 1.4, n), 4)
    x[layout["Omega"]] = rng.normal(size=3 * n) * 3.0
    cmd = np.column_stack([rng.normal(size=(n, 3)) * 0.4, rng.uniform(-0.1, 1.5, n)]).ravel()
    cmd[2::4] += rng.choice([-3.0, 0.0, 3.0], n)              # yaw errors that need wrapping
    limit = np.array([q.attitude_pid.integral_limit for q in sysp.quads]).ravel()
    integ = limit * rng.uniform(-1.5, 1.5, 3 * n)
    return pid_kernel.pack_pid_params(sysp.quads), layout, x, cmd, integ


def _pid_compiled(pp, layout, x, cmd, integ):
    """[thrust_moment, integral rates] from the compiled PID."""
    n = layout.n
    tm, dinteg = np.empty(4 * n), np.empty(3 * n)
    pid_kernel.compiled_pid()(x, cmd, integ, pp, n, layout["quat"].start, layout["Omega"].start,
                          tm, dinteg)
    return np.concatenate([tm, dinteg])


@pytest.mark.parametrize("n", [1, 3, 6])
def test_pid_autodiff_path_matches_compiled_values_and_differences(n):
    pp, layout, x, cmd, integ = _pid_case(n, seed=40 + n)
    sizes = (len(x), len(cmd), len(integ))
    z = InitializeAutoDiff(np.concatenate([x, cmd, integ])).ravel()
    tm, dinteg = np.empty(4 * n, dtype=object), np.empty(3 * n, dtype=object)
    pid_kernel.python_pid()(z[:sizes[0]], z[sizes[0]:sizes[0] + sizes[1]], z[sum(sizes[:2]):], pp,
                        n, layout["quat"].start, layout["Omega"].start, tm, dinteg)
    out = np.concatenate([tm, dinteg])
    value = ExtractValue(out).ravel()
    np.testing.assert_allclose(value, _pid_compiled(pp, layout, x, cmd, integ), rtol=0,
                               atol=1e-12)
    # Gradients against central differences of the compiled path, away from the clamps'
    # switching points (a difference across a clamp is not a derivative).
    grad = ExtractGradient(out)
    base = np.concatenate([x, cmd, integ])
    h = 1e-6
    for k in np.random.default_rng(n).choice(len(base), 12, replace=False):
        plus, minus = base.copy(), base.copy()
        plus[k] += h
        minus[k] -= h
        split = np.cumsum(sizes)[:2]
        fd = (_pid_compiled(pp, layout, *np.split(plus, split))
              - _pid_compiled(pp, layout, *np.split(minus, split))) / (2 * h)
        smooth = np.abs(fd - grad[:, k]) < 1e-3 + 1e-3 * np.abs(fd)
        # A clamp switching inside +-h would show as a huge difference; none is expected
        # at random states, so every entry must agree.
        assert smooth.all(), (k, fd[~smooth], grad[~smooth, k])


def test_pid_saturates_and_holds_its_integrals():
    """The law's limits, read off the packed parameters: thrust in [0, max], moments within
    +-max_moment, and an integral past its limit stops growing outward."""
    n = 6
    pp, layout, x, cmd, integ = _pid_case(n, seed=7)
    out = _pid_compiled(pp, layout, x, cmd, integ)
    tm, dinteg = out[:4 * n].reshape(n, 4), out[4 * n:].reshape(n, 3)
    per = pp.reshape(n, pid_kernel._PID_PER_QUAD)
    assert np.all(tm[:, 0] >= 0) and np.all(tm[:, 0] <= per[:, 15])
    assert np.all(np.abs(tm[:, 1:]) <= per[:, 12:15] + 1e-15)
    s, lim = integ.reshape(n, 3), per[:, 9:12]
    outward = ((s >= lim) & (dinteg > 0)) | ((s <= -lim) & (dinteg < 0))
    assert not outward.any()
    assert np.any(np.abs(s) > lim)                       # the case exercises the hold
