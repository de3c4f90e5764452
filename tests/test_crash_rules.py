"""The crash rules' compiled screen (model.crash.crash_screen) never hides a crash: on random
states, near and past every rule's threshold, check_state with the screen gives exactly what
its full Python path gives."""

import numpy as np

from helpers import random_state
from qpdrake.model.crash import CrashRules
from qpdrake.model.state import StateLayout
from qpdrake.scenario import load_scenario


def _unscreened(rules, x):
    """check_state with the screen forced to say 'look'."""
    screen = rules._screen
    rules._screen = lambda *args: True
    try:
        return rules.check_state(x)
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
                 CrashRules(params, layout)]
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
                screened, full = r.check_state(x), _unscreened(r, x)
                assert screened == full, (name, trial, screened, full)
                kinds.add(None if full is None else " ".join(full.split()[:2]))
        # Clean states and crashes of every kind were among them.
        assert {None, "non-finite state", "payload below", "payload hit"} <= kinds, kinds
        assert any(k.startswith("quad") for k in kinds if k), kinds
