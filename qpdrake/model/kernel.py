"""The equations of motion, written once as scalar loops over flat arrays.

``eom`` below is the only implementation of the reduced model (docs/dynamics.md):
numba compiles it for float arrays (``compiled()``), and the very same source runs
as plain Python on object arrays of AutoDiffXd (``python_path()``), with only
``sqrt`` rebound to pydrake.math.sqrt. Scalar loops rather than numpy calls because
one evaluation is ~1000 flops spread over ~100 tiny arrays: numpy's per-call
overhead, not arithmetic, was the cost.

Flat arrays:
  - x: the state in StateLayout order (state.py), quaternions and cable vectors of
    any norm (normalised on read, as StateLayout.unpack does);
  - u: [f_i (N), M_i (N m, body)] per quad with quad attitudes, else u_i (N, world);
  - prm: pack_params(); xdot, tension: outputs; work: scratch, work_size(n) long.
Object arrays are accepted everywhere on the Python path, so gradients flow through.
"""

import functools
from math import sqrt

import numpy as np

from ..common import jit

# prm layout: [m0, g, J0 (9, row-major)] then per quad [m, l, rho (3), J (9), J_inv (9)],
# then the air drag (params.AirDrag.vector, 12 each) of the payload and of each quad.
_HEAD = 11
_PER_QUAD = 23
_DRAG = 12
# work layout: R0 (9, row-major, from 0), M (36, lower triangle used), b (6), then per
# cable [g_i = (q_i, -c_i) (6), omega_i (3), u_i (3), centripetal_i (3), |omega_i|^2, q_i.u_i],
# then a floor force (3), a jerk's g_i (6), a drag force and moment (6) and a quad's
# rotation matrix (9).
_M, _B, _CABLES = 9, 45, 51
_PER_CABLE = 17


def pack_params(p):
    """One float vector from SystemParams.arrays() (kg, m, kg m^2, m/s^2), layout above."""
    n = len(p["m"])
    per_quad = np.concatenate([p["m"][:, None], p["l"][:, None], p["rho"].reshape(n, 3),
                               p["J"].reshape(n, 9), p["J_inv"].reshape(n, 9)], axis=1)
    drag0 = np.asarray(p.get("drag0", np.zeros(_DRAG)), float).reshape(_DRAG)
    drag = np.asarray(p.get("drag", np.zeros((n, _DRAG))), float).reshape(n * _DRAG)
    return np.concatenate([[p["m0"], p["g"]], np.asarray(p["J0"], float).ravel(),
                           per_quad.ravel(), drag0, drag]).astype(float)


def unpack_params(prm, n):
    """SystemParams.arrays()'s dict back from a pack_params vector (the world a system keeps
    as a Drake numeric parameter; model.dynamics reads this dict)."""
    prm = np.asarray(prm, float)
    q = prm[_HEAD:_HEAD + _PER_QUAD * n].reshape(n, _PER_QUAD)
    base = _HEAD + _PER_QUAD * n
    return dict(m0=float(prm[0]), g=float(prm[1]), J0=prm[2:11].reshape(3, 3).copy(),
                m=q[:, 0].copy(), l=q[:, 1].copy(), rho=q[:, 2:5].copy(),
                J=q[:, 5:14].reshape(n, 3, 3).copy(), J_inv=q[:, 14:23].reshape(n, 3, 3).copy(),
                drag0=prm[base:base + _DRAG].copy(),
                drag=prm[base + _DRAG:base + _DRAG * (n + 1)].reshape(n, _DRAG).copy())


def work_size(n):
    """Length of the scratch array eom needs for n quads (entries, no unit)."""
    return _CABLES + _PER_CABLE * n + 24


def rotation(v, k, R):
    """R[0:9] = the rotation matrix (row-major) of the quaternion v[k:k+4] [w, x, y, z],
    normalised on read, so R stays orthonormal however the stored quaternion drifts."""
    qw, qx, qy, qz = v[k], v[k + 1], v[k + 2], v[k + 3]
    inv = 1.0 / sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw * inv, qx * inv, qy * inv, qz * inv
    R[0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    R[1] = 2.0 * (qx * qy - qw * qz)
    R[2] = 2.0 * (qx * qz + qw * qy)
    R[3] = 2.0 * (qx * qy + qw * qz)
    R[4] = 1.0 - 2.0 * (qx * qx + qz * qz)
    R[5] = 2.0 * (qy * qz - qw * qx)
    R[6] = 2.0 * (qx * qz - qw * qy)
    R[7] = 2.0 * (qy * qz + qw * qx)
    R[8] = 1.0 - 2.0 * (qx * qx + qy * qy)


def eom(x, u, prm, n, quad_attitudes, k_stab, xdot, tension, work):
    """Fill xdot (d/dt of x, per s) and tension (T_i, N) for state x, input u; k_stab in 1/s:
    every cable taut, no floor (the model the gains are designed on)."""
    taut = np.ones(n)
    env = np.zeros(ENV_SIZE)
    eom_hybrid(x, u, taut, env, prm, n, quad_attitudes, k_stab, xdot, tension, work)


# env layout: the floor [on (0/1), floor_z (m), static sink (m), damping ratio, friction
# coefficient, slip speed (m/s)], then the wind's velocity (3, m/s, world), the same at
# every body.
ENV_SIZE = 9
_WIND = 6


def _drag(R, k, vx, vy, vz, Wx, Wy, Wz, prm, j, out):
    """out[0:3] = world drag force (N), out[3:6] = body drag moment (N m) on a body whose
    world-from-body rotation is R[k:k+9] (row-major), moving at (vx, vy, vz) (m/s, world)
    relative to the air and turning at (Wx, Wy, Wz) (rad/s, body); coefficients prm[j:j+12]
    (params.AirDrag). Per body axis a: F_a = -(c1 v_a + c2 |v_a| v_a): it only ever takes
    power out of the motion through the air."""
    bx = R[k] * vx + R[k + 3] * vy + R[k + 6] * vz
    by = R[k + 1] * vx + R[k + 4] * vy + R[k + 7] * vz
    bz = R[k + 2] * vx + R[k + 5] * vy + R[k + 8] * vz
    fx = -(prm[j] + prm[j + 3] * abs(bx)) * bx
    fy = -(prm[j + 1] + prm[j + 4] * abs(by)) * by
    fz = -(prm[j + 2] + prm[j + 5] * abs(bz)) * bz
    out[0] = R[k] * fx + R[k + 1] * fy + R[k + 2] * fz
    out[1] = R[k + 3] * fx + R[k + 4] * fy + R[k + 5] * fz
    out[2] = R[k + 6] * fx + R[k + 7] * fy + R[k + 8] * fz
    out[3] = -(prm[j + 6] + prm[j + 9] * abs(Wx)) * Wx
    out[4] = -(prm[j + 7] + prm[j + 10] * abs(Wy)) * Wy
    out[5] = -(prm[j + 8] + prm[j + 11] * abs(Wz)) * Wz


def has_drag(prm, n):
    """True when any drag coefficient in prm (pack_params) is nonzero."""
    base = _HEAD + _PER_QUAD * n
    for j in range(base, base + _DRAG * (n + 1)):
        if prm[j] != 0.0:
            return True
    return False


def _floor_force(z, vx, vy, vz, mass, g, env, out):
    """out = world force (N) of the floor on a contact point at height z (m), velocity
    (vx, vy, vz) (m/s), carrying ``mass`` (kg): a spring-damper that sinks env[2] under
    that weight, critically damped at env[3] = 1, with regularised Coulomb friction."""
    depth = env[1] - z
    if env[0] < 0.5 or depth <= 0.0:
        out[0], out[1], out[2] = 0.0 * z, 0.0 * z, 0.0 * z
        return
    k = mass * g / env[2]
    c = 2.0 * env[3] * sqrt(k * mass)
    fn = k * depth - c * vz
    if fn < 0.0:
        fn = 0.0 * fn            # a floor pulls nothing down
    # Coulomb friction mu fn against the sliding direction, smoothed below the slip speed
    # so a resting body has no discontinuity to chatter on.
    ft = env[4] * fn / sqrt(vx * vx + vy * vy + env[5] * env[5])
    out[0], out[1], out[2] = -ft * vx, -ft * vy, fn


def eom_hybrid(x, u, taut, env, prm, n, quad_attitudes, k_stab, xdot, tension, work):
    """eom with each cable taut or slack and an optional floor (docs/dynamics.md, "Slack
    cables and the floor").

    taut (n): 1 where cable i is taut (its slots hold q_i and omega_i, as in eom), 0 where
    it is slack: then its q slot holds r_i = (attachment_i - x_i) / l_i (|r_i| <= 1, no
    unit) and its omega slot r_i' (1/s); the quad flies free and pulls nothing; its tension
    is reported as 0. env: the floor (ENV_SIZE layout above). With every cable taut and no
    floor this is exactly eom.
    """
    w = work
    f3 = work[_CABLES + _PER_CABLE * n:]        # the floor's force on one contact point (3)
    fd = work[_CABLES + _PER_CABLE * n + 9:]    # a drag force (3, world), moment (3, body)
    rq = work[_CABLES + _PER_CABLE * n + 15:]   # a quad's rotation matrix (9)
    base = _HEAD + _PER_QUAD * n
    drag = has_drag(prm, n)
    if drag and not quad_attitudes:
        eye = np.zeros(9)
        eye[0], eye[4], eye[8] = 1.0, 1.0, 1.0
    iquat0 = 3 + 3 * n
    npos = 7 + 3 * n + (4 * n if quad_attitudes else 0)
    iv0, iW0, iom, iOm = npos, npos + 3, npos + 6, npos + 6 + 3 * n
    m0, g = prm[0], prm[1]

    rotation(x, iquat0, w)          # R0 into w[0:9]
    Wx, Wy, Wz = x[iW0], x[iW0 + 1], x[iW0 + 2]

    # Reduced mass matrix diag(m0 I, J0) + sum m_i g_i g_i^T and right-hand side.
    for k in range(36):
        w[_M + k] = 0.0
    for a in range(6):
        w[_B + a] = 0.0
    for a in range(3):
        w[_M + 7 * a] = m0
        for b in range(a + 1):
            w[_M + 6 * (3 + a) + 3 + b] = prm[2 + 3 * a + b]

    for i in range(n):
        c = _CABLES + _PER_CABLE * i
        p = _HEAD + _PER_QUAD * i
        mi, li, rx, ry, rz = prm[p], prm[p + 1], prm[p + 2], prm[p + 3], prm[p + 4]
        sx, sy, sz = x[3 + 3 * i], x[4 + 3 * i], x[5 + 3 * i]
        ox, oy, oz = x[iom + 3 * i], x[iom + 3 * i + 1], x[iom + 3 * i + 2]
        is_taut = taut[i] > 0.5
        if is_taut:
            s_sq = sx * sx + sy * sy + sz * sz
            inv = 1.0 / sqrt(s_sq)
            ex, ey, ez = sx * inv, sy * inv, sz * inv
            # Only the part of omega_i perpendicular to q_i is physical (no cable spin).
            along = ox * ex + oy * ey + oz * ez
            ox, oy, oz = ox - along * ex, oy - along * ey, oz - along * ez
        else:
            # Slack: r_i and r_i' as stored; (e, o) below are (r, r').
            ex, ey, ez = sx, sy, sz
        if quad_attitudes:
            k4 = iquat0 + 4 + 4 * i
            aw, ax, ay, az = x[k4], x[k4 + 1], x[k4 + 2], x[k4 + 3]
            # f_i R_i e3 with R_i from the normalised quaternion: third column / |quat|^2.
            f = u[4 * i] / (aw * aw + ax * ax + ay * ay + az * az)
            ux = f * 2.0 * (ax * az + aw * ay)
            uy = f * 2.0 * (ay * az - aw * ax)
            uz = f * (aw * aw - ax * ax - ay * ay + az * az)
        else:
            ux, uy, uz = u[3 * i], u[3 * i + 1], u[3 * i + 2]
        if env[0] > 0.5 or drag:
            # The floor and the air act on the quad at x_i = x0 + R0 rho_i - l_i e, moving
            # at x_i' = v0 + R0 (Omega0 x rho_i) - l_i (o x e if taut, else o).
            tx, ty, tz = Wy * rz - Wz * ry, Wz * rx - Wx * rz, Wx * ry - Wy * rx
            if is_taut:
                dx, dy, dz = oy * ez - oz * ey, oz * ex - ox * ez, ox * ey - oy * ex
            else:
                dx, dy, dz = ox, oy, oz
            vqx = x[iv0] + w[0] * tx + w[1] * ty + w[2] * tz - li * dx
            vqy = x[iv0 + 1] + w[3] * tx + w[4] * ty + w[5] * tz - li * dy
            vqz = x[iv0 + 2] + w[6] * tx + w[7] * ty + w[8] * tz - li * dz
            if env[0] > 0.5:
                zq = x[2] + w[6] * rx + w[7] * ry + w[8] * rz - li * ez
                _floor_force(zq, vqx, vqy, vqz, mi, g, env, f3)
                ux, uy, uz = ux + f3[0], uy + f3[1], uz + f3[2]
            if drag:
                # Without quad attitudes (the design model) the quad's axes are taken as
                # the world's: exact for drag the same along every axis.
                if quad_attitudes:
                    rotation(x, k4, rq)
                    ir = iOm + 3 * i
                    _drag(rq, 0, vqx - env[_WIND], vqy - env[_WIND + 1],
                          vqz - env[_WIND + 2], x[ir], x[ir + 1], x[ir + 2], prm,
                          base + _DRAG * (1 + i), fd)
                else:
                    _drag(eye, 0, vqx - env[_WIND], vqy - env[_WIND + 1],
                          vqz - env[_WIND + 2], 0.0 * ox, 0.0 * ox, 0.0 * ox, prm,
                          base + _DRAG * (1 + i), fd)
                ux, uy, uz = ux + fd[0], uy + fd[1], uz + fd[2]
        # w_i = R0^T q_i, c_i = w_i x rho_i.
        vx = w[0] * ex + w[3] * ey + w[6] * ez
        vy = w[1] * ex + w[4] * ey + w[7] * ez
        vz = w[2] * ex + w[5] * ey + w[8] * ez
        w[c], w[c + 1], w[c + 2] = ex, ey, ez
        w[c + 3] = -(vy * rz - vz * ry)
        w[c + 4] = -(vz * rx - vx * rz)
        w[c + 5] = -(vx * ry - vy * rx)
        # Omega0 x (Omega0 x rho_i), payload frame, and its world image R0 (.).
        tx, ty, tz = Wy * rz - Wz * ry, Wz * rx - Wx * rz, Wx * ry - Wy * rx
        bx, by, bz = Wy * tz - Wz * ty, Wz * tx - Wx * tz, Wx * ty - Wy * tx
        cwx = w[0] * bx + w[1] * by + w[2] * bz
        cwy = w[3] * bx + w[4] * by + w[5] * bz
        cwz = w[6] * bx + w[7] * by + w[8] * bz
        o_sq = ox * ox + oy * oy + oz * oz
        q_u = ex * ux + ey * uy + ez * uz
        w[c + 6], w[c + 7], w[c + 8] = ox, oy, oz
        w[c + 9], w[c + 10], w[c + 11] = ux, uy, uz
        w[c + 12], w[c + 13], w[c + 14] = bx, by, bz
        w[c + 15], w[c + 16] = o_sq, q_u
        if not is_taut:
            # A slack cable moves freely: r' as stored, r'' added below; it pulls nothing.
            xdot[3 + 3 * i], xdot[4 + 3 * i], xdot[5 + 3 * i] = ox, oy, oz
            for a in range(3):
                xdot[iom + 3 * i + a] = 0.0 * ox
            continue
        s_i = q_u - mi * li * o_sq - mi * (ex * cwx + ey * cwy + ez * cwz)
        for a in range(6):
            w[_B + a] = w[_B + a] + s_i * w[c + a]
            for b in range(a + 1):
                w[_M + 6 * a + b] = w[_M + 6 * a + b] + mi * w[c + a] * w[c + b]
        # The stabilising terms vanish on the manifolds |s_i| = 1, omega_i . q_i = 0.
        xdot[3 + 3 * i] = oy * sz - oz * sy + k_stab * (1.0 - s_sq) * sx
        xdot[4 + 3 * i] = oz * sx - ox * sz + k_stab * (1.0 - s_sq) * sy
        xdot[5 + 3 * i] = ox * sy - oy * sx + k_stab * (1.0 - s_sq) * sz
        xdot[iom + 3 * i] = -k_stab * along * ex
        xdot[iom + 3 * i + 1] = -k_stab * along * ey
        xdot[iom + 3 * i + 2] = -k_stab * along * ez

    if env[0] > 0.5:
        # The floor on the payload, at its attachment points (its corners or ends):
        # force f on b's translation, rho_i x R0^T f on its rotation.
        for i in range(n):
            p = _HEAD + _PER_QUAD * i
            rx, ry, rz = prm[p + 2], prm[p + 3], prm[p + 4]
            tx, ty, tz = Wy * rz - Wz * ry, Wz * rx - Wx * rz, Wx * ry - Wy * rx
            zp = x[2] + w[6] * rx + w[7] * ry + w[8] * rz
            vpx = x[iv0] + w[0] * tx + w[1] * ty + w[2] * tz
            vpy = x[iv0 + 1] + w[3] * tx + w[4] * ty + w[5] * tz
            vpz = x[iv0 + 2] + w[6] * tx + w[7] * ty + w[8] * tz
            _floor_force(zp, vpx, vpy, vpz, m0 / n, g, env, f3)
            bx = w[0] * f3[0] + w[3] * f3[1] + w[6] * f3[2]
            by = w[1] * f3[0] + w[4] * f3[1] + w[7] * f3[2]
            bz = w[2] * f3[0] + w[5] * f3[1] + w[8] * f3[2]
            for a in range(3):
                w[_B + a] = w[_B + a] + f3[a]
            w[_B + 3] = w[_B + 3] + ry * bz - rz * by
            w[_B + 4] = w[_B + 4] + rz * bx - rx * bz
            w[_B + 5] = w[_B + 5] + rx * by - ry * bx

    if drag:
        # The air on the payload: force at its centre of mass, moment about it.
        _drag(w, 0, x[iv0] - env[_WIND], x[iv0 + 1] - env[_WIND + 1],
              x[iv0 + 2] - env[_WIND + 2], Wx, Wy, Wz, prm, base, fd)
        for a in range(6):
            w[_B + a] = w[_B + a] + fd[a]

    # Gyroscopic term: b[3:] -= Omega0 x J0 Omega0.
    jx = prm[2] * Wx + prm[3] * Wy + prm[4] * Wz
    jy = prm[5] * Wx + prm[6] * Wy + prm[7] * Wz
    jz = prm[8] * Wx + prm[9] * Wy + prm[10] * Wz
    w[_B + 3] = w[_B + 3] - (Wy * jz - Wz * jy)
    w[_B + 4] = w[_B + 4] - (Wz * jx - Wx * jz)
    w[_B + 5] = w[_B + 5] - (Wx * jy - Wy * jx)

    # Cholesky M = L L^T in place (lower triangle), then L y = b and L^T z = y in b.
    for j in range(6):
        d = w[_M + 7 * j]
        for k in range(j):
            d = d - w[_M + 6 * j + k] * w[_M + 6 * j + k]
        if not d > 0.0:  # also catches NaN, e.g. from a zero quaternion or cable vector
            raise ValueError("kernel.eom: reduced mass matrix not positive definite or not "
                             "finite (is a quaternion or cable vector in the state zero?)")
        d = sqrt(d)
        w[_M + 7 * j] = d
        for r in range(j + 1, 6):
            e = w[_M + 6 * r + j]
            for k in range(j):
                e = e - w[_M + 6 * r + k] * w[_M + 6 * j + k]
            w[_M + 6 * r + j] = e / d
    for r in range(6):
        e = w[_B + r]
        for k in range(r):
            e = e - w[_M + 6 * r + k] * w[_B + k]
        w[_B + r] = e / w[_M + 7 * r]
    for r in range(5, -1, -1):
        e = w[_B + r]
        for k in range(r + 1, 6):
            e = e - w[_M + 6 * k + r] * w[_B + k]
        w[_B + r] = e / w[_M + 7 * r]
    ax_, ay_, az_ = w[_B], w[_B + 1], w[_B + 2]          # a = x0'' + g e3
    dWx, dWy, dWz = w[_B + 3], w[_B + 4], w[_B + 5]      # Omega0'

    xdot[0], xdot[1], xdot[2] = x[iv0], x[iv0 + 1], x[iv0 + 2]
    xdot[iv0], xdot[iv0 + 1], xdot[iv0 + 2] = ax_, ay_, az_ - g
    xdot[iW0], xdot[iW0 + 1], xdot[iW0 + 2] = dWx, dWy, dWz

    for i in range(n):
        c = _CABLES + _PER_CABLE * i
        p = _HEAD + _PER_QUAD * i
        mi, li, rx, ry, rz = prm[p], prm[p + 1], prm[p + 2], prm[p + 3], prm[p + 4]
        ex, ey, ez = w[c], w[c + 1], w[c + 2]
        ux, uy, uz = w[c + 9], w[c + 10], w[c + 11]
        # a_i = a + R0 (Omega0' x rho_i + Omega0 x (Omega0 x rho_i)).
        tx = dWy * rz - dWz * ry + w[c + 12]
        ty = dWz * rx - dWx * rz + w[c + 13]
        tz = dWx * ry - dWy * rx + w[c + 14]
        aix = ax_ + w[0] * tx + w[1] * ty + w[2] * tz
        aiy = ay_ + w[3] * tx + w[4] * ty + w[5] * tz
        aiz = az_ + w[6] * tx + w[7] * ty + w[8] * tz
        hx, hy, hz = aix - ux / mi, aiy - uy / mi, aiz - uz / mi
        if taut[i] <= 0.5:
            # r'' = (attachment'' - x_i'') / l_i, with x_i'' = u_i / m_i - g e3.
            xdot[iom + 3 * i] = hx / li
            xdot[iom + 3 * i + 1] = hy / li
            xdot[iom + 3 * i + 2] = hz / li
            tension[i] = 0.0 * hx
            continue
        xdot[iom + 3 * i] = xdot[iom + 3 * i] + (ey * hz - ez * hy) / li
        xdot[iom + 3 * i + 1] = xdot[iom + 3 * i + 1] + (ez * hx - ex * hz) / li
        xdot[iom + 3 * i + 2] = xdot[iom + 3 * i + 2] + (ex * hy - ey * hx) / li
        tension[i] = mi * (ex * aix + ey * aiy + ez * aiz + li * w[c + 15]) - w[c + 16]

    # Quaternion rates (payload, then quads) from body rates, on the stored values.
    for k in range(1 + n if quad_attitudes else 1):
        iq = iquat0 + 4 * k
        ir = iW0 if k == 0 else iOm + 3 * (k - 1)
        qw, qx, qy, qz = x[iq], x[iq + 1], x[iq + 2], x[iq + 3]
        rp, rq, rr = x[ir], x[ir + 1], x[ir + 2]
        pull = k_stab * (1.0 - (qw * qw + qx * qx + qy * qy + qz * qz))
        xdot[iq] = 0.5 * (-qx * rp - qy * rq - qz * rr) + pull * qw
        xdot[iq + 1] = 0.5 * (qw * rp + qy * rr - qz * rq) + pull * qx
        xdot[iq + 2] = 0.5 * (qw * rq + qz * rp - qx * rr) + pull * qy
        xdot[iq + 3] = 0.5 * (qw * rr + qx * rq - qy * rp) + pull * qz

    if quad_attitudes:
        # Euler: J_i Omega_i' = M_i - Omega_i x J_i Omega_i.
        for i in range(n):
            p = _HEAD + _PER_QUAD * i + 5
            ir = iOm + 3 * i
            Ox, Oy, Oz = x[ir], x[ir + 1], x[ir + 2]
            jx = prm[p] * Ox + prm[p + 1] * Oy + prm[p + 2] * Oz
            jy = prm[p + 3] * Ox + prm[p + 4] * Oy + prm[p + 5] * Oz
            jz = prm[p + 6] * Ox + prm[p + 7] * Oy + prm[p + 8] * Oz
            hx = u[4 * i + 1] - (Oy * jz - Oz * jy)
            hy = u[4 * i + 2] - (Oz * jx - Ox * jz)
            hz = u[4 * i + 3] - (Ox * jy - Oy * jx)
            if drag:
                j = base + _DRAG * (1 + i)
                hx = hx - (prm[j + 6] + prm[j + 9] * abs(Ox)) * Ox
                hy = hy - (prm[j + 7] + prm[j + 10] * abs(Oy)) * Oy
                hz = hz - (prm[j + 8] + prm[j + 11] * abs(Oz)) * Oz
            p = p + 9
            xdot[ir] = prm[p] * hx + prm[p + 1] * hy + prm[p + 2] * hz
            xdot[ir + 1] = prm[p + 3] * hx + prm[p + 4] * hy + prm[p + 5] * hz
            xdot[ir + 2] = prm[p + 6] * hx + prm[p + 7] * hy + prm[p + 8] * hz


@functools.cache
def compiled():
    """eom compiled by numba for float64 arrays (first call: compile, or load the disk cache).

    One explicit signature (common/jit.py): inputs read-only, so views of Drake's buffers
    pass without a copy."""
    return jit.compiled(eom, HELPERS, signature=jit.signature("void", "ro ro ro i8 b1 f8 rw rw rw"))


# What eom calls.
HELPERS = (rotation, _floor_force, _drag, has_drag, eom_hybrid)


@functools.cache
def compiled_hybrid():
    """eom_hybrid compiled by numba for float64 arrays (first call: compile, or load the disk
    cache)."""
    return jit.compiled(eom_hybrid, HELPERS,
                        signature=jit.signature("void", "ro ro ro ro ro i8 b1 f8 rw rw rw"))


@functools.cache
def python_hybrid():
    """eom_hybrid as plain Python, for AutoDiffXd object arrays."""
    return jit.python(eom_hybrid, HELPERS)


@functools.cache
def python_path():
    """eom as plain Python, for AutoDiffXd object arrays."""
    return jit.python(eom, HELPERS)


def evaluate(x, u, prm, n, quad_attitudes, k_stab):
    """(xdot per s, T_i in N) of state x and input u: floats compiled, object arrays in Python."""
    if x.dtype == object or u.dtype == object:
        xdot, tension = np.empty(len(x), dtype=object), np.empty(n, dtype=object)
        python_path()(x, u, prm, n, bool(quad_attitudes), float(k_stab), xdot, tension,
                      np.empty(work_size(n), dtype=object))
        return xdot, tension
    xdot, tension = np.empty(len(x)), np.empty(n)
    compiled()(np.require(x, float, "C"), np.require(u, float, "C"), prm, n,
               bool(quad_attitudes), float(k_stab), xdot, tension, np.empty(work_size(n)))
    return xdot, tension
