"""A standalone 3-D replay (Meshcat's static HTML) of a logged flight.

The payload is drawn as a box (or a thin plate through its attachment points),
each quad as a flat box, each cable as a cylinder scaled and turned to join its
quad to its attachment point in every frame. The HTML inlines Meshcat's
JavaScript, so it opens in a browser with no network.
"""

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, MeshcatAnimation, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix

from ..model import dynamics


def _payload_extent(rho):
    span = rho.max(axis=0) - rho.min(axis=0)
    return np.maximum(span, [0.015, 0.015, 0.003])


def _cable_pose(start, end):
    """Pose of a unit-length, z-aligned cylinder stretched from start to end (scaled later)."""
    d = end - start
    length = np.linalg.norm(d)
    z = d / max(length, 1e-12)
    # Any rotation taking e3 to z; the cylinder is round so its spin is irrelevant.
    R = RotationMatrix.MakeFromOneVector(z, 2)
    return RigidTransform(R, 0.5 * (start + end)), length


def add_geometry(meshcat, params):
    """Add the payload, quads and cables to ``meshcat`` (posed later by ``pose_bodies``)."""
    p = params.arrays()
    meshcat.SetObject("payload", Box(*_payload_extent(p["rho"])), Rgba(0.7, 0.5, 0.25, 1))
    for i in range(params.n):
        colour = Rgba(0.85, 0.2, 0.2, 1) if i == 0 else Rgba(0.2, 0.4, 0.85, 1)
        meshcat.SetObject(f"quad{i}/body", Box(0.13, 0.13, 0.02), colour)
        meshcat.SetObject(f"quad{i}/nose", Sphere(0.015), Rgba(1, 1, 1, 1))
        meshcat.SetTransform(f"quad{i}/nose", RigidTransform([0.07, 0, 0]))
        meshcat.SetObject(f"cable{i}", Cylinder(0.002, 1.0), Rgba(0.1, 0.1, 0.1, 1))


def pose_bodies(set_transform, set_property, p, st):
    """Pose every body of PlantState ``st`` through the two callables (path, value)."""
    set_transform("payload", RigidTransform(RotationMatrix(st.R0), st.x0))
    xq = dynamics.quad_positions(p, st)
    attach = st.x0 + p["rho"] @ st.R0.T
    for i in range(len(xq)):
        R_i = RotationMatrix(st.R[i]) if st.R is not None else RotationMatrix()
        set_transform(f"quad{i}", RigidTransform(R_i, xq[i]))
        X, length = _cable_pose(xq[i], attach[i])
        set_transform(f"cable{i}", X)
        set_property(f"cable{i}", "scale", [1.0, 1.0, length])


# Meshcat's default camera: 75 degrees of vertical field of view.
_FOV_RAD = np.radians(75.0)


def frame_camera(points):
    """(camera position, target), world m, that frames ``points`` (k x 3): the camera looks
    at the middle of their bounding box from the front-left and above, far enough back that
    the whole box fits in the view with a margin."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    target = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.3)
    direction = np.array([-1.0, -1.6, 0.9])
    distance = 1.3 * radius / np.tan(0.5 * _FOV_RAD)
    return target + distance * direction / np.linalg.norm(direction), target


def write_replay_html(path, params, layout, times, states, frame_rate=30.0, modes=None):
    """Write the replay to ``path``; ``states`` is (len(times), layout.size), ``modes`` the
    cable modes beside them (hybrid cables; None: all taut). The camera
    starts framed on the flight (frame_camera of every body's path); returns its
    (position, target), world m."""
    p = params.arrays()
    meshcat = Meshcat(MeshcatParams(host="localhost", port=None))
    try:
        add_geometry(meshcat, params)
        stride = max(1, len(times) // 200)
        bodies = []
        unpack = (lambda k: layout.unpack(states[k], None if modes is None else modes[k]))
        for k in range(0, len(states), stride):
            st = unpack(k)
            bodies += [st.x0[None], dynamics.quad_positions(p, st)]
        camera = frame_camera(np.vstack(bodies))
        meshcat.SetCameraPose(*camera)
        animation = MeshcatAnimation(frame_rate)
        frame_times = np.arange(times[0], times[-1] + 1e-9, 1.0 / frame_rate)
        for frame, t in enumerate(frame_times):
            k = min(int(np.searchsorted(times, t)), len(times) - 1)
            pose_bodies(lambda path, X: animation.SetTransform(frame, path, X),
                        lambda path, prop, v: animation.SetProperty(frame, path, prop, v),
                        p, unpack(k))
        meshcat.SetAnimation(animation)
        with open(path, "w") as f:
            f.write(meshcat.StaticHtml())
    finally:
        del meshcat
    return camera
