"""The gains the controllers fly and the pilot model they assume: plain records, made by
the design layer (design/gains.py designs them on the minimal coordinates) and read by
control (control/follower.py: PAC and CAC; control/leader.py and pilot/: the leader).
Here, below the design: control uses them and never reads design's types."""

from dataclasses import dataclass, field


@dataclass
class LeaderModel:
    """The person on the leader, modelled as PD steering the payload to a target.

    A pilot flies the drone they hold: by default the PD acts on the leader's own
    position error towards the point above the payload target (the hover geometry
    x_1* = x0* + rho_1 + l_1 e3), which carries the payload there. Acting on the
    payload's position through the leader alone ("payload_position") is
    non-collocated: it drives the leader's own cable unstable (spectral abscissa
    about +0.7 1/s for the paper's rod at 1 rad/s, whatever the followers do
    unless designed for it), see docs/linearization.md.
    """

    # What the PD acts on: "leader_position" or "payload_position".
    feedback: str = "leader_position"
    # Closed-loop natural frequency of the payload position per axis (x, y, z), rad/s,
    # as if the leader moved the whole mass; kp = m_total w^2.
    natural_frequency: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.5])
    # Damping ratio per axis; kd = 2 zeta w m_total.
    damping: list[float] = field(default_factory=lambda: [0.9, 0.9, 0.9])


@dataclass
class FollowerGains:
    """PAC and CAC gains of each follower (followers are quads 1..n-1), SI units.

    K_eta0 [N/rad], K_eta0dot [N s/rad]: 3x3 each; K_xi [N/rad], K_xidot [N s/rad]: 3x2.
    """

    K_eta0: list[list[list[float]]] = field(default_factory=list)
    K_eta0dot: list[list[list[float]]] = field(default_factory=list)
    K_xi: list[list[list[float]]] = field(default_factory=list)
    K_xidot: list[list[list[float]]] = field(default_factory=list)
    # Unit payload-frame axis the cables cannot turn the payload about (the rod's long
    # axis), whose spin the follower errors leave out; zeros: none. The design sets it
    # from the controllability analysis (design.analysis.uncontrollable_spin_axis).
    invariant_axis: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    @property
    def num_followers(self):
        """Number of followers the gains are for (n - 1)."""
        return len(self.K_eta0)

    @staticmethod
    def from_columns(K, n, eta0, eta0dot, xi, xidot):
        """FollowerGains from the follower rows of K (3 per follower): columns ``eta0`` and
        ``eta0dot`` (slices) for PAC, ``xi(f)`` and ``xidot(f)`` (slices of follower f's
        own cable) for CAC, in whatever coordinates K acts on."""
        g = FollowerGains()
        for f in range(n - 1):
            rows = slice(3 * f, 3 * f + 3)
            g.K_eta0.append(K[rows, eta0].tolist())
            g.K_eta0dot.append(K[rows, eta0dot].tolist())
            g.K_xi.append(K[rows, xi(f)].tolist())
            g.K_xidot.append(K[rows, xidot(f)].tolist())
        return g
