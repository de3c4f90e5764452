"""The package as a user installs it: a wheel, not the repository checkout.

The wheel is built from this checkout and installed (without its dependencies, which
this environment already has) into a new, empty virtual environment outside the
repository; qpdrake then runs from another folder, finding its scenarios as package data.
Everything happens offline: no build isolation, no index.
"""

import os
import pathlib
import subprocess
import sys
import sysconfig
import venv

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
# The new environment must see only what it installed (a PYTHONPATH pointing at a checkout
# would make pip think qpdrake is already there).
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python of the new environment, its site-packages, what the install added there)."""
    root = tmp_path_factory.mktemp("wheel")
    dist = root / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "--no-index", "--quiet", "-w", str(dist), str(REPO)], check=True,
                   cwd=root, env=ENV)
    wheel = next(dist.glob("qpdrake-*.whl"))
    env = root / "env"
    venv.EnvBuilder(with_pip=False).create(env)
    python = env / "bin" / "python"
    site = pathlib.Path(subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True, env=ENV).stdout.strip())
    before = set(os.listdir(site))
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
                    "--no-index", "--quiet", str(wheel)], check=True, cwd=root, env=ENV)
    added = set(os.listdir(site)) - before
    # The dependencies come from this environment's site-packages, as a plain path (its
    # .pth files, the editable install of the checkout among them, are not read).
    (site / "zz_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python, site, added


def test_the_wheel_adds_only_the_package_to_site_packages(installed):
    _, site, added = installed
    assert {name for name in added if not name.endswith(".dist-info")} == {"qpdrake"}, added
    assert len([name for name in added if name.endswith(".dist-info")]) == 1, added
    assert (site / "qpdrake" / "scenarios" / "paper.yaml").is_file()


def test_the_installed_package_runs_from_another_folder(installed, tmp_path):
    python, site, _ = installed
    where = subprocess.run([str(python), "-c", "import qpdrake, qpdrake.scenario as s; "
                            "print(qpdrake.__file__); print(s.DEFAULT_SCENARIO_FILE)"],
                           check=True, capture_output=True, text=True, cwd=tmp_path,
                           env=ENV).stdout.split()
    assert all(pathlib.Path(w).is_relative_to(site) for w in where), where
    result = subprocess.run([str(python), "-m", "qpdrake.cli", "linearize", "--scenario_name",
                             "two_quad_rod"], capture_output=True, text=True, cwd=tmp_path,
                            timeout=300, env=ENV)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "verified" in result.stdout.lower(), result.stdout[-2000:]
