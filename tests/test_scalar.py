"""Scalar types and the system's declared structure (as Drake's quadrotor tests do)."""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff

from helpers import asymmetric_system, random_state
from qpdrake import PayloadQuadsPlant, PayloadQuadsPlant_, paper_triangle_system


def _float_xdot(plant, context, x, u):
    context.SetContinuousState(x)
    plant.get_input_port().FixValue(context, u)
    return plant.EvalTimeDerivatives(context).CopyToVector()


@pytest.mark.parametrize("mode", ["thrust_moment", "thrust_vector"])
def test_autodiff_matches_float_and_central_differences(mode):
    n = 3
    sysp = asymmetric_system(n, seed=4)
    plant = PayloadQuadsPlant(sysp, input_mode=mode)
    ad = plant.ToAutoDiffXd()
    assert isinstance(ad, PayloadQuadsPlant_[AutoDiffXd])
    assert ad.input_mode == mode and ad.params is plant.params
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(9)
    plant.SetState(context, random_state(rng, n, quad_attitudes=(mode == "thrust_moment")))
    x = context.get_continuous_state_vector().CopyToVector()
    width = 4 if mode == "thrust_moment" else 3
    u = rng.normal(size=width * n) * 0.1 + (np.tile([0.6, 0, 0, 0], n) if width == 4
                                             else np.tile([0, 0, 0.6], n))
    nx, nu = len(x), len(u)
    ad_context = ad.CreateDefaultContext()
    z = InitializeAutoDiff(np.concatenate([x, u])).ravel()
    ad_context.SetContinuousState(z[:nx])
    ad.get_input_port().FixValue(ad_context, z[nx:])
    ad_xdot = ad.EvalTimeDerivatives(ad_context).CopyToVector()
    xdot = _float_xdot(plant, context, x, u)
    np.testing.assert_allclose(ExtractValue(ad_xdot).ravel(), xdot, rtol=1e-13, atol=1e-13)
    jac = ExtractGradient(ad_xdot)
    h = 1e-6
    fd = np.zeros((nx, nx + nu))
    for k in range(nx + nu):
        dz = np.zeros(nx + nu)
        dz[k] = h
        plus = _float_xdot(plant, context, x + dz[:nx], u + dz[nx:])
        minus = _float_xdot(plant, context, x - dz[:nx], u - dz[nx:])
        fd[:, k] = (plus - minus) / (2 * h)
    scale = np.max(np.abs(jac))
    assert scale > 1.0  # the Jacobian is far from trivial
    np.testing.assert_allclose(jac, fd, atol=1e-6 * scale)


def test_symbolic_is_not_offered():
    # Only float and AutoDiffXd are instantiated (see plant.py for why).
    with pytest.raises(RuntimeError):
        PayloadQuadsPlant(paper_triangle_system()).ToSymbolic()


@pytest.mark.parametrize("mode", ["thrust_moment", "thrust_vector"])
def test_direct_feedthrough(mode):
    plant = PayloadQuadsPlant(paper_triangle_system(), input_mode=mode)
    u = plant.get_input_port()
    assert u.get_name() == mode
    for name in ["state", "payload_pose", "quad_positions", "cable_directions", "energy"]:
        assert not plant.HasDirectFeedthrough(u.get_index(), plant.GetOutputPort(name).get_index()), name
    for name in ["cable_tensions", "slack_cables"]:
        assert plant.HasDirectFeedthrough(u.get_index(), plant.GetOutputPort(name).get_index()), name


def test_port_sizes():
    n = 3
    plant = PayloadQuadsPlant(paper_triangle_system())
    sizes = {plant.get_output_port(i).get_name(): plant.get_output_port(i).size()
             for i in range(plant.num_output_ports())}
    assert sizes == {"state": plant.layout.size, "payload_pose": 7, "quad_positions": 3 * n,
                     "cable_directions": 3 * n, "cable_tensions": n, "slack_cables": n,
                     "energy": 1}
    assert plant.layout.size == 3 + 4 + 3 * n + 4 * n + 6 + 3 * n + 3 * n
    design = PayloadQuadsPlant(paper_triangle_system(), input_mode="thrust_vector")
    assert design.layout.size == 13 + 6 * n and design.get_input_port().size() == 3 * n
    with pytest.raises(ValueError, match="input_mode"):
        PayloadQuadsPlant(paper_triangle_system(), input_mode="rpm")
