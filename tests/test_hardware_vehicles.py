"""HardwareVehicles keeps the simulated Vehicles' contract and estimates as they do."""

import dataclasses
import os
import time

import numpy as np
import pytest

from link_helpers import link_text
from qpdrake.model import dynamics
from qpdrake.link import messages as msgs
from qpdrake.link.mavwire import MavEndpoint, load_key
from qpdrake.sim.mocap import MocapSettings, estimate_state
from qpdrake.model.plant import PayloadQuadsPlant
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from qpdrake.flight import build_diagram
from qpdrake.sim.vehicles import SimulatedVehicles
from qpdrake.resolve import prepare, resolve


@pytest.fixture
def scenario(tmp_path):
    return load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", link_text(str(tmp_path), 5.0))


def _ports(system):
    ins = {system.get_input_port(i).get_name(): system.get_input_port(i).size()
           for i in range(system.num_input_ports())}
    outs = {system.get_output_port(i).get_name(): system.get_output_port(i).size()
            for i in range(system.num_output_ports())}
    return ins, outs


def test_same_ports_as_the_simulated_vehicles(scenario):
    flight = build_diagram(prepare(scenario))                 # builds without opening any socket
    hv = flight.vehicles
    sim = SimulatedVehicles(flight.params, MocapSettings())
    (hi, ho), (si, so) = _ports(hv), _ports(sim)
    assert hi == si
    assert {k: v for k, v in ho.items() if k != "link_health"} == so
    assert ho["link_health"] == len(hv.health_names())
    assert flight.command_hold is None and flight.hardware


def test_estimate_from_the_wire_matches_the_simulated_path(scenario):
    flight = build_diagram(prepare(scenario))
    hv, params = flight.vehicles, flight.params
    link = hv.ground_link
    link.open()
    mocap = MavEndpoint(link.mocap, {}, system_id=250, key=load_key(scenario.hardware.key_file))
    try:
        rng = np.random.default_rng(3)
        st0 = PayloadQuadsPlant(params).HoverState(x0=[0.2, -0.1, 1.1])
        frames = []
        for k, t in enumerate((10.00, 10.01)):
            st = dataclasses.replace(st0, x0=st0.x0 + [0.01 * k, 0.0, -0.005 * k])
            xq = dynamics.quad_positions(params.arrays(), st) + rng.normal(0, 1e-3, (2, 3))
            bodies = [(st.x0, st.R0)] + [(xq[i], st.R[i]) for i in range(2)]
            frames.append((t, np.array([b[0] for b in bodies]), np.array([b[1] for b in bodies])))
            for comp, (p, R) in zip((1, 2, 3), bodies):
                mocap.mav.srcComponent = comp
                mocap.send(msgs.pose(int(t * 1e6), p, R), link.ground)
        deadline = time.monotonic() + 2.0
        while any(b.frames < 2 for b in link.bodies) and time.monotonic() < deadline:
            link.pump()
        got = hv.estimate()
        want = estimate_state(params.arrays(), frames[0][0], frames[0][1], frames[0][2],
                              frames[1][0], frames[1][1], frames[1][2])
        assert np.allclose(hv.layout.pack(got), hv.layout.pack(want), atol=1e-5)
        assert np.allclose(got.v0, [1.0, 0.0, -0.5], atol=1e-3)     # 1 cm and -5 mm in 10 ms
        assert link.missing() == [f"drone {i} (heartbeat from {a[0]}:{a[1]}, system id {s})"
                                  for i, (a, s) in enumerate(link.links)]
    finally:
        mocap.close()
        link.close()


@pytest.mark.parametrize("buffer_bytes, dropped", [(16384, True), (None, False)])
def test_a_senders_catch_up_burst_is_lost_only_at_a_small_socket(scenario, buffer_bytes,
                                                                   dropped):
    """The prompt-arming frame loss, in isolation. A mocap that stalls for 2 s and then
    catches up on its frame grid (hwsim does) sends 200 frames of each body at once. A
    receive buffer of Linux's default size holds ~256 of those 600 datagrams, a
    deliberately small one here ~20: the rest are dropped by the ground's own socket, and
    the ground counted the hole in the capture times as frames lost on the link. The count
    of its own drops (``dropped_at_socket``) equals those losses exactly, so they are told
    apart; with the buffer the ground asks for by default (8 MB) nothing is dropped."""
    flight = build_diagram(prepare(scenario))
    link = flight.vehicles.ground_link
    link.open() if buffer_bytes is None else link.open(receive_buffer_bytes=buffer_bytes)
    mocap = MavEndpoint(link.mocap, {}, system_id=250, key=load_key(scenario.hardware.key_file))

    def frame(k):
        for comp in (1, 2, 3):
            mocap.mav.srcComponent = comp
            mocap.send(msgs.pose(int((100.0 + 0.01 * k) * 1e6), [0.0, 0.0, 1.0], np.eye(3)),
                       link.ground)

    def read_all():
        """Pump until nothing new has come for 50 ms (loopback delivers in microseconds)."""
        count, quiet = -1, time.monotonic()
        while time.monotonic() - quiet < 0.05:
            link.pump()
            now = sum(b.frames for b in link.bodies) + link.counters.dropped_at_socket
            if now != count:
                count, quiet = now, time.monotonic()

    try:
        for k in range(10):                         # on time, read as they come
            frame(k)
            read_all()
        assert [b.lost for b in link.bodies] == [0, 0, 0]
        for k in range(10, 210):                    # the burst after the stall
            frame(k)
        read_all()
        frame(210)                                  # the next frame on time
        read_all()
        lost = sum(b.lost for b in link.bodies)
        if dropped:
            assert link.endpoint.receive_buffer_bytes <= 2 * buffer_bytes
            assert 500 < lost < 600, lost
        elif link.endpoint.receive_buffer_bytes >= 1 << 20:
            # 1 MB holds the burst; a user without root on a machine with Debian's
            # rmem_max (208 KB) gets 416 KB, which may not: then the count below is all.
            assert lost == 0
        assert link.counters.dropped_at_socket == lost
        assert sum(b.frames for b in link.bodies) + lost == 3 * 211
    finally:
        mocap.close()
        link.close()


def test_no_hwsim_is_a_clear_error(scenario, tmp_path):
    from qpdrake.link.link_client import LinkError
    from qpdrake.flight import fly
    scenario.hardware.connect_timeout_s = 0.3
    with pytest.raises(LinkError, match=r"nothing from: drone 0 \(heartbeat from 127\.0\.0\.1"):
        fly(scenario, progress=False)


def test_scenario_errors_name_the_field(tmp_path):
    from qpdrake.scenario import ScenarioError
    key = tmp_path / "key"
    key.write_text(os.urandom(32).hex())
    os.chmod(key, 0o600)
    for text, where in [("{hardware: {ground_address: 'nowhere'}}", "hardware.ground_address"),
                        ("{hardware: {drones: [{address: '127.0.0.1:1', system_id: 1}]}}",
                         "hardware.drones: 1 entries for 2 quads"),
                        ("{hardware: {pose_timeout_s: 0}}", "hardware.pose_timeout_s"),
                        ("{hardware: {formation_frequency_hz: 9}}",
                         r"hardware.formation_frequency_hz: must be in \[0, 5\] Hz, got 9"),
                        ("{hardware: {arming: maybe}}", "hardware.arming"),
                        ("{hwsim: {loss: 1.5}}", "hwsim.loss"),
                        ("{vehicles: real}", "vehicles: expected 'sim' or 'hardware'")]:
        with pytest.raises(ScenarioError, match=where):
            resolve(load_scenario(DEFAULT_SCENARIO_FILE, "two_quad_rod_airborne", text))


def test_a_stop_signal_before_take_off_aborts_the_wait_at_once(scenario):
    import signal
    import threading
    from qpdrake.link.link_client import LinkError
    from qpdrake.flight import fly
    scenario.hardware.connect_timeout_s = 5.0
    before = signal.getsignal(signal.SIGUSR1)
    sent = []

    def stop_once_waiting():        # after the gain design, once fly() is waiting for the link
        while signal.getsignal(signal.SIGUSR1) is before:
            time.sleep(0.01)
        time.sleep(0.2)
        sent.append(time.monotonic())
        os.kill(os.getpid(), signal.SIGUSR1)

    threading.Thread(target=stop_once_waiting, daemon=True).start()
    with pytest.raises(LinkError, match="stopped by SIGUSR1 before take-off"):
        fly(scenario, progress=False)
    assert sent and time.monotonic() - sent[0] < 1.0     # at once, not the 5 s timeout
    assert signal.getsignal(signal.SIGUSR1) is before       # handlers put back


def test_armed_link_disarms_closes_and_restores_on_an_exception(scenario, monkeypatch):
    """However a flight's ``with armed_link(...)`` block is left, an error included, every
    drone is told to disarm, the stop signals' old handlers are back and the link is closed
    (the wait and the arming, which need drones, are left out here)."""
    import signal
    from qpdrake.link import ground
    flight = build_diagram(prepare(scenario))
    link = flight.vehicles.ground_link
    monkeypatch.setattr(ground, "wait_for_link", lambda *args: None)
    monkeypatch.setattr(ground, "arm", lambda *args: None)
    sent = []
    monkeypatch.setattr(link, "send_arm", lambda arm, force=False: sent.append((arm, force)))
    stops = (signal.SIGINT, signal.SIGUSR1, signal.SIGTERM)
    before = [signal.getsignal(s) for s in stops]
    with pytest.raises(RuntimeError, match="mid-flight"):
        with ground.armed_link(flight, commands_now=None) as session:
            assert link.is_open
            assert all(signal.getsignal(s) == session.on_signal for s in stops)
            raise RuntimeError("mid-flight")
    assert not link.is_open
    assert sent == [(False, False)] * 5
    assert [signal.getsignal(s) for s in stops] == before


def test_the_lab_network_example_loads():
    from qpdrake.scenario import load_scenario
    here = os.path.dirname(os.path.abspath(__file__))
    s = load_scenario(os.path.join(here, os.pardir, "hardware", "lab_network.yaml"),
                      "two_quad_rod_lab")
    assert s.vehicles == "hardware" and s.hardware.allow_network
    assert s.hardware.key_file == os.path.expanduser("~/.qpdrake/lab.key")
    assert [a for a, _ in s.hardware.drone_links(2)] == [("10.42.0.11", 14555),
                                                        ("10.42.0.12", 14555)]
    # Each drone's bridge on its own machine, each PlutoX at its own WiFi's 192.168.4.1.
    from qpdrake.bridges.pluto_profile import PlutoProfileError, drone_profiles, load_pluto_profile
    profile = load_pluto_profile(os.path.join(here, os.pardir, "hardware", "profiles",
                                              "plutox.yaml"))
    for i in range(2):
        assert drone_profiles(s.hardware, 2, [i])[i] == (profile, ("192.168.4.1", 23))
    with pytest.raises(PlutoProfileError, match="needs its own pluto_address"):
        drone_profiles(s.hardware, 2)
