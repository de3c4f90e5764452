"""What a newcomer reads first: ``qpdrake --help``, ``--version`` and ``qpdrake scenarios``."""

import os
import subprocess
import sys

import qpdrake
from qpdrake.scenario import DEFAULT_SCENARIO_FILE, describe_scenarios


def _run(*args):
    return subprocess.run([sys.executable, "-m", "qpdrake.cli", *args], capture_output=True,
                          text=True, timeout=120)


def test_help_tells_what_the_tool_does_in_plain_words():
    r = _run("--help")
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "cable-suspended payload" in out and "PAC + CAC" in out
    assert "``" not in out and ":func:" not in out        # no reStructuredText markup
    for command in ("scenarios", "simulate", "linearize", "fly", "hwsim", "keygen"):
        assert command in out, command
    assert "qpdrake scenarios" in out                       # an example to start from


def test_version():
    r = _run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"qpdrake {qpdrake.__version__}", r


def test_scenarios_lists_every_scenario_with_its_description():
    r = _run("scenarios")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert DEFAULT_SCENARIO_FILE in lines[0]
    listed = {line.split()[0]: line for line in lines[1:]}
    assert list(listed) == ["two_quad_rod", "two_quad_rod_uncontrolled", "two_quad_rod_airborne",
                            "three_quad_triangle", "three_quad_triangle_airborne",
                            "six_quad_hexagon", "three_crazyflie_triangle"]
    assert "The paper's experiment" in listed["two_quad_rod"]
    assert all(len(line.split(None, 1)) == 2 for line in lines[1:])


def test_scenarios_of_another_file_and_a_missing_one(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("hover_only:\n  description: >-\n    just hovering,\n    nothing else\n"
                    "bare: {}\n")
    assert describe_scenarios(str(path)) == [("hover_only", "just hovering, nothing else"),
                                             ("bare", "")]
    r = _run("scenarios", "--scenario_file", str(path))
    assert r.returncode == 0 and "just hovering, nothing else" in r.stdout
    assert "(no description)" in r.stdout
    r = _run("scenarios", "--scenario_file", os.path.join(str(tmp_path), "nope.yaml"))
    assert r.returncode == 2 and "--scenario_file: no such file" in r.stderr


def test_diagram_draws_the_flight_as_built(tmp_path, capsys):
    import shutil
    from qpdrake.cli import main
    out = tmp_path / "rod.svg"
    status = main(["diagram", "--scenario_name", "two_quad_rod_airborne", "--scenario_text",
                   "{simulation: {engine: drake}}", "--output", str(out)])
    # The Graphviz text is written either way; the picture only where `dot` is installed
    # (else the command says so and exits 1, as a run writes diagram.dot alone).
    drawn = [(tmp_path / "rod.dot").read_text()]
    if shutil.which("dot"):
        assert status == 0
        drawn.append(out.read_text())
    else:
        assert status == 1 and "Graphviz 'dot' not found" in capsys.readouterr().err
    for text in drawn:
        # the Drake engine's own blocks, and the followers' PAC and CAC
        for name in ("name=plant", "name=attitude_pid", "name=command_link", "name=PAC",
                     "name=CAC[0]"):
            assert name in text
    assert main(["diagram", "--scenario_name", "two_quad_rod_airborne", "--output",
                 str(tmp_path / "no" / "such" / "x.svg")]) == 1
    assert "--output: cannot write" in capsys.readouterr().err
    assert main(["diagram", "--scenario_name", "nope", "--output", str(out)]) == 2
