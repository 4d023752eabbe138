"""Shared fixtures: scenes are built once per test session."""
from __future__ import annotations

import json
import os
from pathlib import Path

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


# ---------------------------------------------------------------- golden runs
# A run with a fixed seed must give the same eval.json before and after a refactor. These files
# hold such runs' results, written on a 2-core AMD EPYC (torch 2.14.1, CPU). Rewrite them only when a
# change is meant to alter what a run computes: ARMNET_RL_WRITE_GOLDEN=1 pytest tests/test_training.py
GOLDEN = Path(__file__).parent / "golden"
# Wall-clock times and the per-run photo path differ between two runs of the same seed.
_NOT_COMPARED = {"train_time_s", "eval_time_s", "scene"}


def assert_matches_golden(name: str, result: dict) -> None:
    """``result`` (an eval.json) equals ``tests/golden/<name>.json``, floats to 9 significant digits."""
    got = {k: v for k, v in json.loads(json.dumps(result)).items() if k not in _NOT_COMPARED}
    path = GOLDEN / f"{name}.json"
    if os.environ.get("ARMNET_RL_WRITE_GOLDEN") == "1":
        path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    want = json.loads(path.read_text())
    if _flat(got) != _flat(want):
        _diff(got, want)


def _flat(d, prefix=""):
    """The nested dict as sorted (key path, value) pairs, floats as text to 9 significant digits."""
    out = []
    for k, v in sorted(d.items()) if isinstance(d, dict) else enumerate(d):
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, (dict, list)):
            out += _flat(v, key)
        else:
            out.append((key, f"{v:.9g}" if isinstance(v, float) else v))  # as text: nan equals nan
    return out


def _diff(got, want):
    g, w = dict(_flat(got)), dict(_flat(want))
    bad = [f"{k}: {g.get(k, '<missing>')!r} != golden {w.get(k, '<missing>')!r}"
           for k in sorted(set(g) | set(w)) if g.get(k, object()) != w.get(k, object())]
    raise AssertionError("the run differs from its golden eval.json:\n  " + "\n  ".join(bad[:20]))
