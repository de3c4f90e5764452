"""common/jit.py: an edit in any file behind a compiled kernel is seen at once (its disk
caches), and no kernel compiles while a flight runs (its signatures).

The case that once ran stale: the entry calls a helper in an unchanged file, which calls a
function from an edited file; numba keys the helper's cache on its own file only.
"""

import json
import os
import subprocess
import sys
import textwrap

from qpdrake.common.jit import COMPILING_NOTICE


def _write(folder, name, text):
    (folder / name).write_text(textwrap.dedent(text))


RUN = """
import sys
sys.path.insert(0, {folder!r})
from qpdrake.common import jit
import leaf, middle, top
f = jit.compiled(top.entry, helpers=(middle.helper, leaf.scale))
print(f(1.0))
"""


def _write_leaf(folder, k):
    """leaf.py, whose constant K the tests edit behind the kernels that call scale."""
    _write(folder, "leaf.py", f"""
        K = {k}
        def scale(x):
            return K * x
        """)


def _python(folder, program):
    """``program`` (RUN or SHARED) run in a fresh Python on ``folder``: (stdout's last line,
    stderr)."""
    out = subprocess.run([sys.executable, "-c", program.format(folder=str(folder))],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip().splitlines()[-1], out.stderr


def _run(folder):
    return float(_python(folder, RUN)[0])


def test_an_edit_two_calls_down_is_not_served_from_a_stale_cache(tmp_path):
    _write_leaf(tmp_path, 2.0)
    _write(tmp_path, "middle.py", """
        def helper(x):
            return scale(x) + 1.0
        """)
    _write(tmp_path, "top.py", """
        def entry(x):
            return helper(x) * 10.0
        """)
    assert _run(tmp_path) == 30.0
    assert list(tmp_path.glob("__pycache__/*.nbi"))           # cached on disk
    assert _run(tmp_path) == 30.0                             # served from the cache
    _write_leaf(tmp_path, 5.0)
    assert _run(tmp_path) == 60.0                             # the edit, not the cache



SHARED = """
import json, sys
sys.path.insert(0, {folder!r})
from qpdrake.common import jit
import leaf, middle, top
f8 = jit.signature("f8", "f8")          # compiled (and saved) at once, as every kernel is
a = jit.compiled(middle.helper, signature=f8)    # an entry, and a helper of b's
b = jit.compiled(top.b, helpers=(middle.helper, leaf.scale), signature=f8)
values = [a(1.0), b(1.0)]
misses = sum(sum(d.stats.cache_misses.values()) for d in jit._DISPATCHERS)
print(json.dumps(dict(values=values, misses=misses)))
"""


def test_a_kernel_that_is_another_kernels_helper_stays_cached(tmp_path):
    """A function that is a kernel and a helper of another (eom_hybrid, in the stepper) has
    one disk cache for both: the second kernel's first look must not flush what the first
    has just saved (every second start of a fresh install compiled six kernels again, 5 s
    before its flight), and an edit behind only one of them is still seen."""
    _write_leaf(tmp_path, 2.0)
    _write(tmp_path, "middle.py", """
        def helper(x):
            return x + 1.0
        """)
    _write(tmp_path, "top.py", """
        def b(x):
            return scale(helper(x)) + helper(1)    # an int: b's own version of helper
        """)

    def run():
        last, stderr = _python(tmp_path, SHARED)
        # A person is told once when kernels compile (half a minute on a fresh install).
        return dict(json.loads(last), said=stderr.count(COMPILING_NOTICE))

    first = run()
    assert first["values"] == [2.0, 6.0] and first["misses"] > 0 and first["said"] == 1
    assert run() == dict(values=[2.0, 6.0], misses=0, said=0)       # all from the cache
    _write_leaf(tmp_path, 5.0)
    edited = run()
    assert edited["values"] == [2.0, 12.0] and edited["misses"] > 0 and edited["said"] == 1
    assert run() == dict(values=[2.0, 12.0], misses=0, said=0)


FLIGHTS = """
import json
from qpdrake.flight import fly
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, load_scenario
short = ("pilot: {waypoints: [{time: 0, position: [0, 0, 0]}, {time: 1, position: [0, 0, 0.2]}]}, "
         "phases: {land_after_s: 0.5}, simulation: {duration: 14, engine: ENGINE}")
out = {}
for name, text in (("two_quad_rod", short.replace("ENGINE", "compiled")),
                   ("two_quad_rod", short.replace("ENGINE", "drake") + ", mocap: {rate_hz: 100}"),
                   ("three_quad_triangle_airborne", "simulation: {duration: 2}")):
    scenario = load_scenario(DEFAULT_SCENARIO_FILE, name, "{" + text + "}")
    _, _, info = fly(scenario, progress=False)
    out[f"{name} {scenario.simulation.engine}"] = dict(
        compiled_in_flight=info["kernels_compiled_in_flight"], crashed=info["crashed"],
        phases=[e["phase"] for e in info.get("phase_events", [])])
print(json.dumps(out))
"""


def test_nothing_compiles_in_flight(tmp_path):
    """In a fresh process (no kernel asked for yet), every kernel a flight calls compiles,
    or loads from numba's disk cache, before the flight, none in it (common/jit.py). Seen
    before: the ground compiled the Envelope's frame again for a read-only array at the
    engage instant of a realtime flight (a 1.7 s stall), and the pose watchdog landed it.
    Flown: take-off to landing on both engines (the hybrid cables and the floor, the
    phases, the mocap), and the triangle in the air (the envelope, the followers). The
    link's ground and hwsim report the same count (tests/link_helpers.py checks theirs)."""
    out = subprocess.run([sys.executable, "-c", FLIGHTS], capture_output=True, text=True,
                         timeout=900, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    assert out.returncode == 0, out.stderr[-3000:]
    flights = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(flights) == 3, flights
    for name, f in flights.items():
        assert f["compiled_in_flight"] == 0 and not f["crashed"], (name, f)
    for name in ("two_quad_rod compiled", "two_quad_rod drake"):
        assert flights[name]["phases"][-1] == "landed", flights[name]
