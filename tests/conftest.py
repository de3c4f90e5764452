import json
import os
import sys
import tempfile

import pytest

# The tests import helpers.py and mbp_reference.py from this folder.
sys.path.insert(0, os.path.dirname(__file__))

# The realtime two-process flights (link_helpers.fly) append one line each to this report:
# flown, retried for a machine stall or not, and why. The summary at the end says how many
# were retried, and the suite fails if more than one in ten was: a retry may absorb a
# machine that stalls now and then, never a machine (or code) that stalls every time.
MAX_RETRIED_FRACTION = 0.1
_REPORT = "QPDRAKE_FLIGHT_REPORT"


def pytest_configure(config):
    if hasattr(config, "workerinput"):         # a pytest-xdist worker: the main one set it
        return
    folder = tempfile.mkdtemp(prefix="qpdrake-tests-")
    os.environ[_REPORT] = os.path.join(folder, "flights.jsonl")
    open(os.environ[_REPORT], "w").close()
    # Gain designs are remembered on disk (design/analysis.py): within this run every
    # process shares them, and nothing designed outside the run (older code, a hand-made
    # entry) is read.
    os.environ["QPDRAKE_CACHE_DIR"] = os.path.join(folder, "cache")


def _flights():
    path = os.environ.get(_REPORT)
    if not path or not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def _tally():
    """(first flights flown, the retried ones as report entries)."""
    flights = _flights()
    first = [f for f in flights if "second_of" not in f]
    return len(first), [f for f in first if f["retried"]]


@pytest.hookimpl(tryfirst=True)
def pytest_sessionfinish(session, exitstatus):
    if hasattr(session.config, "workerinput"):
        return
    flown, retried = _tally()
    if flown and len(retried) > MAX_RETRIED_FRACTION * flown:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if hasattr(config, "workerinput"):
        return
    flown, retried = _tally()
    if not flown:
        return
    tr = terminalreporter
    tr.section("realtime flights")
    tr.write_line(f"{flown} two-process flights flown, {len(retried)} retried for a machine "
                  f"stall (limit: one in {round(1 / MAX_RETRIED_FRACTION)}); report: "
                  f"{os.environ[_REPORT]}")
    loops = {}
    for f in _flights():
        for name, a in f.get("loops", {}).items():
            loops.setdefault(name, []).append(a)
    for name, accounts in loops.items():
        tr.write_line(f"  {name} loop: worst tick {max(a['max_ms'] for a in accounts):.1f} ms "
                      f"late; {sum(a['misses'] for a in accounts)} missed deadlines of "
                      f"{sum(a['ticks'] for a in accounts)} ticks, "
                      f"{sum(a['overruns'] for a in accounts)} of them overruns")
    for f in retried:
        tr.write_line(f"  retried {f['test']}: {f['why']}")
    if len(retried) > MAX_RETRIED_FRACTION * flown:
        tr.write_line(f"FAILED: {len(retried)} of {flown} flights retried, more than one in "
                      f"{round(1 / MAX_RETRIED_FRACTION)}: this machine stalls its realtime "
                      "loops too often for the flights to be evidence", red=True)


# The suite runs on pytest-xdist workers (scripts/run_tests.sh). The realtime flights go to
# one worker, one after another and first (they are the longest group): a realtime process
# flies beside the other worker's computing, never beside another flight. Every other module
# stays whole on one worker, so its module-scoped fixtures are built once.
REALTIME_MODULES = ("test_hardware_e2e", "test_pluto_e2e", "test_crazyflie_e2e", "test_fly",
                    "test_mocap_bridge", "test_identify_hwsim")


def pytest_collection_modifyitems(config, items):
    def group(item):
        name = item.module.__name__
        return "realtime" if name in REALTIME_MODULES else name
    for item in items:
        item.add_marker(pytest.mark.xdist_group(group(item)))
    items.sort(key=lambda item: group(item) != "realtime")      # stable: otherwise as found
