"""The fast camera path against its reference meaning: slice + INTER_AREA."""
from __future__ import annotations

import numpy as np
import pytest

from armnet_rl.camera import Camera


def _edge_and_random_positions(scene, n=60, seed=0):
    w, h = scene.size_px
    rng = np.random.default_rng(seed)
    edges = np.array([[0, 0], [w - 1, h - 1], [0, h - 1], [w - 1, 0], [w / 2, 0], [0, h / 2],
                      [3, 7], [w - 4, h - 9],
                      [-150, -80], [w + 200, h + 300]])  # just off the panel: clamped views
    return np.concatenate([edges, rng.uniform((0, 0), (w, h), (n, 2))])


@pytest.mark.parametrize("view_cm", [40.0, 20.0])
@pytest.mark.parametrize("grey", [False, True])
def test_fast_observation_matches_reference(full_scene, view_cm, grey):
    cam = Camera(full_scene, view_cm, out_size=40, grey=grey)
    centers = _edge_and_random_positions(full_scene)
    batch = cam.observe(centers)
    assert batch.shape == (len(centers), 1 if grey else 3, 40, 40) and batch.dtype == np.uint8
    worst = 0
    for i, c in enumerate(centers):
        ref = cam.reference(c).astype(int)
        worst = max(worst, np.abs(ref - batch[i]).max(), np.abs(ref - cam.observe(c[None])[0]).max())
    # The README promises the two to agree to the bit on the built-in panel (and within one grey level in general).
    assert worst == 0, f"max abs error {worst}/255"


def test_views_differ_across_the_panel(small_scene):
    cam = Camera(small_scene, 40.0)
    a, b = cam.observe(np.array([[200.0, 200.0], [1100.0, 800.0]]))
    assert np.abs(a.astype(int) - b).mean() > 10


def test_view_larger_than_padded_scene_is_refused(small_scene):
    with pytest.raises(ValueError, match="does not fit the padded scene"):
        Camera(small_scene, 45.0)  # 900 px needs 450 px of padding, the scene has 400
    with pytest.raises(ValueError, match="view_cm must be a number > 0"):
        Camera(small_scene, 0.0)
    with pytest.raises(ValueError, match="out_size"):
        Camera(small_scene, 20.0, out_size=0)


@pytest.mark.parametrize("view_cm", [40.0, 27.0])
def test_fast_observation_is_within_one_grey_level_on_a_photo(view_cm):
    """Beyond the built-in panel: the shipped photo scene (8 px/cm), at a view that is a whole
    number of px per output px (40 cm) and at one that is not (27 cm)."""
    from armnet_rl.scene import PanelScene

    scene = PanelScene.from_file("pkg://matplotlib/mpl-data/sample_data/grace_hopper.jpg",
                                 "pkg://armnet_rl/scenes/grace_hopper.yaml")
    cam = Camera(scene, view_cm, out_size=40)
    centers = _edge_and_random_positions(scene, n=40)
    batch = cam.observe(centers)
    worst = max(np.abs(cam.reference(c).astype(int) - batch[i]).max() for i, c in enumerate(centers))
    assert worst <= 1, f"max abs error {worst}/255"
