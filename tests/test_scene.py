"""The panel scene: built-in panel and user photos."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from armnet_rl.scene import PanelScene, builtin_panel, read_image


def test_builtin_panel_has_paper_size_and_target_at_top_centre(full_scene):
    assert full_scene.image.shape == (5399, 6798, 3)
    assert full_scene.px_per_cm == 100.0
    x, y = full_scene.target_px
    assert abs(x - 6798 / 2) < 400 and y < 5399 / 4
    assert full_scene.padded.shape == (5399 + 4000, 6798 + 4000, 3)


def test_same_seed_same_scene_other_seed_other_scene(tmp_path):
    a = builtin_panel(seed=3, width_px=680, height_px=540, px_per_cm=10.0, cache=False)
    b = builtin_panel(seed=3, width_px=680, height_px=540, px_per_cm=10.0, cache_dir=tmp_path)
    c = builtin_panel(seed=4, width_px=680, height_px=540, px_per_cm=10.0, cache=False)
    assert np.array_equal(a.image, b.image) and a.target_px == b.target_px
    assert not np.array_equal(a.image, c.image)
    # The cache file now exists and a second load returns the same pixels.
    assert len(list(tmp_path.glob("panel-*.npy"))) == 1
    builtin_panel.cache_clear()
    d = builtin_panel(seed=3, width_px=680, height_px=540, px_per_cm=10.0, cache_dir=tmp_path)
    assert np.array_equal(a.image, d.image)


def test_panel_is_textured_at_every_scale_the_policy_sees(full_scene):
    # Far view: 1 px of the observation is 100 px of the scene; close: 50 px. No big flat
    # areas: most 40 x 40 px observations have strong contrast.
    for block in (100, 50):
        small = cv2.resize(full_scene.image, None, fx=1 / block, fy=1 / block, interpolation=cv2.INTER_AREA)
        win = 40
        stds = [small[y:y + win, x:x + win].std() for y in range(0, small.shape[0] - win + 1, 10)
                for x in range(0, small.shape[1] - win + 1, 10)]
        assert min(stds) > 15, block
    # At full resolution the surface carries texture too (no exactly flat 50 x 50 px patch).
    patch = full_scene.image[2000:2050, 3000:3050].astype(float)
    assert patch.std() > 1.0


def _write_annotation(path, text):
    path.write_text(text)
    return path


def test_from_file_reads_photo_and_annotation(tmp_path):
    rgb = np.zeros((300, 400, 3), np.uint8)
    rgb[:, :, 0] = 200  # red in RGB
    cv2.imwrite(str(tmp_path / "p.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    ann = _write_annotation(tmp_path / "p.yaml", "target_px: [120, 80]\npx_per_cm: 10\npad_px: 250\n")
    scene = PanelScene.from_file(tmp_path / "p.png", ann)
    assert scene.image.shape == (300, 400, 3) and scene.image[0, 0, 0] == 200 and scene.image[0, 0, 2] == 0
    assert scene.target_px == (120.0, 80.0) and scene.px_per_cm == 10.0 and scene.pad_px == 250


def test_from_file_honours_exif_orientation(tmp_path):
    from PIL import Image

    img = Image.new("RGB", (400, 300), (10, 200, 10))
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise on display
    img.save(tmp_path / "rot.jpg", exif=exif.tobytes())
    ann = _write_annotation(tmp_path / "a.yaml", "target_px: [100, 350]\npx_per_cm: 10\n")
    scene = PanelScene.from_file(tmp_path / "rot.jpg", ann)
    assert scene.image.shape[:2] == (400, 300)


@pytest.mark.parametrize(
    "text, match",
    [
        ("px_per_cm: 10\n", "missing 'target_px'"),
        ("target_px: [1, 2]\n", "missing 'px_per_cm'"),
        ("target_px: [1, 2]\npx_per_cm: 0\n", "px_per_cm must be a number > 0"),
        ("target_px: [1, 2]\npx_per_cm: -3\n", "px_per_cm must be a number > 0"),
        ("target_px: [1, 2]\npx_per_cm: ten\n", "px_per_cm must be a number > 0"),
        ("target_px: [1]\npx_per_cm: 10\n", "target_px must be"),
        ("target_px: [500, 2]\npx_per_cm: 10\n", "outside the image"),
        ("target_px: [5, -1]\npx_per_cm: 10\n", "outside the image"),
        ("target_px: [1, 2]\npx_per_cm: 10\ncolour: red\n", "unknown keys"),
        ("- just\n- a list\n", "must be a mapping"),
        ("target_px: [1, 2\n", "not valid YAML"),
    ],
)
def test_bad_annotation_is_a_one_line_value_error(tmp_path, text, match):
    cv2.imwrite(str(tmp_path / "p.png"), np.zeros((100, 200, 3), np.uint8))
    with pytest.raises(ValueError, match=match) as err:
        PanelScene.from_file(tmp_path / "p.png", _write_annotation(tmp_path / "a.yaml", text))
    assert "\n" not in str(err.value)


def test_missing_files_raise_file_not_found(tmp_path):
    cv2.imwrite(str(tmp_path / "p.png"), np.zeros((100, 200, 3), np.uint8))
    ann = _write_annotation(tmp_path / "a.yaml", "target_px: [1, 2]\npx_per_cm: 10\n")
    with pytest.raises(FileNotFoundError, match="nothere.png"):
        PanelScene.from_file(tmp_path / "nothere.png", ann)
    with pytest.raises(FileNotFoundError, match="nothere.yaml"):
        PanelScene.from_file(tmp_path / "p.png", tmp_path / "nothere.yaml")


def test_corrupt_images_are_refused(tmp_path):
    (tmp_path / "text.png").write_text("this is not a picture")
    with pytest.raises(ValueError, match="could not be decoded"):
        read_image(tmp_path / "text.png")
    ok, jpg = cv2.imencode(".jpg", np.full((200, 200, 3), 128, np.uint8))
    (tmp_path / "cut.jpg").write_bytes(jpg.tobytes()[: len(jpg) // 2])
    with pytest.raises(ValueError, match="truncated"):
        read_image(tmp_path / "cut.jpg")
    ok, png = cv2.imencode(".png", np.random.default_rng(0).integers(0, 255, (200, 200, 3), dtype=np.uint8))
    (tmp_path / "cut.png").write_bytes(png.tobytes()[: len(png) // 2])
    with pytest.raises(ValueError, match="could not be decoded"):
        read_image(tmp_path / "cut.png")


def test_scene_rejects_bad_fields():
    img = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(ValueError, match="uint8 RGB"):
        PanelScene(np.zeros((10, 10)), 1.0, (1, 1))
    with pytest.raises(ValueError, match="pad_px"):
        PanelScene(img, 1.0, (1, 1), pad_px=-1)
    with pytest.raises(ValueError, match="pad_color"):
        PanelScene(img, 1.0, (1, 1), pad_color=(0, 0, 300))


def test_packaged_photo_scene_loads_by_pkg_path():
    """The second scene: a photo that matplotlib ships, named by pkg:// paths on any machine."""
    scene = PanelScene.from_file("pkg://matplotlib/mpl-data/sample_data/grace_hopper.jpg",
                                 "pkg://armnet_rl/scenes/grace_hopper.yaml")
    assert scene.size_px == (512, 600) and scene.size_cm == (64.0, 75.0) and scene.name == "grace_hopper"
    assert scene.target_px == (388.0, 512.0)
    with pytest.raises(FileNotFoundError, match="no installed package 'not_a_package'"):
        PanelScene.from_file("pkg://not_a_package/x.jpg", "pkg://armnet_rl/scenes/grace_hopper.yaml")
