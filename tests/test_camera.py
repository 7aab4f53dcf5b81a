"""The tip view looks like endoscopy: a dark lumen centre and bright near walls from the
light at the tip; 480x480 frames and a 224x224 policy input."""

import numpy as np
import pytest

from twin.policy_frame import policy_frame
from twin.config import CameraConfig, TwinConfig
from twin.sim import Twin


@pytest.fixture(scope="module")
def lung_twin():
    tw = Twin("lung")
    yield tw
    tw.close()


def _centre_and_ring(rgb):
    g = rgb.astype(np.float64).mean(-1)
    h, w = g.shape
    yy, xx = np.mgrid[:h, :w]
    r = np.hypot(yy - h / 2, xx - w / 2)
    return g[r < 0.08 * w].mean(), g[(r > 0.3 * w) & (r < 0.45 * w)].mean()


def test_looking_down_the_trachea_the_centre_is_dark_and_the_walls_bright(lung_twin):
    obs = lung_twin.reset(seed=0, options={"depth_mm": 0.0, "bend_deg": (0.0, 0.0)})
    assert obs.rgb.shape == (480, 480, 3) and obs.rgb.dtype == np.uint8
    centre, ring = _centre_and_ring(obs.rgb)
    assert centre < 0.5 * ring
    assert ring > 60


def test_light_falls_off_with_distance_and_incidence(lung_twin):
    """The tip light on a flat grey wall facing the lens: the wall gets darker as it
    moves away (1/r^2), and a wall tilted away from the light is darker than one facing
    it at the same distance (cos theta)."""
    cam = lung_twin.camera
    h, w = cam.cfg.height_px, cam.cfg.width_px
    albedo = np.full((h, w, 3), 200, np.uint8)
    miss = np.zeros((h, w), bool)
    centre = []
    for d in (0.01, 0.02, 0.04, 0.08):
        rgb = cam.shade(albedo, np.full((h, w), d, np.float32), miss)
        centre.append(float(rgb[h // 2 - 5:h // 2 + 5, w // 2 - 5:w // 2 + 5].mean()))
    assert all(b < a for a, b in zip(centre, centre[1:]))
    # a plane through the same centre point, tilted 60 degrees about the vertical axis
    u = (np.arange(w, dtype=np.float32) + 0.5 - w / 2) / cam.focal_px
    z_tilt = 0.02 / (1.0 - np.tan(np.radians(60.0)) * u)
    z_tilt = np.where(z_tilt > 0, z_tilt, 1.0).astype(np.float32)
    tilted = cam.shade(albedo, np.broadcast_to(z_tilt, (h, w)).copy(), miss)
    assert float(tilted[h // 2 - 5:h // 2 + 5, w // 2 - 5:w // 2 + 5].mean()) < centre[1] - 10


def test_policy_input_is_a_resize_of_the_frame(lung_twin):
    obs = lung_twin.reset(seed=1)
    small = policy_frame(obs.rgb, CameraConfig.policy_size_px)
    assert small.shape == (224, 224, 3)
    assert abs(float(small.mean()) - float(obs.rgb.mean())) < 2.0


def test_lens_distortion_is_optional_and_changes_the_frame():
    cfg = TwinConfig(camera=CameraConfig(distortion_k1=-0.25))
    with Twin("lung", cfg) as a, Twin("lung") as b:
        fa = a.reset(seed=0).rgb
        fb = b.reset(seed=0).rgb
    assert fa.shape == fb.shape == (480, 480, 3)
    assert not np.array_equal(fa, fb)


def test_tinyrenderer_fallback_gives_the_same_frame():
    """Without EGL the frame comes from TinyRenderer, lit the same way."""
    with Twin("lung") as a, Twin("lung", use_egl=False) as b:
        assert a.camera.renderer_name == "egl" and b.camera.renderer_name == "tiny"
        fa = a.reset(seed=0).rgb.astype(np.float64)
        fb = b.reset(seed=0).rgb.astype(np.float64)
    assert np.abs(fa - fb).mean() < 8.0


def test_a_smaller_render_gives_nearly_the_same_policy_frame(colon_twin):
    """The closed-loop evaluation renders at 128 px: the 64 px policy frame resized from it
    differs from the one resized from 480 px by about half a grey level (the depth
    smoothing is given at 480 px and scales with the width)."""
    from dataclasses import replace

    from twin.demonstrator import Demonstrator
    from twin.mode import Mode

    obs = colon_twin.reset(seed=4)
    d = Demonstrator.for_twin(colon_twin)
    for _ in range(60):
        obs = colon_twin.step(d.act(obs, Mode.ADVANCE), render=False)
    state = colon_twin.get_state()
    ref = policy_frame(colon_twin.set_state(state).rgb, 64).astype(float)
    base = TwinConfig()
    with Twin("colon", replace(base, camera=replace(base.camera, width_px=128, height_px=128))) as small:
        frame = small.set_state(state).rgb
    assert frame.shape == (128, 128, 3)
    diff = np.abs(policy_frame(frame, 64).astype(float) - ref)
    assert diff.mean() < 1.5 and np.percentile(diff, 99) < 12
