"""The package's house rules, read from its own source (docs/architecture.md):

- every module belongs to one layer, and imports (function-level ones included) go only
  to its own layer or the layers below it;
- no import cycles among modules;
- no module much over 500 lines.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "qpdrake"
# Lowest first; the modules directly in qpdrake/ are the top layer.
LAYERS = ["common", "model", "control", "design", "pilot", "sim", "link", "bridges", "hwsim"]
TOP = len(LAYERS)
# Folders of the top layer: what flies whole scenarios (qpdrake.flight) many times.
TOP_FOLDERS = ["sweep", "identify"]
MAX_LINES = 500


def _modules():
    out = {}
    for f in sorted(ROOT.rglob("*.py")):
        parts = ("qpdrake",) + f.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


MODULES = _modules()


def layer(name):
    """Layer index of a module or package name under qpdrake."""
    parts = name.split(".")
    if len(parts) >= 2 and parts[1] in LAYERS:
        return LAYERS.index(parts[1])
    return TOP


def imports(name, path):
    """The qpdrake modules ``name`` imports, anywhere in its body, as (target, line)."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                full = f"{base}.{alias.name}"
                found.append((full if full in MODULES else base, node.lineno))
        elif isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
    return [(t, line) for t, line in found if t in MODULES and t != name]


GRAPH = {name: imports(name, path) for name, path in MODULES.items()}


def test_every_module_has_a_layer_folder_or_is_top_level():
    for name in MODULES:
        parts = name.split(".")
        assert len(parts) <= 2 or parts[1] in LAYERS + TOP_FOLDERS, \
            f"{name}: not in a layer folder"


def test_no_import_reaches_a_higher_layer():
    bad = []
    for name, targets in GRAPH.items():
        if name == "qpdrake":
            continue           # the package's own __init__ re-exports the public API
        for target, line in targets:
            # The package root re-exports every layer: only the top may import it.
            if layer(target) > layer(name) or (target == "qpdrake" and layer(name) < TOP):
                bad.append(f"{MODULES[name].relative_to(ROOT.parent)}:{line} imports {target} "
                           f"(layer {layer(name)} -> {layer(target)})")
    assert not bad, "imports from a higher layer:\n" + "\n".join(bad)


def _cycles(graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w, _ in graph[v]:
            # a package's __init__ re-exporting its own modules is not a cycle
            if v.startswith(w + ".") or w.startswith(v + "."):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    assert _cycles(GRAPH) == []


def test_the_cycle_check_finds_a_cycle():
    # The check itself, on a made-up graph, so a silent pass cannot hide a broken walk.
    graph = {"a": [("b", 1)], "b": [("c", 1)], "c": [("a", 1)], "d": [("a", 1)]}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_the_layer_walk_sees_function_level_imports():
    targets = {t for t, _ in GRAPH["qpdrake.cli"]}
    assert "qpdrake.hwsim.server" in targets      # imported inside a command's function


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_size(name):
    lines = len(MODULES[name].read_text().splitlines())
    assert lines <= MAX_LINES, f"{name}: {lines} lines (split it along its seams)"


def test_importing_the_package_opens_no_link():
    # `import qpdrake` (a notebook, a sweep worker) must not load the wire, pymavlink, the
    # bridges or hwsim: they come in only when a hardware flight or command uses them.
    import subprocess
    import sys
    code = ("import sys, qpdrake; print(' '.join(m for m in sys.modules if m == 'pymavlink' "
            "or m.split('.')[:2] in (['qpdrake', 'hwsim'], ['qpdrake', 'bridges']) "
            "or m in ('qpdrake.link.mavwire', 'qpdrake.link.hardware_vehicles', "
            "'qpdrake.link.ground')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == []
    # ... and the check sees them once they are used.
    code = code.replace("import sys, qpdrake;", "import sys, qpdrake, qpdrake.hwsim.server;")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert {"pymavlink", "qpdrake.link.mavwire", "qpdrake.hwsim.server"} <= set(out.stdout.split())


# Who may resolve a scenario or design gains: the top layer only (qpdrake/*.py, sweep/);
# below it a block is built from what it is given. The design layer defines the design and
# calls its own helpers; nothing else below the top calls these.
TOP_ONLY_CALLS = {"resolve", "prepare", "design_gains", "gains_for", "design_follower_gains"}
DESIGN_MODULES = {"qpdrake.design.analysis", "qpdrake.design.gains"}
# The one module that may ask a block whether it has a port (the Vehicles contract).
PORT_PROBES = {"HasOutputPort", "HasInputPort", "HasSubsystemNamed"}
CONTRACT_MODULES = {"qpdrake.sim.vehicles"}


def _calls(path, names):
    """(name, line) of every call of a function or method called one of ``names``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if name in names:
                out.append((name, node.lineno))
    return out


def test_only_the_top_resolves_or_designs():
    bad = [f"{MODULES[name].relative_to(ROOT.parent)}:{line} calls {call}"
           for name in MODULES if layer(name) < TOP and name not in DESIGN_MODULES
           for call, line in _calls(MODULES[name], TOP_ONLY_CALLS)]
    assert not bad, "resolving or designing below the top layer:\n" + "\n".join(bad)


def test_no_port_probes_outside_the_contract():
    bad = [f"{MODULES[name].relative_to(ROOT.parent)}:{line} calls {call}"
           for name in MODULES if name not in CONTRACT_MODULES
           for call, line in _calls(MODULES[name], PORT_PROBES)]
    assert not bad, "asking a block for a port by name (declare it in a contract):\n" + \
        "\n".join(bad)


def test_the_call_rules_see_calls(tmp_path):
    # The rules themselves, on made-up code, so a silent pass cannot hide a broken walk.
    f = tmp_path / "m.py"
    f.write_text("def g(s, v):\n    x = resolve(s)\n    return v.HasOutputPort('a') and x\n")
    assert _calls(f, TOP_ONLY_CALLS) == [("resolve", 2)]
    assert _calls(f, PORT_PROBES) == [("HasOutputPort", 3)]


def _block_names(system, depth):
    names = []
    for s in system.GetSystems():
        names.append(s.get_name())
        if depth > 1 and hasattr(s, "GetSystems"):
            names += _block_names(s, depth - 1)
    return names


@pytest.mark.parametrize("picture, scenario_name, text", [
    ("two_quad_rod.svg", "two_quad_rod", None),
    ("two_quad_rod_drake.svg", "two_quad_rod", "{simulation: {engine: drake}}"),
    ("three_quad_triangle.svg", "three_quad_triangle", None),
])
def test_the_diagram_pictures_show_the_blocks_the_code_builds(picture, scenario_name, text):
    # docs/architecture.md shows these pictures; `qpdrake diagram` redraws them.
    import re
    from qpdrake.flight import build_diagram
    from qpdrake.resolve import prepare
    from qpdrake.scenario import load_scenario
    flight = build_diagram(prepare(load_scenario(scenario_name=scenario_name,
                                                 scenario_text=text)))
    built = {flight.diagram.get_name(), *_block_names(flight.diagram, 2)}
    svg = (ROOT.parent / "diagrams" / picture).read_text()
    drawn = set(re.findall(r"name=([^<&\s]+)", svg))
    assert drawn == built, (f"diagrams/{picture} is stale: redraw it with qpdrake diagram "
                            f"(missing {sorted(built - drawn)}, gone {sorted(drawn - built)})")
    assert {"PAC", "CAC[0]"} <= drawn
