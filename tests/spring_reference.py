"""An independent model of the mechanism for the hybrid-cable tests: maximal coordinates
(the payload a rigid body, each quad a point mass), every cable a stiff tension-only
spring-damper. It shares nothing with qpdrake's kernel but the parameters.

As the stiffness k grows the springs become inextensible strings: taut cables become the
reduced model's constraints, a cable going slack is a spring at rest, and a slack cable
reaching its length is a critically damped collision (no rebound), i.e. the hybrid model's
inelastic jerk.
"""

import numba
import numpy as np
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation


class SpringCables:
    """State y = [x0 (3), quat0 (4, w x y z), v0 (3), Omega0 (3, body), x_i (3n), v_i (3n)]."""

    def __init__(self, p, u, stiffness):
        self.p, self.n = p, len(p["m"])
        self.u = np.asarray(u, float).reshape(self.n, 3)       # constant thrust vectors, N
        self.k = float(stiffness)
        # Critically damped against the quad's mass: no rebound at a jerk.
        self.c = 2.0 * np.sqrt(self.k * p["m"])

    def pack(self, x0, R0, v0, W0, xq, vq):
        xyzw = Rotation.from_matrix(R0).as_quat()
        return np.concatenate([x0, xyzw[3:], xyzw[:3], v0, W0, np.ravel(xq), np.ravel(vq)])

    def unpack(self, y):
        n = self.n
        quat = y[3:7] / np.linalg.norm(y[3:7])
        R0 = Rotation.from_quat(np.concatenate([quat[1:], quat[:1]])).as_matrix()
        return (y[:3], R0, y[7:10], y[10:13], y[13:13 + 3 * n].reshape(n, 3),
                y[13 + 3 * n:].reshape(n, 3))

    def tensions(self, y):
        """(T_i (N), unit vectors quad -> attachment) at y."""
        x0, R0, v0, W0, xq, vq = self.unpack(y)
        attach = x0 + self.p["rho"] @ R0.T
        v_attach = v0 + np.cross(W0, self.p["rho"]) @ R0.T
        d = attach - xq
        dist = np.linalg.norm(d, axis=1)
        e = d / dist[:, None]
        stretch = dist - self.p["l"]
        rate = np.sum((v_attach - vq) * e, axis=1)
        T = np.where(stretch > 0, self.k * stretch + self.c * rate, 0.0)
        return np.maximum(T, 0.0), e

    def rates(self, _, y):
        p = self.p
        return _rates(y, float(p["m0"]), np.asarray(p["J0"], float),
                      np.linalg.inv(p["J0"]), np.asarray(p["rho"], float),
                      np.asarray(p["m"], float), np.asarray(p["l"], float), self.u, self.k,
                      self.c, float(p["g"]))

    def fly(self, y0, duration):
        # Explicit and error-controlled: the stiffest spring (1e5 N/m on a 52 g quad) rings
        # at ~1400 rad/s, which over 0.6 s needs ~15 000 steps, far fewer than Radau's
        # Jacobian updates at every tension switch cost (69 s against 2 s here).
        sol = solve_ivp(self.rates, (0.0, duration), y0, method="DOP853", rtol=1e-9,
                        atol=1e-11)
        return sol.y[:, -1]


@numba.njit(cache=True)
def _rates(y, m0, J0, J0inv, rho, m, l, u, k, c, g):
    """dy/dt of SpringCables' state (its docstring), in scalar loops: the same equations as
    the numpy form of ``tensions`` (forces on the bodies, Euler's equation, quaternion
    kinematics), compiled because the stiff springs need ~10^5 evaluations."""
    n = m.shape[0]
    qn = np.sqrt(y[3] ** 2 + y[4] ** 2 + y[5] ** 2 + y[6] ** 2)
    w, a, b, cq = y[3] / qn, y[4] / qn, y[5] / qn, y[6] / qn
    R = np.array([[1 - 2 * (b * b + cq * cq), 2 * (a * b - cq * w), 2 * (a * cq + b * w)],
                  [2 * (a * b + cq * w), 1 - 2 * (a * a + cq * cq), 2 * (b * cq - a * w)],
                  [2 * (a * cq - b * w), 2 * (b * cq + a * w), 1 - 2 * (a * a + b * b)]])
    x0, v0, W0 = y[0:3], y[7:10], y[10:13]
    out = np.empty_like(y)
    force0 = np.array([0.0, 0.0, -m0 * g])
    moment0 = np.zeros(3)
    for i in range(n):
        r = R @ rho[i]                                  # attachment offset, world
        attach = x0 + r
        v_attach = v0 + R @ np.cross(W0, rho[i])
        xq = y[13 + 3 * i:16 + 3 * i]
        vq = y[13 + 3 * n + 3 * i:16 + 3 * n + 3 * i]
        d = attach - xq
        dist = np.sqrt(d @ d)
        e = d / dist
        stretch = dist - l[i]
        T = 0.0
        if stretch > 0:
            T = max(k * stretch + c[i] * ((v_attach - vq) @ e), 0.0)
        force0 -= T * e
        moment0 += np.cross(rho[i], R.T @ (-T * e))
        aq = (u[i] + T * e) / m[i]
        aq[2] -= g
        out[13 + 3 * i:16 + 3 * i] = vq
        out[13 + 3 * n + 3 * i:16 + 3 * n + 3 * i] = aq
    out[0:3] = v0
    out[3] = -0.5 * (a * W0[0] + b * W0[1] + cq * W0[2])
    vxw = np.cross(np.array([a, b, cq]), W0)
    out[4:7] = 0.5 * (w * W0 + vxw)
    out[7:10] = force0 / m0
    out[10:13] = J0inv @ (moment0 - np.cross(W0, J0 @ W0))
    return out
