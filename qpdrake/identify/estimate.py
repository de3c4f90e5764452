"""What every fit returns: estimates with 95 % confidence intervals, the residual series
behind them, and the block statistics that keep those intervals honest when the
residuals are correlated (Savitzky-Golay derivatives smear white mocap noise over a
window, so neighbouring samples are not independent)."""

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import norm

# The two-sided 95 % normal quantile (1.959964), for Wald intervals value +- Z95 std.
Z95 = float(norm.ppf(0.975))


@dataclass(frozen=True)
class Estimate:
    """One identified number with its 95 % confidence interval [low, high]."""

    name: str      # what it is, e.g. "roll.gain_scale", "quad[1].thrust_scale"
    value: float   # the point estimate, in `unit`
    low: float     # lower end of the 95 % interval, in `unit` (-inf: unbounded)
    high: float    # upper end of the 95 % interval, in `unit` (+inf: unbounded)
    unit: str      # SI unit of value, low, high and std ("1" for a ratio)
    std: float     # standard error of value, in `unit` (the interval need not be value +- 1.96 std)

    @classmethod
    def normal(cls, name, value, std, unit):
        """A Wald interval value +- 1.96 std (std in `unit`)."""
        value, std = float(value), float(std)
        return cls(name, value, value - Z95 * std, value + Z95 * std, unit, std)

    def contains(self, x):
        """True when x (in `unit`) lies inside the 95 % interval."""
        return self.low <= x <= self.high

    @property
    def half_width(self):
        """Half the interval's width, in `unit` (inf when unbounded)."""
        return 0.5 * (self.high - self.low)

    @property
    def bounded(self):
        """True when both ends of the interval are finite."""
        return bool(np.isfinite(self.low) and np.isfinite(self.high))

    def __str__(self):
        return (f"{self.name} = {self.value:.6g} {self.unit} "
                f"[{self.low:.6g}, {self.high:.6g}] (std {self.std:.3g})")


@dataclass
class ResidualSeries:
    """One fit's residuals against time, for plots (measured minus model)."""

    name: str            # which fit and channel, e.g. "roll.angle", "quad[0].perpendicular"
    t: np.ndarray        # sample times, s, (k,)
    residual: np.ndarray  # residuals, in `unit`, (k,) or (k, c) for c components
    unit: str            # unit of the residuals


@dataclass
class Identification:
    """Every estimate of an identification run, and every fit's residual series."""

    estimates: list = field(default_factory=list)   # Estimate, in the order fitted
    residuals: list = field(default_factory=list)   # ResidualSeries, one or more per fit

    @classmethod
    def collect(cls, *fits):
        """One Identification from fit results (anything with .estimates and .residuals)."""
        out = cls()
        for f in fits:
            out.add(f)
        return out

    def add(self, fit):
        """Append a fit's estimates and residual series; a repeated name is an error."""
        names = {e.name for e in self.estimates}
        for e in fit.estimates:
            if e.name in names:
                raise ValueError(f"Identification: estimate {e.name!r} given twice")
            names.add(e.name)
        self.estimates.extend(fit.estimates)
        self.residuals.extend(fit.residuals)

    def __getitem__(self, name):
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(f"no estimate named {name!r}; have {[e.name for e in self.estimates]}")

    def names(self):
        """The estimates' names, in order."""
        return [e.name for e in self.estimates]


def residual_report(*fits):
    """{name: (t (s), residual)} of every residual series of the given fits, for plots."""
    out = {}
    for f in fits:
        for r in f.residuals:
            out[r.name] = (r.t, r.residual)
    return out


def uniform_step(t, what):
    """The sampling period (s) of times t, checked uniform to 1 % with no gap (raises)."""
    h, pieces = uniform_runs(t, what)
    if len(pieces) > 1:
        raise ValueError(f"{what}: {len(pieces) - 1} gaps of dropped frames (first at "
                         f"{np.asarray(t)[pieces[1][0]]:.3f} s); fit each uniform stretch alone")
    return h


def uniform_runs(t, what):
    """(sampling period h (s), [(start, stop)] index runs) of times t split where a step
    exceeds 1.5 h (dropped frames); inside a run the steps must be uniform to 1 %."""
    t = np.asarray(t, float)
    if t.ndim != 1 or len(t) < 3:
        raise ValueError(f"{what}: need at least 3 sample times, got shape {t.shape}")
    dt = np.diff(t)
    h = float(np.median(dt))
    if h <= 0:
        raise ValueError(f"{what}: times must increase")
    cut = np.flatnonzero(dt > 1.5 * h) + 1
    inside = np.delete(dt, cut - 1)
    if np.max(np.abs(inside - h)) > 0.01 * h:
        raise ValueError(f"{what}: between gaps the samples must be uniform in time (median "
                         f"step {h:.4g} s, steps from {inside.min():.4g} to {inside.max():.4g} s)")
    edges = np.concatenate([[0], cut, [len(t)]])
    return h, list(zip(edges[:-1], edges[1:]))


def runs(mask):
    """(start, stop) index pairs of the runs of True in a boolean array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2], edges[1::2]))


def block_rows(mask, block):
    """Row indices (b, block) of the non-overlapping blocks of `block` rows cut from each
    run of True in `mask` (a run's remainder is dropped), in time order."""
    starts = [a + block * np.arange((b - a) // block) for a, b in runs(mask)]
    starts = np.concatenate(starts) if starts else np.zeros(0, int)
    return starts[:, None] + np.arange(block)


def long_run_covariance(psi, adjacent=None):
    """Covariance of the sum of the rows of psi (b, p), rows zero-mean and dependent only
    on their neighbour (1-dependent: block statistics whose filters reach one block into
    the next): sum_b psi_b psi_b^T plus the lag-1 cross terms, made positive semi-definite.
    `adjacent` (b-1 bools) marks which consecutive rows are neighbours in time."""
    psi = np.asarray(psi, float).reshape(len(psi), -1)
    S = psi.T @ psi
    if len(psi) > 1:
        adj = np.ones(len(psi) - 1, bool) if adjacent is None else np.asarray(adjacent, bool)
        lag = (psi[:-1] * adj[:, None]).T @ psi[1:]
        S = S + lag + lag.T
    # The truncated kernel can give a slightly indefinite estimate; clip its eigenvalues.
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    return (V * np.clip(w, 0.0, None)) @ V.T
