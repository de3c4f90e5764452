"""hwsim's faults and attacks: what a bad link and a hostile network do to the datagrams.

- ``FaultyPipe``: loss, latency and jitter (``hwsim`` fields) on every datagram, one pipe
  each way;
- ``LinkCut`` / ``LinkCuts``: scheduled cuts (``--cut_link``) of a drone's or the mocap's
  datagrams (MAVLink, or a Crazyflie's CRTP over UDP), or of a PlutoX's TCP connection;
- ``Attacker``: hostile mocap datagrams to the ground (``--attacks_hz``), for the security
  tests: every one must be rejected under its own name.
"""

import collections
import heapq
import os
import time
from dataclasses import dataclass

from ..link import messages as msgs
from ..link.mavwire import LinkConfigError, MavEndpoint, mavlink, signing_timestamp


class FaultyPipe:
    """Loss, latency and jitter on datagrams: ``push`` now, ``due`` when their time comes."""

    def __init__(self, settings, rng):
        self.s, self.rng = settings, rng
        self._heap, self._seq = [], 0
        self.dropped = 0

    def push(self, now, item, lossless=False):
        """Queue ``item`` at ``now``; ``lossless``: delayed as any, never dropped."""
        if not lossless and self.s.loss > 0 and self.rng.random() < self.s.loss:
            self.dropped += 1
            return
        delay = self.s.latency_s + (self.rng.uniform(0, self.s.jitter_s) if self.s.jitter_s else 0)
        self._seq += 1
        heapq.heappush(self._heap, (now + delay, self._seq, item))

    def due(self, now):
        out = []
        while self._heap and self._heap[0][0] <= now:
            out.append(heapq.heappop(self._heap)[2])
        return out


@dataclass
class LinkCut:
    """From flight time ``at_s`` on, drop drone ``drone``'s datagrams ("both" ways, or only
    "telemetry" from it: MAVLink to the ground, or in Crazyflie mode CRTP to its bridge);
    drone -1 means the mocap stream. "tcp" (Pluto mode) closes the drone's TCP connection
    once at ``at_s`` instead: its bridge must reconnect."""

    drone: int
    at_s: float
    direction: str = "both"


def parse_cut(text):
    """LinkCut from "DRONE@SECONDS[:telemetry]" (DRONE = quad index, or "mocap")."""
    try:
        who, _, rest = text.partition("@")
        at, _, direction = rest.partition(":")
        cut = LinkCut(-1 if who == "mocap" else int(who), float(at), direction or "both")
        if cut.direction not in ("both", "telemetry", "tcp") or cut.at_s < 0 or \
                (cut.drone < 0 and cut.direction == "tcp") or cut.drone < -1:
            raise ValueError
        return cut
    except ValueError:
        raise ValueError(f"--cut_link: expected DRONE@SECONDS[:telemetry|:tcp] like '1@4.0', "
                         f"got {text!r}") from None


class LinkCuts:
    """The scheduled link cuts of one run of ``n`` drones, checked against its firmware kind
    (hwsim.firmware: "mavlink", "pluto" or "crazyflie"; a PlutoX's link is cut as ":tcp",
    a MAVLink or Crazyflie drone's datagrams as "both" or ":telemetry")."""

    def __init__(self, cuts, n, firmware="mavlink"):
        pluto = firmware == "pluto"
        for c in cuts:
            where = f"--cut_link {c.drone}@{c.at_s:g}:{c.direction}"
            if c.drone >= n:
                raise LinkConfigError(f"{where}: there is no drone {c.drone} (quads 0..{n - 1})")
            if c.drone >= 0 and (c.direction == "tcp") != pluto:
                raise LinkConfigError(f"{where}: " + (
                    "a PlutoX's link is TCP: cut it with ':tcp'" if pluto else
                    "':tcp' needs hwsim.firmware: pluto"))
        self.cuts = list(cuts)
        self.dropped = 0
        self.started = {}               # "drone@at_s" -> unix time of its first dropped datagram
        self._tcp_done = set()

    def drops(self, drone, telemetry, flight_t):
        """True (and counted) if a cut in force at ``flight_t`` drops a datagram of ``drone``
        (-1: the mocap) going to the ground (``telemetry``) or coming from it."""
        for c in self.cuts:
            if c.drone == drone and flight_t >= c.at_s and c.direction != "tcp" and \
                    (c.direction == "both" or telemetry):
                self.started.setdefault(f"{drone}@{c.at_s}", time.time())
                self.dropped += 1
                return True
        return False

    def tcp_due(self, flight_t):
        """Yield each drone whose TCP connection a cut closes by ``flight_t``, once per cut."""
        for c in self.cuts:
            if c.direction == "tcp" and flight_t >= c.at_s and id(c) not in self._tcp_done:
                self._tcp_done.add(id(c))
                self.started.setdefault(f"{c.drone}@{c.at_s}", time.time())
                yield c.drone


class Attacker:
    """Hostile mocap datagrams to the ground, cycling through the kinds it must reject."""

    KINDS = ("unsigned", "bad_signature", "replayed", "foreign_address")

    def __init__(self, hardware, key, mocap_ep, ground):
        self.system_id, self.key = hardware.mocap_system_id, key
        self.mocap_ep, self.ground = mocap_ep, ground
        self.sent = {kind: 0 for kind in self.KINDS}
        self._history = collections.deque()   # genuine mocap datagrams of the last 2 s
        self._foreign = None

    def remember(self, now, data):
        """Note a genuine mocap datagram sent at ``now``: the replay attack resends old ones.
        Only the last 2 s are kept, so a long run without attacks does not grow."""
        self._history.append((now, data))
        while now - self._history[0][0] > 2.0:
            self._history.popleft()

    def attack(self, now, k, st):
        """The ``k``-th hostile datagram: a pose 0.5 m off the payload's in PlantState ``st``."""
        kind = self.KINDS[k % 4]
        msg = msgs.pose(int(time.time() * 1e6), st.x0 + [0.5, 0, 0], st.R0)
        if kind in ("unsigned", "bad_signature"):
            rogue = mavlink.MAVLink(None, srcSystem=self.system_id,
                                    srcComponent=msgs.PAYLOAD_COMPONENT)
            if kind == "bad_signature":
                rogue.signing.secret_key = os.urandom(32)
                rogue.signing.sign_outgoing = True
                rogue.signing.link_id = self.system_id
                rogue.signing.timestamp = signing_timestamp() + 1000
            self.mocap_ep.send_bytes(msg.pack(rogue), self.ground)
        elif kind == "replayed":
            old = [d for t, d in self._history if now - t > 0.5]
            if not old:
                return
            self.mocap_ep.send_bytes(old[-1], self.ground)
        else:
            if self._foreign is None:
                self._foreign = MavEndpoint(("127.0.0.1", 0), {}, system_id=self.system_id,
                                            key=self.key, signing=self.key is not None,
                                            link_id=99)
            self._foreign.send(msg, self.ground)
        self.sent[kind] += 1
