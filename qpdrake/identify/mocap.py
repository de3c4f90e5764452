"""What the motion capture alone tells: the cables' lengths (quad to attachment point,
while taut) and the mocap's own noise."""

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter
from scipy.special import comb
from scipy.stats import chi2, t as student

from ..model.linalg import rotations_from_quaternions
from .estimate import Estimate, ResidualSeries, long_run_covariance, runs, uniform_runs


@dataclass
class CableFit:
    """Each cable's length as measured while taut."""

    lengths: list          # Estimate per cable ("cable[i].length"), m
    blocks: np.ndarray     # blocks averaged per cable
    t: np.ndarray          # sample index (or time, s, when given) of each row
    residual: np.ndarray   # smoothed distance minus fitted length, m, (N, n); nan where slack

    @property
    def estimates(self):
        """The estimates in report order."""
        return list(self.lengths)

    @property
    def residuals(self):
        """One distance residual series per cable (nan where the cable was not used)."""
        return [ResidualSeries(f"cable[{i}].length", self.t, self.residual[:, i], "m")
                for i in range(self.residual.shape[1])]


def fit_cable_lengths(payload_pos, payload_quat, quad_pos, attachment_points, taut=None, *,
                      t=None, window=21, block=25, attitude_noise=0.0):
    """Each cable's length |x_i - (x0 + R0 r_i)| over the rows where it is taut.

    payload_pos: (N, 3) payload centre of mass, m, world; payload_quat: (N, 4) its
    attitude [w, x, y, z]; quad_pos: (N, n, 3) quad centres of mass, m; attachment_points:
    (n, 3) in the payload frame, m; taut: (N, n) bools, the rows where cable i is taut
    (default all); t: (N,) the rows' times, s (default: consecutive frames), which cut
    the record where frames were dropped or rows left out; window: Savitzky-Golay window,
    frames; block: frames averaged per block (at least the window; short blocks, many of
    them, keep the scatter's own estimate steady); attitude_noise: the mocap's attitude
    noise, rad (fit_mocap_noise), to undo the pull it gives the attachment points.
    Returns a CableFit.

    Both ends are smoothed (cubic Savitzky-Golay) before the distance is taken: the norm
    of a noisy vector is biased long by about the noise across the cable squared over
    twice the length (5 um at 1 mm noise, a fifth of the mean's standard error over a
    minute), and smoothing divides that bias by the window's length. The distances are then
    correlated over a window, so the interval is from block means (a stretching cable's
    slow wander is in their scatter too), with Student's t on the block count.
    """
    x0 = np.asarray(payload_pos, float)
    N = len(x0)
    xq = np.asarray(quad_pos, float).reshape(N, -1, 3)
    n = xq.shape[1]
    rho = np.asarray(attachment_points, float).reshape(n, 3)
    taut = np.ones((N, n), bool) if taut is None else np.asarray(taut, bool).reshape(N, n)
    if block < window:
        raise ValueError(f"block ({block} frames) must be at least the window ({window})")
    R0 = rotations_from_quaternions(np.asarray(payload_quat, float).reshape(N, 4))
    # A noisy attitude R exp(hat(d)), d ~ N(0, s^2 I), carries a point r to (1 - s^2) R r
    # on average: the attachment points seem pulled towards the centre by s^2 |r|.
    attach = x0[:, None, :] + np.einsum("kab,nb->kna", R0, rho) / (1.0 - attitude_noise ** 2)
    residual = np.full((N, n), np.nan)
    lengths, counts = [], []
    # Runs of consecutive frames: the smoothing must not reach across a gap.
    pieces = [(0, N)] if t is None else uniform_runs(t, "fit_cable_lengths: t")[1]
    for i in range(n):
        means, run = [], []
        dist = np.full(N, np.nan)
        for a, b in [(lo + a, lo + b) for lo, hi in pieces for a, b in runs(taut[lo:hi, i])]:
            if b - a < max(window, block):
                continue
            ends = savgol_filter(attach[a:b, i] - xq[a:b, i], window, 3, axis=0)
            dist[a:b] = np.linalg.norm(ends, axis=1)
            k = (b - a) // block
            means.append(dist[a:a + k * block].reshape(k, block).mean(axis=1))
            run += [len(means)] * k
        if not means:
            raise ValueError(f"fit_cable_lengths: cable {i} has no taut run of {block} frames")
        means = np.concatenate(means)
        value = float(means.mean())
        # Neighbouring blocks of one run share the smoothing's reach; other pairs nothing.
        adjacent = np.diff(run) == 0
        var = long_run_covariance(means - value, adjacent)[0, 0] / len(means) ** 2
        std = float(np.sqrt(var))
        q = student.ppf(0.975, max(len(means) - 1, 1))
        lengths.append(Estimate(f"cable[{i}].length", value, value - q * std, value + q * std,
                                "m", std))
        counts.append(len(means))
        residual[:, i] = dist - value
    rows = np.arange(N, dtype=float) if t is None else np.asarray(t, float)
    return CableFit(lengths=lengths, blocks=np.array(counts), t=rows, residual=residual)


@dataclass
class NoiseFit:
    """The mocap's white-noise level on one kind of channel."""

    sigma: Estimate        # noise standard deviation per channel, in the channels' unit
    dof: float             # effective degrees of freedom of the chi-square interval
    t: np.ndarray          # time of each difference (its first sample), s
    residual: np.ndarray   # the differences scaled to one noise sample, (k, c)

    @property
    def estimates(self):
        """The estimate, in a list."""
        return [self.sigma]

    @property
    def residuals(self):
        """The scaled differences."""
        return [ResidualSeries(self.sigma.name, self.t, self.residual, self.sigma.unit)]


def fit_mocap_noise(t, series, *, order=4, name="position_noise", unit="m"):
    """The standard deviation of white noise on mocap channels, from finite differences.

    t: (N,) frame times, s (a gap of more than 1.5 frames splits the record); series:
    (N,) or (N, ...) channels sharing one noise level (positions, m; or unwrapped
    attitude angles, rad); order: the difference's order; name, unit: the estimate's.
    Returns a NoiseFit.

    Why differences, not the residual of a smooth fit: the order-k difference is the
    shortest filter that cancels every polynomial of degree k-1, so a hovering drone's
    motion leaks in as h^k times its k-th derivative (order 4 at 100 Hz: 1e-8 s^4 times
    the snap, 40 um for a 1 cm sway at 4 Hz, beside the 4 mm that 0.5 mm of noise
    becomes) while white noise of variance sigma^2 comes out with variance
    sigma^2 C(2k, k) exactly. Neighbouring differences
    share samples, so the chi-square interval has the effective degrees of freedom of
    the filtered noise, nu = count / sum_lag rho_lag^2 (Satterthwaite); the noise must be
    white (a mocap that low-pass filters its poses reads low here).
    """
    t = np.asarray(t, float)
    x = np.asarray(series, float).reshape(len(t), -1)
    h = float(np.median(np.diff(t)))
    gaps = np.concatenate([[True], np.diff(t) > 1.5 * h])
    coeff = np.array([(-1) ** j * comb(order, j) for j in range(order + 1)])
    power = float(coeff @ coeff)
    diffs, times = [], []
    starts = np.flatnonzero(gaps)
    for a, b in zip(starts, list(starts[1:]) + [len(t)]):
        if b - a > order:
            diffs.append(np.diff(x[a:b], n=order, axis=0))
            times.append(t[a:b - order])
    if not diffs:
        raise ValueError(f"fit_mocap_noise: no run of more than {order} frames")
    d = np.concatenate(diffs)
    count = d.size
    var = float(np.sum(d * d)) / (count * power)
    rho = np.correlate(coeff, coeff, "full") / power
    dof = count / float(rho @ rho)
    lo, hi = chi2.ppf([0.975, 0.025], dof)
    sigma = np.sqrt(var)
    est = Estimate(name, sigma, float(np.sqrt(dof * var / lo)), float(np.sqrt(dof * var / hi)),
                   unit, float(sigma / np.sqrt(2 * dof)))
    return NoiseFit(sigma=est, dof=dof, t=np.concatenate(times), residual=d / np.sqrt(power))
