"""Parameters: builders give the right physical numbers; bad values name their field."""

import copy

import numpy as np
import pytest

from qpdrake import (ParameterError, box_payload, load_system_params, make_system,
                     mdf_strip_payload, paper_rod_system, plutox_quad, point_payload,
                     regular_polygon_payload, triangle_plate_payload)
from qpdrake.model.params import validate_inertia


def _grid_inertia_of_polygon(corners, mass, steps=801):
    """Inertia of a uniform thin polygon by brute-force area sampling (independent of the formula)."""
    from matplotlib.path import Path
    lo, hi = corners[:, :2].min(0), corners[:, :2].max(0)
    xs = np.linspace(lo[0], hi[0], steps)
    ys = np.linspace(lo[1], hi[1], steps)
    X, Y = np.meshgrid(xs, ys)
    inside = Path(corners[:, :2]).contains_points(np.c_[X.ravel(), Y.ravel()])
    x, y = X.ravel()[inside], Y.ravel()[inside]
    x, y = x - x.mean(), y - y.mean()
    dm = mass / len(x)
    return dm * np.array([np.sum(y**2), np.sum(x**2), np.sum(x**2 + y**2)])


@pytest.mark.parametrize("n", [3, 4, 6])
def test_polygon_inertia_matches_area_integration(n):
    payload = regular_polygon_payload(n, mass=0.05, side=0.4, thickness=0.0)
    corners = np.array(payload.attachment_points)
    expected = _grid_inertia_of_polygon(corners, 0.05)
    J = np.array(payload.inertia)
    np.testing.assert_allclose(np.diag(J), expected, rtol=5e-3)
    # Corners are a regular polygon of the requested side.
    sides = np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)
    np.testing.assert_allclose(sides, 0.4, rtol=1e-12)


def test_paper_payloads():
    strip = mdf_strip_payload()
    assert strip.mass == 0.024
    J = np.array(strip.inertia)
    # Solid box: J_yy = m (L^2 + t^2) / 12 with L = 0.60 m, t = 3 mm.
    assert J[1, 1] == pytest.approx(0.024 * (0.6**2 + 0.003**2) / 12, rel=1e-12)
    np.testing.assert_allclose(strip.attachment_points, [[0.3, 0, 0], [-0.3, 0, 0]])
    tri = triangle_plate_payload()
    assert tri.mass == 0.023 and len(tri.attachment_points) == 3
    # Corners of a 0.60 m triangle lie 0.60/sqrt(3) from the centroid.
    np.testing.assert_allclose(np.linalg.norm(tri.attachment_points, axis=1), 0.6 / np.sqrt(3))
    assert plutox_quad().mass == 0.052


def test_box_payload_uses_solid_box_inertia():
    b = box_payload(2.0, (0.3, 0.2, 0.1), [[0.15, 0.1, 0.05], [-0.15, -0.1, 0.05]])
    np.testing.assert_allclose(np.diag(b.inertia), 2.0 / 12 * np.array(
        [0.2**2 + 0.1**2, 0.3**2 + 0.1**2, 0.3**2 + 0.2**2]))


def _bad(mutator, field):
    sysp = copy.deepcopy(paper_rod_system())
    mutator(sysp)
    with pytest.raises(ParameterError, match=field):
        sysp.validate()


def test_bad_masses_and_lengths_name_the_field():
    _bad(lambda s: setattr(s.payload, "mass", 0.0), r"payload\.mass")
    _bad(lambda s: setattr(s.payload, "mass", -1.0), r"payload\.mass")
    _bad(lambda s: setattr(s.quads[1], "mass", -0.05), r"quads\[1\]\.mass")
    _bad(lambda s: setattr(s.cables[0], "length", 0.0), r"cables\[0\]\.length")
    _bad(lambda s: setattr(s.cables[1], "length", float("nan")), r"cables\[1\]\.length")
    _bad(lambda s: setattr(s.quads[0], "max_thrust", 0.0), r"quads\[0\]\.max_thrust")
    _bad(lambda s: setattr(s.quads[0], "max_tilt_deg", 95.0), r"quads\[0\]\.max_tilt_deg")
    _bad(lambda s: setattr(s, "gravity", -9.81), r"gravity")


def test_bad_inertias_name_the_field():
    _bad(lambda s: setattr(s.quads[0], "inertia", [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]),
         r"quads\[0\]\.inertia: inertia must be symmetric")
    _bad(lambda s: setattr(s.payload, "inertia", [[1, 0, 0], [0, -1, 0], [0, 0, 1]]),
         r"payload\.inertia: inertia must be positive definite")
    _bad(lambda s: setattr(s.payload, "inertia", [[1, 0, 0], [0, 1, 0], [0, 0, 3]]),
         r"payload\.inertia: .*triangle inequality")
    _bad(lambda s: setattr(s.quads[1], "inertia", [[1, 0], [0, 1]]), r"quads\[1\]\.inertia")
    # A flat plate sits exactly on the triangle-inequality boundary and is accepted.
    validate_inertia([[1, 0, 0], [0, 2, 0], [0, 0, 3]], "plate")


def test_attachment_points_and_counts():
    _bad(lambda s: s.payload.attachment_points.__setitem__(1, [0.3, 0.0, 0.0]),
         r"payload\.attachment_points\[1\]: duplicates attachment_points\[0\]")
    _bad(lambda s: setattr(s.payload, "attachment_points", []), r"n >= 1")
    _bad(lambda s: s.quads.pop(), r"quads: 1 given but payload\.attachment_points has 2")
    _bad(lambda s: s.cables.append(copy.deepcopy(s.cables[0])),
         r"cables: 3 given but payload\.attachment_points has 2")
    _bad(lambda s: s.payload.attachment_points.__setitem__(0, [0.3, 0.0]),
         r"payload\.attachment_points\[0\]")


def test_yaml_round_trip_and_errors(tmp_path):
    text = """
payload:
  name: rod
  mass: 0.024
  inertia: [[1e-6, 0, 0], [0, 7.2e-4, 0], [0, 0, 7.2e-4]]
  attachment_points: [[0.3, 0, 0], [-0.3, 0, 0]]
quads:
  - {mass: 0.052, inertia: [[6e-5, 0, 0], [0, 6e-5, 0], [0, 0, 1.1e-4]]}
  - {mass: 0.060, inertia: [[6e-5, 0, 0], [0, 6e-5, 0], [0, 0, 1.1e-4]]}
cables: [{length: 0.5}, {length: 0.45}]
"""
    path = tmp_path / "sys.yaml"
    path.write_text(text)
    sysp = load_system_params(filename=str(path))
    assert sysp.n == 2 and sysp.quads[1].mass == 0.060 and sysp.cables[1].length == 0.45
    with pytest.raises(ParameterError, match=r"quads\[1\]\.mass"):
        load_system_params(data=text.replace("mass: 0.060", "mass: -0.060"))
    with pytest.raises(RuntimeError, match="masss"):
        load_system_params(data=text.replace("mass: 0.060", "masss: 0.060"))


def test_make_system_copies_quads():
    sysp = make_system(point_payload(0.1, np.diag([1e-3, 1e-3, 2e-3]),
                                     [[0.1, 0, 0], [-0.1, 0, 0]]))
    sysp.quads[0].inertia[0][0] = 5.0
    assert sysp.quads[1].inertia[0][0] != 5.0
