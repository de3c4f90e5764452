"""An independent model of the mechanism for the hybrid-cable tests: maximal coordinates
(the payload a rigid body, each quad a point mass), every cable a stiff tension-only
spring-damper. It shares nothing with qpdrake's kernel but the parameters.

As the stiffness k grows the springs become inextensible strings: taut cables become the
reduced model's constraints, a cable going slack is a spring at rest, and a slack cable
reaching its length is a critically damped collision (no rebound), i.e. the hybrid model's
inelastic jerk.
"""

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
        p, n = self.p, self.n
        x0, R0, v0, W0, xq, vq = self.unpack(y)
        T, e = self.tensions(y)
        g = np.array([0.0, 0.0, -p["g"]])
        force0 = p["m0"] * g - (T[:, None] * e).sum(axis=0)
        moment0 = sum(np.cross(p["rho"][i], R0.T @ (-T[i] * e[i])) for i in range(n))
        dW = np.linalg.solve(p["J0"], moment0 - np.cross(W0, p["J0"] @ W0))
        quat = y[3:7]
        w, v = quat[0], quat[1:]
        dquat = 0.5 * np.concatenate([[-v @ W0], w * W0 + np.cross(v, W0)])
        aq = (self.u + T[:, None] * e) / p["m"][:, None] + g
        return np.concatenate([v0, dquat, force0 / p["m0"], dW, np.ravel(vq), np.ravel(aq)])

    def fly(self, y0, duration):
        sol = solve_ivp(self.rates, (0.0, duration), y0, method="Radau", rtol=1e-9,
                        atol=1e-11)
        return sol.y[:, -1]
