"""Camera faults: each augmentation does what it says, and the env applies them when asked."""
from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from omegaconf import OmegaConf

from armnet_rl.augment import EXTRA, PRESETS, CameraFaults, apply, band_field, draw_gains, light_field, motion_blur, neutral_gains
from armnet_rl.config import Config, validate
from armnet_rl.envs import PanelCenteringVectorEnv
from armnet_rl.errors import ConfigError
from armnet_rl.task import ACTIONS


def _frames(n=4, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, 3, 40, 40), dtype=np.uint8)


def test_no_faults_is_the_identity():
    f = _frames()
    assert apply(f, CameraFaults(), neutral_gains(4, 3), np.full(4, -1), np.random.default_rng(0)) is f


def test_motion_blur_runs_along_the_move_only():
    f = _frames(2).astype(np.float32)
    out = motion_blur(f, np.array([2, 0]), 2)  # left: horizontal blur; up: vertical blur
    # Each row (left move) or column (up move) equals a 5-px box filter with repeated edges.
    row = np.pad(f[0, 0, 5], 2, mode="edge")
    assert np.allclose(out[0, 0, 5], np.convolve(row, np.ones(5) / 5, mode="valid"), atol=1e-4)
    col = np.pad(f[1, 1, :, 7], 2, mode="edge")
    assert np.allclose(out[1, 1, :, 7], np.convolve(col, np.ones(5) / 5, mode="valid"), atol=1e-4)
    assert np.array_equal(motion_blur(f, np.array([-1, -1]), 2), f)  # no move, no blur


def test_gains_and_contrast_and_noise():
    rng = np.random.default_rng(0)
    flat = np.full((3, 3, 40, 40), 100, np.uint8)
    g = draw_gains(rng, 3, 3, CameraFaults(white_balance=0.2, exposure=0.3, contrast=0.5))
    assert g.shape == (3, 3 + EXTRA) and (np.abs(g[:, :3] - 1) <= 0.2 * 1.3 + 0.3 + 1e-9).all()
    out = apply(flat, CameraFaults(white_balance=0.2, exposure=0.3), g, np.full(3, -1), rng)
    assert np.allclose(out[:, :, 0, 0], np.rint(100 * g[:, :3]))  # a flat image only sees the gains
    assert (g[:, 4:] == 0).all()  # no uneven light asked: none drawn
    noisy = apply(flat, CameraFaults(noise=5.0), neutral_gains(3, 3), np.full(3, -1), rng)
    assert 3.5 < noisy.astype(float).std() < 6.5
    with pytest.raises(ValueError, match="white_balance must be < 1"):
        CameraFaults(white_balance=1.5)
    with pytest.raises(ValueError, match="noise must be a number >= 0"):
        CameraFaults(noise=-1.0)


def test_uneven_light_falls_off_across_the_frame_towards_its_direction():
    f = light_field(np.array([0.5, 0.3]), np.array([0.0, np.pi / 2]), 40, 40)
    assert f.shape == (2, 1, 40, 40)
    # Dark side right (angle 0): 1 at the left edge, 0.5 at the right, even down each column.
    assert np.allclose(f[0, 0, :, 0], 1.0) and np.allclose(f[0, 0, :, -1], 0.5) and np.allclose(f[0, 0, 0], f[0, 0, -1])
    assert (np.diff(f[0, 0, 0]) < 0).all()
    assert np.allclose(f[1, 0, 0], 1.0) and np.allclose(f[1, 0, -1], 0.7)  # dark side down (pi/2)
    # Through apply: a flat frame's brightness follows the field; the preset draws fall-offs up to 0.5.
    rng = np.random.default_rng(0)
    g = draw_gains(rng, 500, 3, PRESETS["light"])
    assert g.shape == (500, 3 + EXTRA) and 0 <= g[:, 4].min() < 0.05 and 0.45 < g[:, 4].max() <= 0.5
    flat = np.full((1, 3, 40, 40), 200, np.uint8)
    gains = neutral_gains(1, 3)
    gains[0, 4:6] = [0.5, np.pi]  # dark side left
    out = apply(flat, CameraFaults(light=0.5), gains, np.full(1, -1), rng)
    assert out[0, :, :, 0].max() == 100 and out[0, :, :, -1].min() == 200
    with pytest.raises(ConfigError, match="light must be < 1"):
        CameraFaults(light=1.0)


def test_the_light_preset_leaves_the_faults_presets_stream_alone():
    # The faults preset draws no light: the gains it drew before the light existed, number for number.
    a = draw_gains(np.random.default_rng(7), 4, 3, PRESETS["faults"])
    rng = np.random.default_rng(7)
    wb, ex, ct = rng.uniform(0.85, 1.15, (4, 3)), rng.uniform(0.75, 1.25, (4, 1)), rng.uniform(0.8, 1.2, (4, 1))
    assert np.array_equal(a[:, :4], np.concatenate([wb * ex, ct], axis=1)) and (a[:, 4:] == 0).all()


def test_a_shadow_band_is_fixed_on_the_panel_and_moves_through_the_frame_with_the_camera():
    # A vertical band (direction 0: its distance runs along x) at panel x = 500 px, 40 px wide,
    # 30% dark at its middle, in a 200 px view (half 100).
    band = np.array([[0.3, 0.0, 500.0, 40.0, 100.0]] * 2)
    f = band_field(band, np.array([[500.0, 300.0], [540.0, 300.0]]), 40, 40)
    assert f.shape == (2, 1, 40, 40) and np.allclose(f[0, 0, 0], f[0, 0, -1])  # even down each column
    # Centred at x = 500 the band's middle is the frame's middle, 0.7 there, nearly 1 at the edges.
    assert abs(f[0, 0, 0, 19:21].min() - 0.7) < 0.01 and f[0, 0, 0, 0] > 0.99 and f[0, 0, 0, -1] > 0.99
    # The camera 40 px right: the band lies 40 px (8 frame pixels of 5 px) left of the middle.
    assert np.allclose(f[1, 0, 0, 8:32], f[0, 0, 0, 16:40], atol=1e-6)
    # Through the env: the band's numbers are drawn per approach, placed near the start.
    rng = np.random.default_rng(0)
    starts = rng.uniform(0, 2000, (400, 2))
    g = draw_gains(rng, 400, 3, PRESETS["light_band"], centres_px=starts, half_view_px=100.0)
    depth, angle, offset, width, half = g[:, 6:11].T
    assert 0 <= depth.min() < 0.02 and 0.38 < depth.max() <= 0.4 and (half == 100.0).all()
    assert (np.abs(starts[:, 0] * np.cos(angle) + starts[:, 1] * np.sin(angle) - offset) <= 150.0).all()
    assert 10.0 <= width.min() < 15.0 and 95.0 < width.max() <= 100.0
    with pytest.raises(ValueError, match="needs centres_px and half_view_px"):
        draw_gains(rng, 2, 3, PRESETS["light_band"])
    with pytest.raises(ValueError, match="apply needs the frames' positions_px"):
        apply(_frames(2), PRESETS["light_band"], g[:2], np.full(2, -1), rng)


def test_the_band_leaves_the_light_presets_stream_alone():
    # light_band draws the light preset's numbers first, then the band's: light's runs are as before.
    a = draw_gains(np.random.default_rng(7), 4, 3, PRESETS["light"])
    b = draw_gains(np.random.default_rng(7), 4, 3, PRESETS["light_band"], centres_px=np.zeros((4, 2)), half_view_px=50.0)
    assert np.array_equal(a[:, :6], b[:, :6]) and (a[:, 6:] == 0).all() and (b[:, 6] > 0).all()


def test_an_env_with_the_band_sees_it_stay_on_the_panel(small_scene):
    # The band's gain at each pixel is the faulty frame over the clean one. After a move right
    # (4 px of the frame), it is the first frame's gain shifted left by 4 px: fixed on the panel.
    starts = np.array([[600.0, 500.0]] * 8)
    env = PanelCenteringVectorEnv(8, scene=small_scene, augment=CameraFaults(shadow=0.4))
    clean = PanelCenteringVectorEnv(8, scene=small_scene)
    o0, c0 = env.reset(seed=0, options={"start_px": starts})[0], clean.reset(seed=0, options={"start_px": starts})[0]
    right = np.full(8, ACTIONS.index("right"))
    o1, c1 = env.step(right)[0], clean.step(right)[0]
    r0, r1 = o0 / np.maximum(c0, 1.0), o1 / np.maximum(c1, 1.0)
    bright = (c0[..., 4:] > 60) & (c1[..., :-4] > 60)
    assert np.abs(r1[..., :-4] - r0[..., 4:])[bright].mean() < 0.01
    assert np.abs(r1[..., 4:] - r0[..., :-4])[(c0[..., :-4] > 60) & (c1[..., 4:] > 60)].mean() > 0.01  # not the other way
    assert (r0[c0 > 60] < 0.95).mean() > 0.05  # and there is a band to see


def test_env_with_faults_differs_from_clean_and_keeps_the_dynamics(small_scene):
    starts = np.array([[300.0, 300.0], [900.0, 700.0]])
    clean = PanelCenteringVectorEnv(2, scene=small_scene)
    faulty = PanelCenteringVectorEnv(2, scene=small_scene, augment="faults")
    oc, _ = clean.reset(seed=0, options={"start_px": starts})
    of, _ = faulty.reset(seed=0, options={"start_px": starts})
    assert oc.shape == of.shape and not np.array_equal(oc, of)
    a = np.array([1, 3])
    c, f = clean.step(a), faulty.step(a)
    assert np.array_equal(c[1], f[1]) and np.array_equal(c[4]["position_px"], f[4]["position_px"])
    assert faulty.task.moves.tolist() == [1, 3]
    with pytest.raises(ValueError, match="augment must be one of"):
        PanelCenteringVectorEnv(2, scene=small_scene, augment="rain")
    assert PRESETS["faults"].any and not PRESETS["none"].any


def test_a_share_of_faults_gives_that_share_of_episodes_the_faults_and_the_rest_a_perfect_camera(small_scene):
    n = 400
    starts = np.tile([[300.0, 300.0]], (n, 1))
    half = replace(PRESETS["faults"], share=0.5)
    clean = PanelCenteringVectorEnv(n, scene=small_scene)
    faulty = PanelCenteringVectorEnv(n, scene=small_scene, augment=half)
    oc, _ = clean.reset(seed=0, options={"start_px": starts})
    of, _ = faulty.reset(seed=0, options={"start_px": starts})
    chosen = faulty.task.faulty.copy()
    assert 0.4 < chosen.mean() < 0.6
    same = (oc == of).all(axis=(1, 2, 3))
    assert np.array_equal(same, ~chosen)  # a perfect frame exactly where the episode has no faults
    # The choice holds for the episode, step after step, and the jitter too is the faulty ones' alone.
    a = np.full(n, 3)
    c, f = clean.step(a), faulty.step(a)
    assert np.array_equal((c[0] == f[0]).all(axis=(1, 2, 3)), ~chosen)
    # share 1 is the preset itself: the same frames, bit for bit.
    one = PanelCenteringVectorEnv(2, scene=small_scene, augment=replace(PRESETS["faults"], share=1.0))
    full = PanelCenteringVectorEnv(2, scene=small_scene, augment="faults")
    assert np.array_equal(one.reset(seed=3, options={"start_px": starts[:2]})[0],
                          full.reset(seed=3, options={"start_px": starts[:2]})[0])
    for bad in (0, 1.5, True):
        with pytest.raises(ConfigError, match=f"camera fault share must be a number in \\(0, 1\\], got {bad!r}"):
            replace(PRESETS["faults"], share=bad)


@pytest.mark.parametrize("augment, share, match", [
    ("faults", 0.0, "env.augment_share=0.0 is not valid: expected a number in (0, 1]"),
    ("faults", 1.5, "env.augment_share=1.5 is not valid: expected a number in (0, 1]"),
    ("none", 0.5, "env.augment_share=0.5 needs camera faults, env.augment=faults, light or light_band"),
])
def test_a_bad_share_of_faults_is_refused_with_its_value(augment, share, match):
    cfg = OmegaConf.structured(Config)
    cfg.env.augment, cfg.env.augment_share = augment, share
    with pytest.raises(ConfigError, match=re.escape(match)):
        validate(cfg)
    cfg.env.augment = "faults"
    cfg.env.augment_share = 0.5
    validate(cfg)
