"""Shared fixtures: scenes are built once per test session."""
from __future__ import annotations

import pytest

from armnet_rl.scene import builtin_panel


@pytest.fixture(scope="session")
def full_scene():
    """The default built-in panel, 6798 x 5399 px at 100 px/cm (cached on disk after the first run)."""
    return builtin_panel()


@pytest.fixture(scope="session")
def small_scene():
    """The same panel drawn at 20 px/cm (1360 x 1080 px): cheap, for tests of the rules."""
    return builtin_panel(width_px=1360, height_px=1080, px_per_cm=20.0, pad_px=400)
