"""The crash rules' compiled screen (model.crash.crash_screen) never hides a crash: on random
states, near and past every rule's threshold, judge_state with the screen gives exactly what
its full Python path gives."""

import numpy as np
import pytest

from helpers import random_state
from qpdrake.model.crash import REST_M, CrashRules
from qpdrake.model.state import StateLayout
from qpdrake.scenario import load_scenario
from qpdrake.resolve import resolve


def _unscreened(rules, x):
    """judge_state with the screen forced to say 'look'."""
    screen = rules._screen
    rules._screen = lambda *args: True
    try:
        return rules.judge_state(x)
    finally:
        rules._screen = screen


def test_the_screen_agrees_with_the_rules_everywhere():
    rng = np.random.default_rng(11)
    for name in ("two_quad_rod_airborne", "three_quad_triangle_airborne"):
        params = load_scenario(scenario_name=name).system.build()
        n = params.n
        layout = StateLayout(n, quad_attitudes=True)
        rules = [CrashRules(params, layout, floor_z=0.0, tilt_margin_deg=5.0),
                 CrashRules(params, layout, floor_z=0.1, floor_depth=0.02),
                 CrashRules(params, layout, tilt_margin_deg=0.0),
                 CrashRules(params, layout),
                 CrashRules(params, layout, floor_z=0.0, tilt_margin_deg=5.0, collisions=True,
                            cable_contact_m=0.01, cable_clearance_m=0.1)]
        kinds = set()
        for trial in range(1500):
            st = random_state(rng, n, rate_scale=0.5)
            # Heights around the floors, quads rolled around their tilt limits (to 60 deg).
            st.x0 = np.array([0.0, 0.0, rng.uniform(-0.2, 1.2)])
            st.R = np.array([[[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]
                             for a in np.radians(rng.uniform(0.0, 60.0, n))])
            x = layout.pack(st)
            if trial % 50 == 0:
                x[rng.integers(len(x))] = (np.nan, np.inf, -np.inf)[trial // 50 % 3]
            for r in rules:
                screened, full = r.judge_state(x), _unscreened(r, x)
                assert screened == full, (name, trial, screened, full)
                kinds.add(None if full is None else " ".join(full.split()[:2]))
        # Clean states and crashes of every kind were among them.
        assert {None, "non-finite state", "payload below", "payload hit"} <= kinds, kinds
        assert any(k.startswith("quad") for k in kinds if k), kinds
        assert any(k.startswith(("quads", "cables")) for k in kinds if k), kinds   # collisions


def _rules(params, **kw):
    """The rules a flight judges by, collisions on (sim.monitors.CrashMonitor's)."""
    layout = StateLayout(params.n, quad_attitudes=True)
    return CrashRules(params, layout, collisions=True, cable_contact_m=0.01,
                      cable_clearance_m=0.1, **kw), layout


def _hover(params):
    from qpdrake.model.plant import PayloadQuadsPlant
    return PayloadQuadsPlant(params).HoverState(x0=[0.0, 0.0, 1.0])


def _tilted(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def test_every_rule_of_the_mechanism_running_into_itself_is_a_crash():
    """Each rule driven on its own, on the paper's rod and triangle hovering at 1 m: the
    state passes until its geometry reaches the rule, which then names what happened."""
    rod = load_scenario(scenario_name="two_quad_rod_airborne").system.build()
    tri = load_scenario(scenario_name="three_quad_triangle_airborne").system.build()
    rules, layout = _rules(rod)
    st = _hover(rod)
    assert rules.judge_state(layout.pack(st)) is None
    # The rod's two quads swung towards each other over the strip, 0.6 - sin(a) m apart
    # (cables tilted by a): their rotor discs (0.09 m each) meet past 24.8 deg.
    for angle, crash in ((20.0, False), (26.0, True)):
        a = np.radians(angle)
        st.q = np.array([[np.sin(a), 0.0, -np.cos(a)], [-np.sin(a), 0.0, -np.cos(a)]])
        why = rules.judge_state(layout.pack(st))
        assert (why is not None) == crash, (angle, why)
    assert why.startswith("quads 0 and 1 collided: their rotor discs overlap")
    # Tilted further, past each other: the drones clear, the cables cross.
    a = np.radians(60.0)
    st.q = np.array([[np.sin(a), 0.01, -np.cos(a)], [-np.sin(a), -0.01, -np.cos(a)]])
    st.q = np.array([_tilted(q) for q in st.q])
    assert rules.judge_state(layout.pack(st)).startswith("cables 0 and 1 crossed")
    # A cable near horizontal: its drone barely above its attachment point.
    st = _hover(rod)
    for angle, crash in ((75.0, False), (80.0, True)):           # 0.129 m and 0.087 m up
        a = np.radians(angle)
        st.q = np.array([[-np.sin(a), 0.0, -np.cos(a)], [0.0, 0.0, -1.0]])
        why = rules.judge_state(layout.pack(st))
        assert (why is not None) == crash, (angle, why)
    assert why.startswith("quad 0 only 0.087 m above its own cable's attachment point")
    # The triangle: quad 0's slack cable lets it sink onto the plate; quad 1 swung into
    # quad 2's cable.
    rules, layout = _rules(tri)
    st = _hover(tri)
    p = tri.arrays()
    # The quad 0.15 m up, or 0.1 mm above its attachment: its (flat) disc in the plate.
    for drop, crash in ((0.35, False), (0.4999, True)):
        st.q = st.q.copy()
        st.q[0] = np.array([0.0, 0.0, -(0.5 - drop) / 0.5])  # a slack slot: |r| < 1
        why = rules.judge_state(layout.pack(st, taut=[0, 1, 1]))
        assert (why is not None) == crash, (drop, why)
    assert why.startswith("quad 0's rotors hit the payload")
    st = _hover(tri)
    rho, l = p["rho"], p["l"]
    # Cable 2 tilted 50 deg towards attachment 1, and quad 1 (its cable slack) 5 cm beside
    # cable 2's middle: inside its rotor disc, clear of quad 2 and of the plate.
    a2, a1 = st.x0 + rho[2], st.x0 + rho[1]
    u = _tilted((a1 - a2) * [1, 1, 0])
    a = np.radians(50.0)
    st.q[2] = -(np.sin(a) * u + np.cos(a) * np.array([0.0, 0.0, 1.0]))
    mid = a2 - 0.5 * l[2] * st.q[2]
    quad1 = mid + 0.05 * np.cross([0.0, 0.0, 1.0], u)
    st.q[1] = (a1 - quad1) / l[1]
    assert np.linalg.norm(st.q[1]) < 1
    why = rules.judge_state(layout.pack(st, taut=[1, 0, 1]))
    assert why.startswith("quad 1's rotors hit cable 2"), why


def _sampled_disc_gap(c, R, radius, x0, R0, h):
    """A rotor disc's gap to the payload's box by brute force: the disc (centre c, plane
    normal to R's third column) sampled on 400 rings x 400 angles, each point's distance to
    the box by its clamp in the box's frame; where the disc reaches into the box, the
    sphere round its centre (as model.crash words it)."""
    r = np.linspace(0.0, radius, 400)[:, None, None]
    a = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)[None, :, None]
    pts = (c + r * (np.cos(a) * R[:, 0] + np.sin(a) * R[:, 1])).reshape(-1, 3)
    local = (pts - x0) @ R0
    gap = np.linalg.norm(np.maximum(np.abs(local) - h, 0.0), axis=1).min()
    if gap > 1e-6:
        return gap
    return np.linalg.norm(np.maximum(np.abs((c - x0) @ R0) - h, 0.0)) - radius


def test_a_rotor_disc_is_flat_against_the_payload():
    """A level drone 6 cm above the rod lying on the floor, its centre 3 cm beyond the
    rod's end, is 5.85 cm clear of its top (its disc's plane; the sphere round its centre
    reaches into the box: the blind descents' false crashes); the same drone at the rod's
    height, 3 cm beyond its end, has its disc 6 cm into it (the sphere's depth), and one
    resting on the floor (model.crash.REST_M) is not judged, nor its height above an
    attachment resting there."""
    params = load_scenario(scenario_name="two_quad_rod_airborne").system.build()
    rules, layout = _rules(params)
    half = params.payload.half_extents[0]
    st = _hover(params)
    st.x0 = np.array([0.0, 0.0, 0.0])
    st.R0 = np.identity(3)
    st.R = np.array([np.identity(3)] * params.n)
    l, rho = params.arrays()["l"], params.arrays()["rho"]

    def gap(quad0):
        st.q = st.q.copy()
        st.q[0] = (rho[0] - quad0) / l[0]
        assert np.linalg.norm(st.q[0]) < 1                     # a slack cable
        return rules.approaches(layout.pack(st, taut=[0, 1]))[1]
    np.testing.assert_allclose(gap([half + 0.03, 0.0, 0.06]), 0.0585, atol=1e-6)
    np.testing.assert_allclose(gap([half + 0.03, 0.0, 0.021]), 0.0195, atol=1e-6)
    assert gap([half + 0.03, 0.0, 0.0015]) == pytest.approx(0.03 - 0.09, abs=1e-6)
    rest = CrashRules(params, layout, floor_z=0.0015 - REST_M, collisions=True,
                      cable_clearance_m=0.1)
    st.q[0] = (rho[0] - np.array([half + 0.03, 0.0, 0.0015])) / l[0]
    assert rest.approaches(layout.pack(st, taut=[0, 1]))[1] > 0.0
    # Its cable taut along the floor, the drone landing 4 cm up beside the rod: no crash
    # with the rod on the floor, its cable in its rotors with the rod 2 mm higher.
    st.q[0] = _tilted([-np.sqrt(l[0] ** 2 - 0.04 ** 2), 0.0, -0.04])
    assert rest.judge_state(layout.pack(st)) is None
    st.x0 = np.array([0.0, 0.0, 0.002])
    assert "its cable is in its rotors" in rest.judge_state(layout.pack(st))


def test_the_closest_approaches_agree_with_a_sampled_geometry():
    """model.crash.geometry against the same distances found by brute force here (every
    segment sampled at 2001 points, the payload's box by its clamp), on random states."""
    rng = np.random.default_rng(5)
    params = load_scenario(scenario_name="three_quad_triangle_airborne").system.build()
    p, n = params.arrays(), params.n
    rules, layout = _rules(params)
    radius = np.array([q.rotor_radius for q in params.quads])
    h = np.array(params.payload.half_extents)
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    for _ in range(40):
        st = random_state(rng, n, max_cable_angle_deg=80.0)
        R0, x0 = st.R0, st.x0
        attach = x0 + p["rho"] @ R0.T
        quad = attach - p["l"][:, None] * st.q
        cable = [quad[i] + s * (attach[i] - quad[i]) for i in range(n)]
        dd = min(np.linalg.norm(quad[i] - quad[j]) - radius[i] - radius[j]
                 for i in range(n) for j in range(i + 1, n))
        dp = min(_sampled_disc_gap(quad[i], st.R[i], radius[i], x0, R0, h) for i in range(n))
        dc = min(np.linalg.norm(cable[j] - quad[i], axis=1).min() - radius[i]
                 for i in range(n) for j in range(n) if j != i)
        cc = min(np.linalg.norm(cable[i][:, None] - cable[j][None, ::20], axis=2).min()
                 for i in range(n) for j in range(i + 1, n))
        up = min(quad[:, 2] - attach[:, 2])
        got = rules.approaches(layout.pack(st))
        np.testing.assert_allclose(got[[0, 2]], [dd, dc], atol=3e-4)
        # The disc sampled 400 x 400 in polar steps finds gaps at most ~1 mm too wide.
        assert got[1] <= dp + 1e-9 and dp - got[1] < 1.5e-3, (got[1], dp)
        assert got[3] <= cc + 1e-12 and cc - got[3] < 0.02        # sampled coarser
        assert got[4] == np.float64(up) or abs(got[4] - up) < 1e-12


def test_a_flight_that_collides_is_a_crash_and_hwsim_judges_alike():
    """The triangle's quads, 0.6 m apart at hover, come within 0.54 m of each other in its
    square: with rotors reaching 0.275 m instead of 0.09 that is a collision, which the
    flight's crash monitor reports (the envelope off: on, its spacing limit prevents it);
    hwsim's physics judges by the same rules."""
    import dataclasses
    from qpdrake.design.analysis import gains_for
    from qpdrake.flight import fly
    from qpdrake.hwsim.physics import HwsimPhysics
    from qpdrake.scenario import SystemSpec
    scenario = load_scenario(scenario_name="three_quad_triangle_airborne")
    params = scenario.system.build()
    gains, _ = gains_for(scenario, params)          # the rotors' size changes no design
    for q in params.quads:
        q.rotor_radius = 0.275
    big = dataclasses.replace(scenario, system=SystemSpec(preset="custom", custom=params))
    # With the envelope on, its spacing limit keeps the quads apart and the square flies.
    _, logs, info = fly(resolve(big, gains=gains), progress=False)
    assert not info["crashed"], info["crash_reason"]
    from qpdrake.control.envelope import LIMITS
    assert logs["envelope"][1][:, LIMITS.index("spacing")].any()
    off = dataclasses.replace(big, envelope=dataclasses.replace(big.envelope, enabled=False))
    info = fly(resolve(off, gains=gains), progress=False)[2]
    assert info["crashed"] and "collided: their rotor discs overlap" in info["crash_reason"]
    assert info["crash_time_s"] > 1.0, info                   # not at the hover start
    hwsim = HwsimPhysics(big, params)
    assert np.array_equal(hwsim.rules.limits, _rules(params)[0].limits)
