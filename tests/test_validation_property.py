"""Property-based: random annotation files and config values never give anything but the documented errors."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from armnet_rl.config import Config, ConfigError, validate
from armnet_rl.scene import PanelScene

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                    st.text(max_size=8))
values = st.recursive(scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=6), c, max_size=3),
                      max_leaves=6)
annotations = st.one_of(
    st.dictionaries(st.sampled_from(["target_px", "px_per_cm", "pad_px", "pad_color", "name", "other"]), values,
                    max_size=5),
    values,
)


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    path = tmp_path_factory.mktemp("img") / "p.png"
    cv2.imwrite(str(path), np.zeros((60, 80, 3), np.uint8))
    return path


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=annotations)
def test_random_annotations_load_or_raise_value_error(image, tmp_path_factory, data):
    ann = tmp_path_factory.mktemp("ann") / "a.yaml"
    ann.write_text(yaml.safe_dump(data))
    try:
        scene = PanelScene.from_file(image, ann)
    except ValueError as exc:
        assert "\n" not in str(exc) and str(exc)
    else:
        x, y = scene.target_px
        assert 0 <= x < 80 and 0 <= y < 60 and scene.px_per_cm > 0


FIELDS = ["env.num_envs", "env.obs_size", "seq.frames", "seq.max_len", "collector.frames_per_batch",
          "buffer.capacity", "buffer.batch_size", "loss.target_update_period", "optim.frames_per_update",
          "train.frames", "optim.lr", "loss.gamma", "model.threshold", "exploration.eps_end",
          "env.step_cm", "eval.starts", "eval.ema_decay", "env.scenario", "model.kind", "seq.mode", "logger", "device"]


@settings(max_examples=300, deadline=None)
@given(field=st.sampled_from(FIELDS), value=st.one_of(st.integers(-10**9, 10**9), st.floats(allow_nan=True),
                                                         st.text(max_size=8), st.booleans(), st.none()))
def test_random_config_values_are_accepted_or_named_in_the_error(field, value):
    cfg = OmegaConf.structured(Config)
    try:
        OmegaConf.update(cfg, field, value)
    except Exception as exc:  # the schema's own type check (what Hydra reports at start-up)
        from omegaconf.errors import OmegaConfBaseException

        assert isinstance(exc, OmegaConfBaseException)
        return
    try:
        validate(cfg)
    except ConfigError as exc:
        assert field in str(exc) or "frames_per_batch" in str(exc)
