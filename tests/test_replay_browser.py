"""The 3-D replay in a real browser: headless Chromium opens replay.html with no network,
draws the payload and the quads where they are, and plays the flight.

The replay is Drake Meshcat's static HTML (``Meshcat.StaticHtml()``): three.js and the
scene are inlined, and the scene and its animation load from a data: URL in the file
itself, so the page needs nothing but a browser with WebGL (Chromium renders it in
software with --disable-gpu). Chromium's virtual time (--virtual-time-budget) makes the
page's clock, and so the animation, run a set time before each screenshot.
"""

import os
import shutil
import signal
import subprocess

import numpy as np
import pytest
from matplotlib.image import imread

from qpdrake import PayloadQuadsPlant, paper_rod_system
from qpdrake.model import dynamics
from qpdrake.sim.replay import write_replay_html

CHROMIUM = next(filter(None, map(shutil.which, ("chromium", "chromium-browser"))), None)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="Chromium (headless browser) not found on PATH: the replay's browser test needs "
           "it; install Debian's chromium ('apt-get install chromium', or run "
           "./scripts/bootstrap.sh as root)")

W, H = 800, 600
# Drake 1.58's meshcat.html gives the default camera a 75 degree vertical field of view;
# the replay places the camera itself (write_replay_html returns where) to frame the flight.
FOV_DEG = 75.0

# The flight shown: the paper's rod at hover, held at A for 1 s, carried to B in 1 s, held
# there for 0.5 s. The screenshots are taken at 0.5 s (at A) and 4 s (at B, the
# animation plays once and stays on its last frame); the holds leave room for the page's
# load time. A and B are away from the origin, so a view of the origin would miss them.
A = np.array([-0.35, -1.2, 0.2])
B = np.array([0.35, -1.2, 0.5])
T_EARLY_MS, T_LATE_MS = 500, 4000


def project(points, camera, target):
    """Pixel (column, row) of world points in a W x H screenshot from a pinhole camera at
    ``camera`` looking at ``target`` with z up (how three.js draws Meshcat's view)."""
    forward = (target - camera) / np.linalg.norm(target - camera)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = np.atleast_2d(points) - camera
    depth = d @ forward
    focal = 0.5 * H / np.tan(np.radians(FOV_DEG / 2))
    return np.stack([0.5 * W + focal * (d @ right) / depth,
                     0.5 * H - focal * (d @ up) / depth], axis=-1)


def screenshot(html, png, budget_ms, workdir):
    """Open ``html`` in headless Chromium, let ``budget_ms`` of virtual time pass, save a
    W x H screenshot to ``png`` and return it as a float RGB array (rows, columns, 3)."""
    profile = workdir / f"profile-{png.stem}"
    profile.mkdir()
    # --disable-gpu: WebGL in software (SwiftShader), which Chromium now wants asked for
    # by name (--enable-unsafe-swiftshader; the page is our own file).
    args = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
            "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={profile}", f"--screenshot={png}", f"--window-size={W},{H}",
            f"--virtual-time-budget={budget_ms}", html.resolve().as_uri()]
    # A session of its own, so the browser and every helper process it starts go together.
    proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"Chromium took over 120 s on {html}:\n{out.decode(errors='replace')[-2000:]}")
    finally:
        try:                                        # helpers left behind, if any
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        shutil.rmtree(profile, ignore_errors=True)
    log = out.decode(errors="replace")[-2000:]
    assert proc.returncode == 0 and png.exists(), f"Chromium failed ({proc.returncode}):\n{log}"
    image = imread(png)[..., :3]
    assert image.shape == (H, W, 3), f"{png}: {image.shape}"
    return image


def colour_masks(image):
    """Pixels of the payload's brown, the leader's red and the follower's blue (the
    background, the grid and the cables are greys)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    payload = (r - b > 0.2) & (g - b > 0.08) & (r - g > 0.05)
    red = (r - g > 0.25) & (r - b > 0.25) & (np.abs(g - b) < 0.12)
    blue = (b - r > 0.25) & (b - g > 0.1)
    return payload, red, blue


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    """The replay of the flight A -> B and its bodies' pixel positions at A and at B."""
    folder = tmp_path_factory.mktemp("replay")
    params = paper_rod_system()
    plant = PayloadQuadsPlant(params)
    layout = plant.layout
    times = np.arange(0.0, 2.5 + 1e-9, 0.01)
    s = np.clip(times - 1.0, 0.0, 1.0)
    s = s * s * (3 - 2 * s)                          # smooth start and stop
    states = np.array([layout.pack(plant.HoverState(x0=A + si * (B - A))) for si in s])
    html = folder / "replay.html"
    camera, target = write_replay_html(str(html), params, layout, times, states)
    p = params.arrays()
    where = {}
    for name, x0 in (("A", A), ("B", B)):
        st = plant.HoverState(x0=x0)
        attach = x0 + p["rho"] @ st.R0.T
        where[name] = dict(payload=project(attach, camera, target),
                           quads=project(dynamics.quad_positions(p, st), camera, target))
    return html, folder, where


@pytest.fixture(scope="module")
def shots(replay):
    html, folder, _ = replay
    return {t: (screenshot(html, folder / f"at_{t}ms.png", t, folder), folder / f"at_{t}ms.png")
            for t in (T_EARLY_MS, T_LATE_MS)}


def count_near(mask, ends, half_height=4, samples=40):
    """How many of ``samples`` points along the segment between the two pixel ``ends``
    have a pixel of ``mask`` within ``half_height`` rows (and one column)."""
    hits = 0
    for u in np.linspace(0.1, 0.9, samples):
        c, r = np.round(ends[0] + u * (ends[1] - ends[0])).astype(int)
        hits += bool(mask[r - half_height:r + half_height + 1, c - 1:c + 2].any())
    return hits


def near(mask, pixel, radius=6):
    c, r = np.round(pixel).astype(int)
    return int(mask[r - radius:r + radius + 1, c - radius:c + radius + 1].sum())


def test_replay_draws_the_payload_and_quads_where_they_are(replay, shots):
    _, _, where = replay
    image, png = shots[T_EARLY_MS]
    payload, red, blue = colour_masks(image)
    at = where["A"]
    hits = count_near(payload, at["payload"])
    assert hits >= 30, (f"{png}: the payload's brown is found along only {hits}/40 points of "
                        f"the rod at {at['payload'].round()}")
    assert near(red, at["quads"][0]) >= 5, f"{png}: no leader (red) at {at['quads'][0].round()}"
    assert near(blue, at["quads"][1]) >= 5, f"{png}: no follower (blue) at {at['quads'][1].round()}"
    # Nothing is at B yet.
    assert count_near(payload, where["B"]["payload"]) <= 2, f"{png}: payload already at B"


def test_replay_animation_carries_the_bodies(replay, shots):
    _, _, where = replay
    early, early_png = shots[T_EARLY_MS]
    late, late_png = shots[T_LATE_MS]
    payload, red, blue = colour_masks(late)
    hits = count_near(payload, where["B"]["payload"])
    assert hits >= 30, (f"{late_png}: the payload did not arrive at B "
                        f"({where['B']['payload'].round()}): {hits}/40")
    assert count_near(payload, where["A"]["payload"]) <= 2, f"{late_png}: payload still at A"
    assert near(red, where["B"]["quads"][0]) >= 5 and near(blue, where["B"]["quads"][1]) >= 5, \
        f"{late_png}: the quads did not arrive at B"
    # The two screenshots differ where the bodies moved and nowhere far from them.
    corners = np.concatenate([where[k][b] for k in "AB" for b in ("payload", "quads")])
    # The margin covers the quads' own size around their centres at this framed distance.
    (c0, r0), (c1, r1) = corners.min(axis=0) - 40, corners.max(axis=0) + 40
    changed = np.abs(late - early).max(axis=2) > 0.1
    inside = changed[int(r0):int(r1), int(c0):int(c1)].sum()
    outside = changed.sum() - inside
    assert inside > 300, f"{early_png} vs {late_png}: only {inside} pixels changed"
    assert outside < 0.05 * inside, (f"{early_png} vs {late_png}: {outside} pixels changed "
                                     f"away from the bodies ({inside} near them)")


def test_replay_opens_framed_on_the_flight(shots):
    """The camera is aimed at the flight, close enough to see it: the payload's pixels sit
    near the middle of the view (its path's midpoint within 15 % of the centre) and the
    rod is large (over a tenth of the width), not small in a corner of the floor grid."""
    found = []
    for t in (T_EARLY_MS, T_LATE_MS):
        image, png = shots[t]
        payload, _, _ = colour_masks(image)
        rows, cols = np.nonzero(payload)
        assert len(cols) > 50, f"{png}: hardly any payload pixels ({len(cols)})"
        found.append((cols.mean(), rows.mean(), cols.max() - cols.min(), png))
    middle = np.mean([(c, r) for c, r, _, _ in found], axis=0)
    assert abs(middle[0] - W / 2) < 0.15 * W and abs(middle[1] - H / 2) < 0.15 * H, \
        f"the payload's path is centred at pixel {middle.round()}, not near ({W / 2}, {H / 2})"
    for _, _, width, png in found:
        assert width > 0.1 * W, f"{png}: the rod spans only {width} pixels"
