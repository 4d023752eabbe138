"""Shared fixtures: scenes are built once per test session."""
from __future__ import annotations

import cv2
import pytest
import yaml

from armnet_rl.scene import builtin_panel


@pytest.fixture(scope="session")
def full_scene():
    """The default built-in panel, 6798 x 5399 px at 100 px/cm (cached on disk after the first run)."""
    return builtin_panel()


@pytest.fixture(scope="session")
def small_scene():
    """The same panel drawn at 20 px/cm (1360 x 1080 px): cheap, for tests of the rules."""
    return builtin_panel(width_px=1360, height_px=1080, px_per_cm=20.0, pad_px=400)


@pytest.fixture(scope="session")
def photo(tmp_path_factory):
    """The built-in panel at 1/5 scale written as a photo + annotation (also tests that path)."""
    d = tmp_path_factory.mktemp("photo")
    scene = builtin_panel(width_px=1360, height_px=1080, px_per_cm=20.0, pad_px=400)
    cv2.imwrite(str(d / "panel.png"), cv2.cvtColor(scene.image, cv2.COLOR_RGB2BGR))
    (d / "panel.yaml").write_text(yaml.safe_dump(
        {"target_px": list(scene.target_px), "px_per_cm": 20.0, "pad_px": 400}))
    return [f"env.scene.image={d / 'panel.png'}", f"env.scene.annotation={d / 'panel.yaml'}"]
