"""Short real runs on a small, easy scene learn: the ANN, and the sigma-delta network in both modes."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
import yaml
from tensordict.nn import TensorDictSequential
from torchrl.data import OneHot
from torchrl.modules import EGreedyModule

from armnet_rl.evaluation import evaluate, select_starts
from armnet_rl.scene import builtin_panel
from armnet_rl.task import grid_starts, scenario_from
from armnet_rl.training import build, run
from test_training import make_cfg

# Each run: 400 random frames, then 800 learning ones (160 updates), one torch thread. Measured on
# a 2-core EPYC, of the 200 starts: the ANN 99.5% (13 s), the sigma-delta network 97.0% in the
# fixed mode (53 s) and 99.5% in the robot mode (29 s). A random policy centres < 30% of them.
FRAMES = 1200
LEARNED = 0.8


def _easy_scene(tmp_path):
    """A 30 x 26 cm crop around the thermostat at 20 px/cm: the target is in every 40 cm view."""
    scene = builtin_panel(width_px=1360, height_px=1080, px_per_cm=20.0, pad_px=400)
    tx, ty = map(int, scene.target_px)
    top = max(0, ty - 300)
    crop = np.ascontiguousarray(scene.image[top : ty + 300, tx - 300 : tx + 300])
    cv2.imwrite(str(tmp_path / "easy.png"), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
    (tmp_path / "easy.yaml").write_text(yaml.safe_dump({"target_px": [300, ty - top], "px_per_cm": 20.0, "pad_px": 400}))
    return [f"env.scene.image={tmp_path / 'easy.png'}", f"env.scene.annotation={tmp_path / 'easy.yaml'}"]


def test_dqn_learns_on_a_small_scene_around_the_target(tmp_path):
    cfg = make_cfg(
        "model=ann", f"train.frames={FRAMES}", "env.num_envs=8", "collector.frames_per_batch=80",
        "collector.init_random_frames=400", "exploration.annealing_frames=2000", "optim.frames_per_update=5",
        "eval.every_frames=0", "eval.starts=200", "progress=false", "train.checkpoint_every_frames=100000",
        "env.max_steps=20", *_easy_scene(tmp_path),
    )
    trained = run(cfg, tmp_path / "run")["success_rate"]

    p = build(cfg, tmp_path / "random")
    random_policy = TensorDictSequential(p.actor, EGreedyModule(OneHot(4), eps_init=1.0, eps_end=1.0))
    starts = select_starts(grid_starts(p.scene, scenario_from("far", max_steps=20)), 200)
    torch.manual_seed(0)
    res = evaluate(cfg, random_policy, p.qnet, p.scene, starts)
    random = res["success_rate"]
    assert random < 0.3
    assert trained >= LEARNED and trained >= 2 * random, (trained, random)
    # No episode beats the fewest moves to success (the env and fewest_steps agree on the game),
    # and a random walk takes longer than that.
    per = res["per_start"]
    ok = per["success"]
    assert ok.any() and (per["steps"][ok] >= per["fewest_steps"][ok]).all()
    assert res["mean_excess_steps"] > 0 and 0 <= res["optimal_path_rate"] < 1
    ev = json.loads((tmp_path / "run" / "eval.json").read_text())
    assert 0 <= ev["mean_excess_steps"] < res["mean_excess_steps"] and ev["mean_fewest_steps"] >= 1


# The stop's learning run (on _easy_scene); tools/stop_share.py runs it at other exploration.random_stop.
STOP_RUN = (
    "model=ann", "train.frames=4000", "buffer.alpha=0.6", "env.num_envs=8", "collector.frames_per_batch=80",
    "collector.init_random_frames=400", "exploration.annealing_frames=2000", "optim.frames_per_update=5",
    "eval.every_frames=0", "eval.starts=200", "progress=false", "train.checkpoint_every_frames=100000",
    "env.max_steps=20", "env.stop_action=true",
)


def test_dqn_learns_to_stop_near_the_target(tmp_path):
    """With the stop action (env.stop_action) and its recipe's prioritized replay the ANN learns
    to end its episodes itself, within the radius. It needs more frames than the paper's game:
    measured (seed 0), 2% centred after 3000 frames (it hardly stops yet), 98.5% after 4000 at
    0.23 cm above the lattice limit; with uniform replay 0% after 4000 and 92% after 6000."""
    res = run(make_cfg(*STOP_RUN, *_easy_scene(tmp_path)), tmp_path / "run")
    assert res["success_rate"] >= LEARNED, res["success_rate"]
    assert res["mean_error_cm"] - res["lattice_limit_cm"] < 0.25, (res["mean_error_cm"], res["lattice_limit_cm"])
    assert res["mean_steps"] < 20  # episodes end by stopping, not at the step limit


@pytest.mark.parametrize("mode", [
    ("seq=fixed",),
    ("seq=robot", "model.motion_compensation=true", "loss.synops_weight=0.25", "model.learnable_threshold=true"),
], ids=["fixed", "robot_mc_sparse"])
def test_sigma_delta_learns_in_both_modes(tmp_path, mode):
    """The sigma-delta network learns, in the paper's fixed mode and in the robot's mode with the
    sparse recipe (state carried, moves compensated, synops penalised): a regression of learning
    itself (a broken delta, state or loss) fails this."""
    cfg = make_cfg(
        "model=sigma_delta", *mode, f"train.frames={FRAMES}", "env.num_envs=8", "collector.frames_per_batch=80",
        "collector.init_random_frames=400", "exploration.annealing_frames=2000", "optim.frames_per_update=5",
        "eval.every_frames=0", "eval.starts=200", "progress=false", "train.checkpoint_every_frames=100000",
        "env.max_steps=20", "eval.gap_starts=4", *_easy_scene(tmp_path),
    )
    res = run(cfg, tmp_path / "run")
    assert res["success_rate"] >= LEARNED, res["success_rate"]
    if mode[0] == "seq=robot":  # the state carried and the moves compensated: 0.146x measured
        assert res["synops_exact_per_decision"] < 0.25 * res["ann_macs_per_decision"], res["synops_exact_per_decision"]
        assert res["learner_gap"]["same_action"] == 1.0
