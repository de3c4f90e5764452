"""Named access to the minimal coordinates about hover, so nobody counts offsets.

Layout (docs/linearization.md), z = [x, x', (PID integrals)]:

    dx0 (3)  eta0 (3)  s (2n)  [zeta (3n)]  |  rates of the same, same order  |  [pid (3n)]

- dx0: payload position deviation, m;  eta0: payload rotation vector, rad;
- s: cable i's s_i = C^T xi_i (xi_i its small rotation vector), rad;
- zeta: quad i's attitude rotation vector (full loop only), rad;
- the rate blocks (``*_rate``) are the time derivatives, m/s and rad/s;
- pid: the onboard attitude PIDs' integrals, roll/pitch/yaw per quad, rad s (full loop only).

The follower errors have their own layout, control.follower.ErrorLayout.
"""

PID_AXES = ("roll", "pitch", "yaw")


class MinimalLayout:
    """Slices of the minimal hover coordinates z for n quads (m, rad, and their rates)."""

    def __init__(self, n, quad_attitudes=False, pid_integrals=False):
        self.n = n
        self.quad_attitudes = quad_attitudes
        self.pid_integrals = pid_integrals
        conf = [("dx0", 3), ("eta0", 3), ("s", 2 * n)]
        if quad_attitudes:
            conf.append(("zeta", 3 * n))
        sizes = conf + [(f"{name}_rate", k) for name, k in conf]
        if pid_integrals:
            sizes.append(("pid", 3 * n))
        self.slices = {}
        start = 0
        for name, k in sizes:
            self.slices[name] = slice(start, start + k)
            start += k
        self.nx = sum(k for _, k in conf)
        self.size = start
        self.configuration = slice(0, self.nx)
        self.rates = slice(self.nx, 2 * self.nx)
        self.dx0, self.eta0, self.s = self["dx0"], self["eta0"], self["s"]
        self.dx0_rate, self.eta0_rate = self["dx0_rate"], self["eta0_rate"]
        self.s_rate = self["s_rate"]

    # Optional blocks raise when absent rather than returning None: x[None] = v would
    # silently broadcast over the whole vector.
    @property
    def zeta(self):
        """Slice of all quad attitudes zeta_1..zeta_n (3n, rad; only with quad_attitudes)."""
        return self["zeta"]

    @property
    def zeta_rate(self):
        """Slice of all quad attitude rates (3n, rad/s; only with quad_attitudes)."""
        return self["zeta_rate"]

    @property
    def pid(self):
        """Slice of all PID integrals (3n, rad s; only with pid_integrals)."""
        return self["pid"]

    def __getitem__(self, name):
        """The slice of a block by name, e.g. layout['s_rate']."""
        if name not in self.slices:
            raise KeyError(f"MinimalLayout: no {name!r} block (quad_attitudes="
                           f"{self.quad_attitudes}, pid_integrals={self.pid_integrals})")
        return self.slices[name]

    def _part(self, block, i, width):
        """Slice of quad/cable i's entries (``width`` of them) within a block."""
        if not 0 <= i < self.n:
            raise IndexError(f"MinimalLayout: quad {i} out of range for n = {self.n}")
        start = self[block].start + width * i
        return slice(start, start + width)

    def cable(self, i):
        """Slice of s_i (2, rad): cable i's minimal coordinates."""
        return self._part("s", i, 2)

    def cable_rate(self, i):
        """Slice of s_i' (2, rad/s)."""
        return self._part("s_rate", i, 2)

    def attitude(self, i):
        """Slice of zeta_i (3, rad): quad i's attitude (only with quad_attitudes)."""
        return self._part("zeta", i, 3)

    def attitude_rate(self, i):
        """Slice of zeta_i' (3, rad/s)."""
        return self._part("zeta_rate", i, 3)

    def pid_integral(self, i):
        """Slice of quad i's PID integrals (roll, pitch, yaw; rad s; only with pid_integrals)."""
        return self._part("pid", i, 3)

    def names(self):
        """One human-readable name per entry, e.g. 's[1].y', "eta0.z'", 'pid_integral[0].yaw'."""
        conf = [f"dx0.{c}" for c in "xyz"] + [f"eta0.{c}" for c in "xyz"]
        conf += [f"s[{i}].{c}" for i in range(self.n) for c in "xy"]
        if self.quad_attitudes:
            conf += [f"zeta[{i}].{c}" for i in range(self.n) for c in "xyz"]
        out = conf + [f"{name}'" for name in conf]
        if self.pid_integrals:
            out += [f"pid_integral[{i}].{axis}" for i in range(self.n) for axis in PID_AXES]
        return out
