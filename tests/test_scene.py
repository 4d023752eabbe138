"""The panel scene: built-in panel and user photos."""
from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from armnet_rl import panel_drawing
from armnet_rl import scene as scene_module
from armnet_rl.errors import ConfigError
from armnet_rl.scene import DRAWING_DIGEST, PanelScene, builtin_panel, read_image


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


def test_a_changed_drawing_is_drawn_anew_not_read_from_the_cache(tmp_path, monkeypatch):
    # The cache's names hold the drawing code's digest: after a change to panel_drawing.py the
    # panel comes from the new drawing, not from the file the old one left.
    kw = dict(seed=3, width_px=680, height_px=540, px_per_cm=10.0, cache_dir=tmp_path, style="decoys")
    old = builtin_panel(**kw)
    assert DRAWING_DIGEST == hashlib.sha1(Path(panel_drawing.__file__).read_bytes()).hexdigest()[:10]
    assert [p.name.split("-")[1] for p in tmp_path.glob("panel-*.npy")] == [DRAWING_DIGEST]
    changed = np.zeros_like(old.image)
    monkeypatch.setattr(scene_module, "DRAWING_DIGEST", "0123456789")
    monkeypatch.setattr(scene_module, "draw_panel", lambda *a, **k: (changed, None))
    builtin_panel.cache_clear()
    new = builtin_panel(**kw)
    assert np.array_equal(new.image, changed) and len(list(tmp_path.glob("panel-*.npy"))) == 2
    builtin_panel.cache_clear()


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


def _look_alikes(scene, threshold: float) -> int:
    """How many places 5 cm or more from the target look like its dial (normalised correlation of
    the 8 x 8 cm patch around it, grey)."""
    return len(_look_alike_places(scene, threshold))


def _look_alike_places(scene, threshold: float) -> list[tuple[float, float]]:
    """The centres (cm from the target, x right and y down) of the places :func:`_look_alikes` counts."""
    g = cv2.cvtColor(scene.image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    x, y = (int(v) for v in scene.target_px)
    r = int(4 * scene.px_per_cm)
    match = cv2.matchTemplate(g, g[y - r:y + r, x - r:x + r], cv2.TM_CCOEFF_NORMED)
    yy, xx = np.mgrid[:match.shape[0], :match.shape[1]]
    far = 5 * scene.px_per_cm
    match[np.hypot(xx - (x - r), yy - (y - r)) < far] = -1
    found = []
    while match.max() > threshold:
        i, j = np.unravel_index(match.argmax(), match.shape)
        match[np.hypot(xx - j, yy - i) < far] = -1
        found.append(((j - (x - r)) / scene.px_per_cm, (i - (y - r)) / scene.px_per_cm))
    return found


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_the_hard_family_brings_look_alikes_low_contrast_and_a_target_near_the_edge(seed):
    kw = dict(seed=seed, width_px=1360, height_px=1080, px_per_cm=20.0, cache=False)
    plain, hard = builtin_panel(**kw), builtin_panel(**kw, style="hard")
    assert hard.name == f"builtin-hard-{seed}" and plain.name == f"builtin-{seed}"
    assert np.array_equal(hard.image, builtin_panel(**kw, style="hard").image)  # a seed is one panel
    # The target: 12-16 cm from the right edge (plain: within 3 cm of the centre), 11 cm from the top.
    w = hard.size_cm[0]
    assert 12 <= w - hard.target_px[0] / 20 <= 16 and abs(plain.target_px[0] / 20 - w / 2) <= 3
    assert hard.target_px[1] == plain.target_px[1] == 11 * 20
    # Three thermostats that look like the target; none on the plain panel.
    assert _look_alikes(hard, 0.6) == 3 and _look_alikes(plain, 0.5) == 0
    assert hard.image.std() < 0.7 * plain.image.std()  # halved contrast


# Seeds 6 and 19 put the target 14.8 and 14.9 cm from the left edge, where the fan grille was
# drawn over it until the grille gave way (it covered the thermostat of 20 of decoys-0..63, 3 wholly).
@pytest.mark.parametrize("seed", [3, 6, 9, 19])
def test_the_decoys_family_moves_the_target_along_the_top_and_adds_look_alikes(seed):
    kw = dict(seed=seed, width_px=1360, height_px=1080, px_per_cm=20.0, cache=False)
    plain, decoys = builtin_panel(**kw), builtin_panel(**kw, style="decoys")
    assert decoys.name == f"builtin-decoys-{seed}"
    # The target anywhere along the top, 14 cm or more from either edge; its height the plain one's.
    x, y = (int(v) for v in decoys.target_px)
    assert 14 <= x / 20 <= 68 - 14 and y == plain.target_px[1]
    assert {builtin_panel(**{**kw, "seed": k}, style="decoys").target_px[0] for k in range(4)} != {x}
    places = _look_alike_places(decoys, 0.6)
    assert len(places) == 3 and _look_alikes(plain, 0.5) == 0
    # One of them in the top zone, 18-30 cm beside the target; the other two below it, on the rows.
    assert sorted(abs(dy) < 0.5 and 18 <= abs(dx) <= 30 for dx, dy in places) == [False, False, True]
    assert decoys.image.std() > 0.9 * plain.image.std()  # the plain family's contrast
    # The target is the plain panel's thermostat, whole: nothing is drawn over it (a grille over
    # it correlated 0.004; the same box under other noise, 0.999).
    def box(scene):  # its 9 x 9 cm inside, grey
        px, py = (int(v) for v in scene.target_px)
        return cv2.cvtColor(scene.image, cv2.COLOR_RGB2GRAY)[py - 90:py + 90, px - 90:px + 90].astype(np.float32).ravel()
    assert np.corrcoef(box(decoys), box(plain))[0, 1] > 0.99


def test_the_wide_decoys_family_puts_the_target_as_near_either_edge_as_the_hard_family():
    """decoys_wide: the target 12 cm or more from either edge, where the decoys family keeps 14 cm;
    some of its panels use the margin on each side, and the hard family's places (12-16 cm from the
    right edge) lie inside its range, outside the decoys family's for part of them."""
    w, h, ppc = 6798, 5399, 100.0
    def cm_from_edges(style, seed):
        x = panel_drawing.target_of(w, h, ppc, seed, style)[0] / ppc
        return x, w / ppc - x
    wide = [cm_from_edges("decoys_wide", k) for k in range(300)]
    decoys = [cm_from_edges("decoys", k) for k in range(300)]
    hard = [cm_from_edges("hard", k)[1] for k in range(300)]
    assert min(min(l, r) for l, r in wide) >= 12.0 and min(min(l, r) for l, r in decoys) >= 14.0
    assert any(l < 14.0 for l, _ in wide) and any(r < 14.0 for _, r in wide)
    assert min(hard) >= 12.0 and any(r < 14.0 for r in hard)
    # Drawn: its three look-alikes and its own thermostat whole, as the decoys panel's.
    kw = dict(seed=5, width_px=1360, height_px=1080, px_per_cm=20.0, cache=False)
    panel, plain = builtin_panel(**kw, style="decoys_wide"), builtin_panel(**kw)
    assert panel.name == "builtin-decoys_wide-5" and len(_look_alike_places(panel, 0.6)) == 3
    px, py = (int(v) for v in panel.target_px)
    qx, qy = (int(v) for v in plain.target_px)
    grey = [cv2.cvtColor(s.image, cv2.COLOR_RGB2GRAY).astype(np.float32) for s in (panel, plain)]
    assert np.corrcoef(grey[0][py - 90:py + 90, px - 90:px + 90].ravel(),
                       grey[1][qy - 90:qy + 90, qx - 90:qx + 90].ravel())[0, 1] > 0.99


def test_an_unknown_panel_family_is_refused():
    with pytest.raises(ConfigError, match="style='shiny' is not a panel family: expected one of plain, hard, decoys"):
        builtin_panel(seed=0, width_px=680, height_px=540, px_per_cm=10.0, cache=False, style="shiny")


def test_a_hard_panel_can_leave_out_each_of_its_edits_and_keep_the_rest():
    """The ablation's panels (``armnet_rl.lab.ablate``): each edit left out changes what it drew
    and nothing else, and none left out is the hard panel itself."""
    kw = dict(seed=9, width_px=1360, height_px=1080, px_per_cm=20.0, cache=False, style="hard")
    hard = builtin_panel(**kw)
    assert np.array_equal(builtin_panel(**kw, without=()).image, hard.image)
    no_look = builtin_panel(**kw, without=("look_alikes",))
    assert _look_alikes(hard, 0.6) == 3 and _look_alikes(no_look, 0.6) == 0
    assert (np.abs(no_look.image.astype(int) - hard.image).max(axis=2) > 0).mean() < 0.15  # only where they were
    assert builtin_panel(**kw, without=("contrast",)).image.std() > 1.5 * hard.image.std()
    no_glare = builtin_panel(**kw, without=("glare",))
    assert (no_glare.image != hard.image).any(axis=2).mean() < 0.1 and no_glare.image.mean() < hard.image.mean()
    named = builtin_panel(**kw, without=("band", "glare"))
    assert named.name == "builtin-hard-9-without-band-glare" and named.target_px == hard.target_px
    with pytest.raises(ConfigError, match=r"without=\['shadow'\] is not a set of the hard family's edits: expected a "
                                          "subset of look_alikes, contrast, falloff, band, glare"):
        builtin_panel(**kw, without=("shadow",))
    with pytest.raises(ConfigError, match="not a set of the plain family's edits: expected a subset of nothing"):
        builtin_panel(**{**kw, "style": "plain"}, without=("band",))
    with pytest.raises(ConfigError, match="not a set of the decoys family's edits: expected a subset of look_alikes"):
        builtin_panel(**{**kw, "style": "decoys"}, without=("band",))
    # The decoys family's look-alikes go, and nothing else.
    decoys = builtin_panel(**{**kw, "style": "decoys"})
    bare = builtin_panel(**{**kw, "style": "decoys"}, without=("look_alikes",))
    assert _look_alikes(decoys, 0.6) == 3 and _look_alikes(bare, 0.6) == 0 and bare.target_px == decoys.target_px
    assert 0 < (np.abs(bare.image.astype(int) - decoys.image).max(axis=2) > 0).mean() < 0.15
