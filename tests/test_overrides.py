"""The tools take train.py's overrides and apply them to a run's saved config, not to the defaults."""
from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from armnet_rl.config import Config
from armnet_rl.errors import ConfigError
from armnet_rl.overrides import apply_overrides, groups, split_args


def saved_run():
    """A run's config as a checkpoint holds it: a photo run in the close view, fixed mode."""
    cfg = OmegaConf.merge(OmegaConf.structured(Config), {
        "env": {"scenario": "close", "scene": {"image": "panel.png", "annotation": "panel.yaml"}},
        "seq": {"mode": "fixed"}, "eval": {"starts": 100}, "model": {"threshold": 0.25}})
    return cfg


def test_a_group_sets_the_keys_of_its_file_and_keeps_the_rest_of_the_run():
    cfg = apply_overrides(saved_run(), ["env=varying", "seq=robot", "eval.starts=7", "eval.views_cm=[20,30]"])
    # conf/env/varying.yaml sets the scenario and the scene's px/cm; the run's photo stays.
    assert cfg.env.scenario == "varying" and cfg.env.scene.px_per_cm == 40
    assert cfg.env.scene.image == "panel.png" and cfg.env.scene.annotation == "panel.yaml"
    # conf/seq/robot.yaml: variable mode, never reset inside an episode.
    assert cfg.seq.mode == "variable" and cfg.seq.max_len is None and cfg.seq.learner == "stored"
    assert cfg.eval.starts == 7 and list(cfg.eval.views_cm) == [20, 30] and cfg.model.threshold == 0.25
    # Later overrides win, as in Hydra: the group file's max_len, then the key.
    assert apply_overrides(saved_run(), ["seq=variable", "seq.max_len=3"]).seq.max_len == 3
    assert apply_overrides(saved_run(), []) == saved_run()


@pytest.mark.parametrize("args, match", [
    (["env=nope"], "env=nope is not valid: expected env= one of close, far, varying"),
    (["model=ann"], "model=ann cannot change"),
    (["model.kind=ann"], "model.kind=ann cannot change"),
    (["eval.startz=3"], "eval.startz=3 is not valid: Key 'startz' not in 'EvalConfig'"),
    (["eval.starts=abc"], "eval.starts=abc is not valid"),
    (["eval.starts=[1,"], "are not valid"),
    (["~eval.starts"], "is not valid here"),
    (["seed=0,1"], "is not valid here"),
])
def test_bad_overrides_name_the_value_and_what_was_expected(args, match):
    with pytest.raises(ConfigError, match=match.replace("[", r"\[")):
        apply_overrides(saved_run(), args)


def test_tool_options_are_split_from_the_overrides():
    own, overrides = split_args(["run=outputs/x", "starts=3", "env=close"], {"run": None, "starts": 8})
    assert own == {"run": "outputs/x", "starts": "3"} and overrides == ["env=close"]
    with pytest.raises(ConfigError, match="argument 'netx' is not valid: expected key=value"):
        split_args(["netx"], {"run": None})
    # A tool's own value in Hydra's grammar, as train.py reads hydra.run.dir: quotes come off,
    # a number keeps its text.
    assert split_args(["run='my runs/a'", "starts=1.50"], {"run": None, "starts": 8})[0] == {"run": "my runs/a", "starts": "1.50"}
    with pytest.raises(ConfigError, match="run=a\\(1 is not valid"):
        split_args(["run=a(1"], {"run": None})
    assert groups()["env"] == ["close", "far", "varying"] and "robot" in groups()["seq"]
