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
    q: np.ndarray       # cable unit vectors, quad -> attachment, world, (n, 3); for a slack
                        # cable r_i = (attachment_i - x_i) / l_i, |r_i| <= 1
    omega: np.ndarray   # cable angular velocities, world, rad/s, (n, 3), omega_i . q_i = 0;
                        # for a slack cable r_i' (1/s)
    R: np.ndarray = None      # quad attitudes R_WB_i, (n, 3, 3); None in thrust-vector mode
    Omega: np.ndarray = None  # quad angular velocities, quad frame, rad/s, (n, 3)
    taut: np.ndarray = None   # cable modes (n bools, True taut); None: every cable taut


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

    def _modes(self, taut):
        """Cable modes as n bools (None: every cable taut)."""
        if taut is None:
            return np.ones(self.n, dtype=bool)
        taut = np.asarray(taut).reshape(-1)
        if taut.shape != (self.n,):
            raise ValueError(f"taut: expected {self.n} cable modes, got {taut.shape}")
        return taut.astype(float) > 0.5

    def unpack(self, x, taut=None):
        """PlantState from a state vector (normalising rotations and cable directions).
        ``taut`` (n, default all taut): slack cables' slots are read as r_i and r_i'."""
        if taut is not None and not self._modes(taut).all():
            return self._unpack_modes(x, self._modes(taut))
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

    def unpack_all(self, X, taut=None):
        """unpack of every row of X (k, size) at once: a PlantState whose arrays have a
        leading axis of k (x0 (k, 3), R0 (k, 3, 3), q (k, n, 3), ...), each row the same
        numbers unpack gives; ``taut`` (k, n) the rows' cable modes (None: all taut)."""
        X = np.asarray(X, float).reshape(-1, self.size)
        k, n = len(X), self.n
        s = X[:, self["q"]].reshape(k, n, 3)
        norms = np.sqrt(np.sum(s * s, axis=-1))
        q = s / norms[..., None]
        omega_raw = X[:, self["omega"]].reshape(k, n, 3)
        omega = omega_raw - np.sum(omega_raw * q, axis=-1)[..., None] * q
        quats = (self.all_quaternions.stop - self.all_quaternions.start) // 4
        R_all = rotations_from_quaternions(X[:, self.all_quaternions].reshape(k, quats, 4))
        st = PlantState(x0=X[:, self["x0"]], R0=R_all[:, 0], v0=X[:, self["v0"]],
                        Omega0=X[:, self["Omega0"]], q=q, omega=omega)
        if self.quad_attitudes:
            st.R = R_all[:, 1:]
            st.Omega = X[:, self["Omega"]].reshape(k, n, 3)
        if taut is not None:
            modes = np.asarray(taut, float).reshape(k, n) > 0.5
            if not modes.all():
                # Slack cables keep r_i and r_i' as stored (_unpack_modes).
                st.q = np.where(modes[..., None], q, s)
                st.omega = np.where(modes[..., None], omega, omega_raw)
                st.taut = modes
        return st

    def _unpack_modes(self, x, taut):
        """unpack with some cables slack: those keep r_i and r_i' as stored."""
        st = self.unpack(x)
        n = self.n
        st.q = np.array(st.q)
        st.omega = np.array(st.omega)
        st.q[~taut] = x[self["q"]].reshape(n, 3)[~taut]
        st.omega[~taut] = x[self["omega"]].reshape(n, 3)[~taut]
        st.taut = taut
        return st

    def pack(self, st, taut=None):
        """State vector (float) from a PlantState; checks shapes and constraints. ``taut``
        (n, or st.taut, default all taut) marks the cables whose slots hold q_i, omega_i;
        a slack cable's hold r_i (|r_i| <= 1) and r_i'."""
        n = self.n
        x = np.zeros(self.size)
        q = np.asarray(st.q, float).reshape(n, 3)
        omega = np.asarray(st.omega, float).reshape(n, 3)
        taut = self._modes(st.taut if taut is None else taut)
        norms = np.linalg.norm(q, axis=1)
        if np.max(np.abs(norms[taut] - 1), initial=0.0) > 1e-9:
            raise ValueError("PlantState.q: every taut cable direction must be a unit vector")
        if np.any(norms[~taut] > 1 + 1e-9):
            i = int(np.flatnonzero(~taut & (norms > 1 + 1e-9))[0])
            raise ValueError(f"PlantState.q[{i}]: a slack cable's r_i = (attachment - quad) / "
                             f"length must have |r_i| <= 1, got {norms[i]:.6g}")
        along = np.abs(np.sum(q * omega, axis=1))[taut]
        if np.max(along, initial=0.0) > 1e-9 * max(1.0, np.max(np.abs(omega))):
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
