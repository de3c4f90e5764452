"""Named access to the plant's state vector, so nobody counts offsets.

Layout (configuration first, then velocities, each block contiguous so the
dynamics can work on all cables at once):

    x0 (3)  q (3n)  quat0 (4)  [quat (4n)]  |  v0 (3)  Omega0 (3)  omega (3n)  [Omega (3n)]

- x0: payload centre of mass, world, m;  quat0: payload attitude [w, x, y, z];
- q: cable directions q_i (unit after normalisation on read), quad -> attachment;
- quat: quad attitudes [w, x, y, z] (thrust-moment mode only);
- v0: payload velocity, world, m/s;  Omega0: payload angular velocity, body, rad/s;
- omega: cable angular velocities, world, rad/s (perpendicular to q_i on read);
- Omega: quad angular velocities, quad body frame, rad/s (thrust-moment mode only).

Rotations are stored as quaternions and cable directions as 3-vectors; both are
normalised when read, so R^T R = I and |q_i| = 1 hold to rounding whatever the
integrator does, and a small stabilising term in the dynamics keeps the stored
values on their manifolds too (see dynamics.py).
"""

from dataclasses import dataclass

import numpy as np

from .linalg import quaternion_from_rotation, rotations_from_quaternions


@dataclass
class PlantState:
    """The mechanism's state in physical terms (float or Drake scalar arrays)."""

    x0: np.ndarray      # payload centre-of-mass position, world, m, (3,)
    R0: np.ndarray      # payload attitude R_WP, (3, 3)
    v0: np.ndarray      # payload velocity, world, m/s, (3,)
    Omega0: np.ndarray  # payload angular velocity, payload frame, rad/s, (3,)
    q: np.ndarray       # cable unit vectors, quad -> attachment, world, (n, 3)
    omega: np.ndarray   # cable angular velocities, world, rad/s, (n, 3), omega_i . q_i = 0
    R: np.ndarray = None      # quad attitudes R_WB_i, (n, 3, 3); None in thrust-vector mode
    Omega: np.ndarray = None  # quad angular velocities, quad frame, rad/s, (n, 3)


class StateLayout:
    """Slices of the state vector for n quads, with or without quad attitudes."""

    def __init__(self, n, quad_attitudes):
        self.n = n
        self.quad_attitudes = quad_attitudes
        sizes = [("x0", 3), ("q", 3 * n), ("quat0", 4)]
        if quad_attitudes:
            sizes.append(("quat", 4 * n))
        self.num_positions = sum(k for _, k in sizes)
        sizes += [("v0", 3), ("Omega0", 3), ("omega", 3 * n)]
        if quad_attitudes:
            sizes.append(("Omega", 3 * n))
        self.slices = {}
        start = 0
        for name, k in sizes:
            self.slices[name] = slice(start, start + k)
            start += k
        self.size = start
        # Payload quaternion followed by the quads' ones (they are adjacent).
        self.all_quaternions = slice(self.slices["quat0"].start, self.num_positions)

    def __getitem__(self, name):
        return self.slices[name]

    def names(self):
        """One human-readable name per state entry, e.g. 'omega[1].y'."""
        out = []
        for block, sl in self.slices.items():
            width = 4 if block.startswith("quat") else 3
            comps = "wxyz" if width == 4 else "xyz"
            count = (sl.stop - sl.start) // width
            for i in range(count):
                label = block if block in ("x0", "quat0", "v0", "Omega0") else f"{block}[{i}]"
                out += [f"{label}.{c}" for c in comps]
        return out

    def unpack(self, x):
        """PlantState from a state vector (normalising rotations and cable directions)."""
        n = self.n
        s = x[self["q"]].reshape(n, 3)
        norms = np.sqrt(np.sum(s * s, axis=1))
        q = s / norms[:, None]
        omega_raw = x[self["omega"]].reshape(n, 3)
        # Only the part of omega perpendicular to q_i is physical (no cable spin).
        omega = omega_raw - np.sum(omega_raw * q, axis=1)[:, None] * q
        # Payload and quad quaternions are adjacent: one batched conversion.
        R_all = rotations_from_quaternions(x[self.all_quaternions].reshape(-1, 4))
        st = PlantState(x0=x[self["x0"]], R0=R_all[0], v0=x[self["v0"]],
                        Omega0=x[self["Omega0"]], q=q, omega=omega)
        if self.quad_attitudes:
            st.R = R_all[1:]
            st.Omega = x[self["Omega"]].reshape(n, 3)
        return st

    def pack(self, st):
        """State vector (float) from a PlantState; checks shapes and constraints."""
        n = self.n
        x = np.zeros(self.size)
        q = np.asarray(st.q, float).reshape(n, 3)
        omega = np.asarray(st.omega, float).reshape(n, 3)
        if np.max(np.abs(np.linalg.norm(q, axis=1) - 1)) > 1e-9:
            raise ValueError("PlantState.q: every cable direction must be a unit vector")
        if np.max(np.abs(np.sum(q * omega, axis=1))) > 1e-9 * max(1.0, np.max(np.abs(omega))):
            raise ValueError("PlantState.omega: each cable rate must be perpendicular to its q_i")
        x[self["x0"]] = st.x0
        x[self["quat0"]] = quaternion_from_rotation(st.R0)
        x[self["v0"]] = st.v0
        x[self["Omega0"]] = st.Omega0
        x[self["q"]] = q.ravel()
        x[self["omega"]] = omega.ravel()
        if self.quad_attitudes:
            R = np.identity(3)[None].repeat(n, 0) if st.R is None else np.asarray(st.R, float)
            Om = np.zeros((n, 3)) if st.Omega is None else np.asarray(st.Omega, float)
            x[self["quat"]] = np.concatenate([quaternion_from_rotation(R[i]) for i in range(n)])
            x[self["Omega"]] = Om.reshape(-1)
        return x
