"""Run a suite of experiments and write its results: ``python -m armnet_rl.lab.experiments {paper,sparsity,panels,nstep,stop}``.

Each row of :data:`SUITES` is an experiment config (``conf/experiment/<name>.yaml``, which
``python train.py +experiment=<name>`` runs on its own) and a list of seeds. The command runs
every (row, seed) that has no ``eval.json`` yet, as a ``train.py`` subprocess writing to
``outputs/experiments/<suite>/<row>/s<seed>`` (a run that was cut off resumes from its last
checkpoint), then writes ``results/<suite>.md`` with the table (ours beside the paper's), the
machine, commit, seeds and wall time, copies the figures it cites into ``results/figures/``
and puts the table into README.md between the ``results`` markers. The replay-buffer dump of
a finished run (about 1.9 GB) is deleted; its weights stay.

    python -m armnet_rl.lab.experiments paper jobs=2          # run what is missing, 2 at a time; write the table
    python -m armnet_rl.lab.experiments paper table_only=true # only rewrite the table from the runs
    python -m armnet_rl.lab.experiments paper only=far_fixed_sd seeds=0
    python -m armnet_rl.lab.experiments paper dry_run=true    # print the train.py commands
"""
from __future__ import annotations

import csv
import importlib.metadata
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from matplotlib.figure import Figure

from ..cli import exit_on_user_error
from ..errors import ConfigError
from ..files import copy_file, save_figure, write_text
from ..panel_drawing import STYLES
from ..reevaluate import ship_policy
from ..scene import builtin_panel
from .machine import cores, cpu_name
from .options import Option, parse

ROOT = Path(__file__).resolve().parents[3]


@dataclass(frozen=True)
class Row:
    """One line of a results table: an experiment config run for several seeds.

    ``paper``: the paper's (centred fraction, mean error cm) for this setting, or None.
    ``overrides``: extra ``train.py`` overrides on top of the experiment config.
    ``same_as``: the row whose runs this row reports instead of training its own (the ANN's
    variable-mode row: an ANN decision sees only the newest frame in both modes, so the network,
    its training and its evaluation are the same as the fixed-mode row's, frame for frame).
    """

    name: str
    experiment: str
    label: str
    seeds: tuple[int, ...] = (0,)
    paper: tuple[float, float] | None = None
    overrides: tuple[str, ...] = ()
    same_as: str | None = None


SEEDS = (0, 1, 2)
# The sparsity suite's building blocks: the exact (stored-state) learner with motion compensation,
# and the chosen sparsity recipe (synops loss 0.25 with learnt thresholds).
_STORED_MC = ("seq.learner=stored", "model.motion_compensation=true")
_L1 = ("loss.synops_weight=0.25", "model.learnable_threshold=true")
_STOP = ("env.stop_action=true", "buffer.alpha=0.6", "train.frames=80000")
_HELD_OUT = ("env.scene.px_per_cm=20", "eval.panels=[plain-8:11,hard-8:11]")
_GENERAL = ("env.detour_cost=1.0", "train.frames=120000")


def _decoys_band(n: int, style: str = "decoys", first: int = 0) -> tuple[str, ...]:
    """The decoys rows' recipe: ``n`` panels of the decoys family ``style`` (STYLE-first..first+n-1),
    200k frames, uneven light, contrast and a shadow band on half the episodes
    (``env.augment=light_band``). The weights are chosen on the first of them (``env.scene.seed``)."""
    seed = (f"env.scene.seed={first}",) if first else ()
    return _HELD_OUT + (f"env.scene.style={style}", f"env.scene.panels=[{style}-{first}:{first + n}]", *seed,
                        "train.frames=200000", "env.augment=light_band", "env.augment_share=0.5")


SUITES: dict[str, list[Row]] = {
    "paper": [
        Row("far_fixed_sd", "paper_far", "far 40 cm, fixed 5 frames, sigma-delta", SEEDS, (0.995, 1.6)),
        Row("far_fixed_ann", "paper_far_ann", "far 40 cm, fixed 5 frames, ANN", SEEDS, (0.995, 1.6)),
        Row("far_variable_sd", "paper_variable", "far 40 cm, variable, sigma-delta", SEEDS, (0.992, 1.75)),
        Row("far_variable_ann", "paper_variable_ann", "far 40 cm, variable, ANN (= the fixed ANN runs)", SEEDS,
            (0.992, 1.75), same_as="far_fixed_ann"),
        Row("close_fixed_sd", "paper_close", "close 20 cm, fixed 5 frames, sigma-delta", (0,), (0.782, 4.45)),
        Row("close_fixed_ann", "paper_close_ann", "close 20 cm, fixed 5 frames, ANN", (0,), (0.782, 4.45)),
        # Beyond the paper's rows: one policy for all distances, and a second scene.
        Row("varying_sd", "varying", "views 20-40 cm drawn per episode, fixed, sigma-delta"),
        Row("varying_ann", "varying", "views 20-40 cm drawn per episode, fixed, ANN", overrides=("model=ann",)),
        Row("fine_far_sd", "fine_far", "far 40 cm, fine action set (4 cm and 1 cm moves), fixed, sigma-delta"),
        Row("fine_far_ann", "fine_far", "far 40 cm, fine action set (4 cm and 1 cm moves), fixed, ANN",
            overrides=("model=ann",)),
        Row("photo_far_sd", "photo_far", "photo scene (grace_hopper.jpg), far, fixed, sigma-delta"),
        Row("photo_far_ann", "photo_far", "photo scene (grace_hopper.jpg), far, fixed, ANN", overrides=("model=ann",)),
        # For the robot protocol (python -m armnet_rl.deploy): the variable-mode policy trained
        # with the simulated camera faults, beside far_variable_sd trained without them.
        Row("far_variable_sd_faults", "paper_variable", "far 40 cm, variable, sigma-delta, trained with camera faults",
            overrides=("env.augment=faults",)),
        # The deployable variant for Lava-DL netx: ReLU dense layer, 8-bit weights in training.
        Row("far_variable_sd_netx", "paper_variable", "far 40 cm, variable, sigma-delta netx variant (ReLU, 8-bit weights)",
            overrides=("model=sigma_delta_netx",)),
    ],
    # Issue #16: the state carried through the episode (seq=robot), ego-motion compensation and
    # the synops loss; synops per decision over the whole grid, first frames included.
    "sparsity": [
        Row("robot_mc", "robot_far", "far, robot mode (window learner), motion-compensated",
            overrides=("seq.learner=window", "model.motion_compensation=true")),
        # The exact learner: the policy's state stored with each transition (seq.learner=stored).
        Row("robot_mc_stored", "robot_far", "far, robot mode (stored state), motion-compensated",
            overrides=_STORED_MC),
        Row("robot_mc_stored_l1", "robot_far",
            "far, robot mode (stored state), motion-compensated, synops loss 0.25, learnt thresholds", SEEDS,
            overrides=_STORED_MC + _L1),
        Row("robot_mc_stored_l2", "robot_far",
            "far, robot mode (stored state), motion-compensated, synops loss 1, learnt thresholds",
            overrides=_STORED_MC + ("loss.synops_weight=1.0", "model.learnable_threshold=true")),
        # The chosen recipe (robot_mc_stored_l1) unchanged in the close view (20 cm, 4992 starts).
        Row("close_robot_mc_stored_l1", "robot_close",
            "close, robot mode (stored state), motion-compensated, synops loss 0.25, learnt thresholds",
            overrides=_STORED_MC + _L1, seeds=(0, 1, 2)),
        # The same, chosen on 1024 validation starts, with every evaluation on a moving average of
        # the weights (decay 0.999: about the last 10k frames): the close view's swings between
        # checkpoints and seeds were what kept it under 99.9%.
        Row("close_robot_mc_stored_l1_ema", "robot_close",
            "close, robot mode (stored state), motion-compensated, synops loss 0.25, learnt thresholds, "
            "1024 validation starts, weights averaged (EMA 0.999)",
            overrides=_STORED_MC + _L1 + ("eval.periodic_starts=1024", "eval.ema_decay=0.999"), seeds=(0, 1, 2)),
        # The EMA row played with a memory of the points each episode visited (eval.avoid_revisits,
        # validation and grid alike; the training is the EMA row's): the close view's misses are
        # loops, a move and its reverse, and the memory turns each into the next-best move.
        Row("close_robot_mc_stored_l1_ema_revisits", "robot_close",
            "close, robot mode (stored state), motion-compensated, synops loss 0.25, learnt thresholds, "
            "1024 validation starts, weights averaged (EMA 0.999), played avoiding revisits",
            overrides=_STORED_MC + _L1 + ("eval.periodic_starts=1024", "eval.ema_decay=0.999", "eval.avoid_revisits=true"),
            seeds=(0, 1, 2)),
        # The same recipe with 3-step returns: the close view's misses are loops a move or two
        # from the radius, the last moves whose pay-off a one-step target passes back slowly.
        Row("close_robot_mc_stored_l1_n3", "robot_close",
            "close, robot mode (stored state), motion-compensated, synops loss 0.25, learnt thresholds, 3-step",
            overrides=_STORED_MC + _L1 + ("loss.n_steps=3",), seeds=(0, 1, 2)),
        # The deployable netx variant (ReLU, QAT on the file's 8-bit grid) made sparse by the loss;
        # netx neurons cannot shift their state, so no motion compensation.
        Row("robot_netx", "robot_far", "far, robot mode (stored state), netx variant (ReLU, 8-bit QAT)",
            overrides=("model=sigma_delta_netx", "seq.learner=stored")),
        # The paper's TanH network in the same robot mode without motion compensation: tells
        # whether robot_netx fails for the netx variant (ReLU, QAT) or for the mode without it.
        Row("robot_stored", "robot_far", "far, robot mode (stored state), no motion compensation",
            overrides=("seq.learner=stored",)),
        Row("robot_netx_l1", "robot_far",
            "far, robot mode (stored state), netx variant (ReLU, 8-bit QAT), synops loss 0.25, learnt thresholds",
            overrides=("model=sigma_delta_netx", "seq.learner=stored") + _L1),
        # The same with a value scale of 64 for the file and QAT: 4x the headroom of 256, whose
        # states overflowed 24 bits on robot_netx_l1 (conv2's pre-activations reach 10.9).
        Row("robot_netx_l1_v64", "robot_far",
            "far, robot mode (stored state), netx variant (QAT, value scale 64), synops loss 0.25, learnt thresholds",
            overrides=("model=sigma_delta_netx", "model.netx_value_scale=64", "seq.learner=stored") + _L1),
        # The paper's fixed 5-frame mode with the same recipe: every decision restarts from the zero
        # state with a full first frame, so its best point stays far above a tenth.
        Row("fixed_mc_l1", "paper_far",
            "far, fixed 5 frames, motion-compensated, synops loss 0.25, learnt thresholds",
            overrides=("model.motion_compensation=true",) + _L1),
    ],
    # Issue #13: n-step returns (loss.n_steps=3) against the paper's one-step DQN, on the rows of
    # the paper suite that miss 99.9% (the fine action set, the photo, the views), at one commit.
    "nstep": [
        Row("fine_sd_n1", "fine_far", "far, fine action set, fixed, sigma-delta, one-step"),
        Row("fine_sd_n3", "fine_far", "far, fine action set, fixed, sigma-delta, 3-step", SEEDS,
            overrides=("loss.n_steps=3",)),
        Row("fine_ann_n1", "fine_far", "far, fine action set, fixed, ANN, one-step", SEEDS, overrides=("model=ann",)),
        Row("fine_ann_n3", "fine_far", "far, fine action set, fixed, ANN, 3-step", SEEDS,
            overrides=("model=ann", "loss.n_steps=3")),
        # The 3-step row's seed 1 ended at 99.43%: longer budgets, as the stop suite found for the
        # far view (80k frames, prioritized replay), against the 99.9% of issue #13.
        Row("fine_ann_n3_80k", "fine_far", "far, fine action set, fixed, ANN, 3-step, 80k frames", SEEDS,
            overrides=("model=ann", "loss.n_steps=3", "train.frames=80000")),
        Row("fine_ann_n3_per80k", "fine_far", "far, fine action set, fixed, ANN, 3-step, prioritized replay, 80k frames",
            SEEDS, overrides=("model=ann", "loss.n_steps=3", "buffer.alpha=0.6", "train.frames=80000")),
        # The same budget for the rows below 99.9% at 40k (60k for the views).
        Row("fine_sd_n3_80k", "fine_far", "far, fine action set, fixed, sigma-delta, 3-step, 80k frames", SEEDS,
            overrides=("loss.n_steps=3", "train.frames=80000")),
        # Its seed 2 circled the target within a coarse step (30.5%): the coarse moves first
        # (exploration.coarse_frames), the fine ones from 10k frames on, while epsilon is still 0.5.
        Row("fine_sd_n3_80k_coarse10k", "fine_far",
            "far, fine action set, fixed, sigma-delta, 3-step, 80k frames, coarse moves alone for 10k", SEEDS,
            overrides=("loss.n_steps=3", "train.frames=80000", "exploration.coarse_frames=10000")),
        Row("photo_ann_80k", "photo_far", "photo scene, far, fixed, ANN, one-step, 80k frames", SEEDS,
            overrides=("model=ann", "train.frames=80000")),
        # The photo's sigma-delta row (the paper suite's, 40k: 99.81% of the on-panel grid, 9 loops
        # near the photo's bottom edge) with the ANN's budget.
        Row("photo_sd_80k", "photo_far", "photo scene, far, fixed, sigma-delta, one-step, 80k frames", SEEDS,
            overrides=("train.frames=80000",)),
        Row("photo_ann_per80k", "photo_far", "photo scene, far, fixed, ANN, one-step, prioritized replay, 80k frames",
            SEEDS, overrides=("model=ann", "buffer.alpha=0.6", "train.frames=80000")),
        Row("varying_ann_120k", "varying", "views 20-40 cm, fixed, ANN, one-step, 120k frames", SEEDS,
            overrides=("model=ann", "train.frames=120000")),
        # Each seed of varying_ann_120k leaves a different view behind: the close view's best
        # selection (a moving average of the weights, 1024 validation starts) on the views.
        Row("varying_ann_120k_ema", "varying", "views 20-40 cm, fixed, ANN, one-step, 120k frames, "
            "weights' moving average, 1024 validation starts", SEEDS,
            overrides=("model=ann", "train.frames=120000", "eval.ema_decay=0.999", "eval.periodic_starts=1024")),
        Row("photo_ann_n1", "photo_far", "photo scene, far, fixed, ANN, one-step", overrides=("model=ann",)),
        Row("photo_ann_n3", "photo_far", "photo scene, far, fixed, ANN, 3-step", overrides=("model=ann", "loss.n_steps=3")),
        Row("varying_ann_n1", "varying", "views 20-40 cm, fixed, ANN, one-step", overrides=("model=ann",)),
        Row("varying_ann_n3", "varying", "views 20-40 cm, fixed, ANN, 3-step", overrides=("model=ann", "loss.n_steps=3")),
    ],
    # Issue #13: panels the policy has not seen. Every row is also evaluated on the grids of
    # panels no row trains on: seeds 8-10 of the plain family and of the hard one (look-alike
    # thermostats, halved contrast, uneven light, the target near the right edge). 20 px/cm
    # keeps each training panel's camera tables at about 10 MB.
    "panels": [
        Row("ann_plain1", "paper_far_ann", "far, ANN, trained on one plain panel (seed 0)", overrides=_HELD_OUT),
        Row("ann_plain8", "paper_far_ann", "far, ANN, trained on 8 plain panels (seeds 0-7)",
            overrides=_HELD_OUT + ("env.scene.panels=[plain-0:8]",)),
        Row("ann_plain8_faults", "paper_far_ann", "far, ANN, trained on 8 plain panels with camera faults",
            overrides=_HELD_OUT + ("env.scene.panels=[plain-0:8]", "env.augment=faults")),
        Row("ann_hard8", "paper_far_ann", "far, ANN, trained on 8 hard panels (seeds 0-7)",
            overrides=_HELD_OUT + ("env.scene.style=hard", "env.scene.panels=[hard-0:8]")),
        Row("ann_mixed8", "paper_far_ann", "far, ANN, trained on 4 plain and 4 hard panels",
            overrides=_HELD_OUT + ("env.scene.panels=[plain-0:4,hard-0:4]",)),
        Row("robot_l1_plain1", "robot_far", "far, robot mode, sparse recipe, trained on one plain panel (seed 0)",
            overrides=_STORED_MC + _L1 + _HELD_OUT),
        Row("ann_mixed8_100k", "paper_far_ann", "far, ANN, trained on 4 plain and 4 hard panels, 100k frames",
            overrides=_HELD_OUT + ("env.scene.panels=[plain-0:4,hard-0:4]", "train.frames=100000")),
        Row("robot_l1_mixed8", "robot_far", "far, robot mode, sparse recipe, trained on 4 plain and 4 hard panels",
            (0, 1), overrides=_STORED_MC + _L1 + _HELD_OUT + ("env.scene.panels=[plain-0:4,hard-0:4]",)),
        Row("robot_l1_mixed8_100k", "robot_far",
            "far, robot mode, sparse recipe, trained on 4 plain and 4 hard panels, 100k frames", (0, 1),
            overrides=_STORED_MC + _L1 + _HELD_OUT + ("env.scene.panels=[plain-0:4,hard-0:4]", "train.frames=100000")),
        # Training never sees the hard family: the decoys family is the plain panel with the target
        # anywhere along the top and look-alike thermostats (a box and dial without the red needle
        # and LED) beside it, so that only what the target alone has tells it. Validated (and so
        # best.pt) on decoys-0, a training panel.
        Row("ann_decoys8", "paper_far_ann", "far, ANN, trained on 8 decoys panels (plain, the target moved, look-alikes)",
            overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[decoys-0:8]")),
        Row("ann_decoys8_100k", "paper_far_ann", "far, ANN, trained on 8 decoys panels, 100k frames",
            overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[decoys-0:8]", "train.frames=100000")),
        # Eight panels with the target in eight places are learnt as eight layouts (unseen panels of
        # every family fail); 64 centre unseen decoys panels but not the plain and hard ones (README,
        # Panels it has not seen).
        Row("ann_decoys64_100k", "paper_far_ann", "far, ANN, trained on 64 decoys panels, 100k frames",
            overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[decoys-0:64]", "train.frames=100000")),
        Row("ann_decoys64_200k", "paper_far_ann", "far, ANN, trained on 64 decoys panels, 200k frames",
            overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[decoys-0:64]", "train.frames=200000")),
        Row("ann_plain8_decoys64_200k", "paper_far_ann", "far, ANN, trained on 8 plain and 64 decoys panels, 200k frames",
            (0, 1), overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[plain-0:8,decoys-0:64]",
                                   "train.frames=200000")),
        # What is left on hard-9 for that row is its halved contrast and its light (python -m
        # armnet_rl.lab.ablate): the same with the photometric augmentation on half the episodes.
        Row("ann_plain8_decoys64_light_200k", "paper_far_ann",
            "far, ANN, trained on 8 plain and 64 decoys panels, 200k frames, uneven light and contrast on half the episodes",
            (0, 1), overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[plain-0:8,decoys-0:64]",
                                   "train.frames=200000", "env.augment=light", "env.augment_share=0.5")),
        # It centres hard-9 (97.44, 100.00%) but swings on the rest: twice the frames; and the light
        # alone on the plain panels, against ann_plain8.
        Row("ann_plain8_decoys64_light_400k", "paper_far_ann",
            "far, ANN, trained on 8 plain and 64 decoys panels, 400k frames, uneven light and contrast on half the episodes",
            overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[plain-0:8,decoys-0:64]",
                                   "train.frames=400000", "env.augment=light", "env.augment_share=0.5")),
        # Its weights were chosen on decoys-0 alone: chosen on both families' panels instead.
        Row("ann_plain8_decoys64_light_200k_valmix", "paper_far_ann",
            "far, ANN, trained on 8 plain and 64 decoys panels, 200k frames, uneven light and contrast on half the episodes, "
            "validated on 8 plain and 8 decoys panels",
            (0, 1), overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[plain-0:8,decoys-0:64]",
                                   "train.frames=200000", "env.augment=light", "env.augment_share=0.5",
                                   "eval.validation_panels=[plain-0:8,decoys-0:8]", "eval.periodic_starts=512")),
        # The decoys panels alone with the light (ann_decoys64_200k: hard-9 10.62%).
        Row("ann_decoys64_light_200k", "paper_far_ann",
            "far, ANN, trained on 64 decoys panels, 200k frames, uneven light and contrast on half the episodes",
            SEEDS, overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[decoys-0:64]", "train.frames=200000",
                                   "env.augment=light", "env.augment_share=0.5")),
        # What is left on hard-9 after the light is its shadow band (ablation of seed 1: 100.00%
        # without it): the same with a shadow band fixed on the panel in the augmentation.
        Row("ann_decoys64_light_band_200k", "paper_far_ann",
            "far, ANN, trained on 64 decoys panels, 200k frames, uneven light, contrast and a shadow band on half the episodes",
            SEEDS, overrides=_decoys_band(64)),
        # Twice the panels. (Added when decoys-0..9 came from a stale cache, whose lesson the plain
        # panels' misses were: on the right panels 64 already centre them, results/panels_fixed/.)
        # With the grille off the targets (2ee1733), its three seeds centre every held-out panel
        # at 100.00% with eval.avoid_revisits=true, not greedy (results/panels_grille/).
        Row("ann_decoys128_light_band_200k", "paper_far_ann",
            "far, ANN, trained on 128 decoys panels, 200k frames, uneven light, contrast and a shadow band on half the episodes",
            SEEDS, overrides=_decoys_band(128)),
        # The greedy misses of that row are loops in view of the target (results/panels_grille/
        # diagnosis/): the detour cost, which turned the views ANN's loops into 100% greedy, on it.
        # Greedy each seed still misses one held-out panel, at 97.14-99.89% (results/panels_detour/).
        Row("ann_decoys128_light_band_detour_200k", "paper_far_ann",
            "far, ANN, trained on 128 decoys panels, 200k frames, uneven light, contrast and a shadow band on half the "
            "episodes, detour cost 1",
            SEEDS, overrides=_decoys_band(128) + ("env.detour_cost=1.0",)),
        # Those loops sit in the strip between the target and the panel's top edge (diagnosis of
        # 128 panels' seed 2 on hard-8 and on the unseen decoys-240), where uniform starts seldom
        # put an episode: a quarter of the episodes start within three steps of the target. The
        # plain panels at 100.00% on all nine grids, the hard family no better (results/panels_near/).
        Row("ann_decoys128_light_band_near_200k", "paper_far_ann",
            "far, ANN, trained on 128 decoys panels, 200k frames, uneven light, contrast and a shadow band on half the "
            "episodes, a quarter of the episodes started within three steps of the target",
            SEEDS, overrides=_decoys_band(128) + ("env.near_starts=0.25",)),
        # The near starts mend the plain panels, the detour cost narrows the hard family's misses:
        # both together. The plain panels at 100.00%, one hard panel per seed short at 95.37-98.91%
        # (results/panels_detour_near/).
        Row("ann_decoys128_light_band_detour_near_200k", "paper_far_ann",
            "far, ANN, trained on 128 decoys panels, 200k frames, uneven light, contrast and a shadow band on half the "
            "episodes, detour cost 1, a quarter of the episodes started within three steps of the target",
            SEEDS, overrides=_decoys_band(128) + ("env.detour_cost=1.0", "env.near_starts=0.25")),
        # What is left of that row is a search on hard-9 (37-41 cm left of the target, out of view)
        # and hard-8 (its target 12.5 cm from the right edge, where no decoys panel puts one): the
        # same on the decoys family whose targets reach 12 cm from either edge. Greedy, every
        # held-out panel at 100.00% on four seeds of five; the fifth misses hard-9 and hard-10 in
        # the same search (results/panels_wide/).
        Row("ann_decoys_wide128_light_band_detour_near_200k", "paper_far_ann",
            "far, ANN, trained on 128 wide decoys panels (the target 12 cm or more from an edge), 200k frames, uneven "
            "light, contrast and a shadow band on half the episodes, detour cost 1, a quarter of the episodes started "
            "within three steps of the target",
            SEEDS, overrides=_decoys_band(128, "decoys_wide") + ("env.detour_cost=1.0", "env.near_starts=0.25")),
        # The control of that row: the same on 128 other panels of the decoys family (decoys-128..255,
        # the target 14 cm or more from an edge; the weights chosen on decoys-128), to tell what the
        # wider range gave from what another draw of 128 panels gives. Its unseen panels of the
        # family are decoys-300..307 (decoys-200..207 are among its training panels).
        Row("ann_decoys128b_light_band_detour_near_200k", "paper_far_ann",
            "far, ANN, trained on 128 other decoys panels (decoys-128..255), 200k frames, uneven light, contrast and a "
            "shadow band on half the episodes, detour cost 1, a quarter of the episodes started within three steps of "
            "the target",
            (0, 1), overrides=_decoys_band(128, first=128) + ("env.detour_cost=1.0", "env.near_starts=0.25")),
        # Its weights chosen on 8 decoys panels it never trains on (512 validation starts) instead
        # of its own decoys-0, where the validation reaches 100% by 90k frames and stops telling
        # the weights apart.
        Row("ann_decoys64_light_band_200k_valunseen", "paper_far_ann",
            "far, ANN, trained on 64 decoys panels, 200k frames, uneven light, contrast and a shadow band on half the "
            "episodes, validated on 8 unseen decoys panels",
            SEEDS, overrides=_decoys_band(64) + ("eval.validation_panels=[decoys-200:208]", "eval.periodic_starts=512")),
        # The light divided out by the network instead of learnt from augmentation alone: local
        # contrast normalisation of each frame over 9 x 9 px (model.local_norm_px), against the
        # 64-panel row's misses, which the ablation named the halved contrast (seed 1) or the
        # shadow band (seed 0). Run on the panels of before the grille's fix, as that row was: no
        # clear gain (results/panels_lcn/).
        Row("ann_decoys64_light_band_lcn9_200k", "paper_far_ann",
            "far, ANN with local contrast normalisation (9 px), trained on 64 decoys panels, 200k frames, uneven light, "
            "contrast and a shadow band on half the episodes",
            SEEDS, overrides=_decoys_band(64) + ("model.local_norm_px=9",)),
        # 256 panels (run only on the stale decoys-0..9: results/panels_band/).
        Row("ann_decoys256_light_band_200k", "paper_far_ann",
            "far, ANN, trained on 256 decoys panels, 200k frames, uneven light, contrast and a shadow band on half the episodes",
            (0, 1), overrides=_decoys_band(256)),
        Row("ann_plain8_decoys64_light_band_200k", "paper_far_ann",
            "far, ANN, trained on 8 plain and 64 decoys panels, 200k frames, uneven light, contrast and a shadow band on "
            "half the episodes",
            overrides=_HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[plain-0:8,decoys-0:64]",
                                   "train.frames=200000", "env.augment=light_band", "env.augment_share=0.5")),
        Row("ann_plain8_light", "paper_far_ann", "far, ANN, trained on 8 plain panels, uneven light and contrast on half the episodes",
            overrides=_HELD_OUT + ("env.scene.panels=[plain-0:8]", "env.augment=light", "env.augment_share=0.5")),
    ],
    # Issue #13: a stop action (env.stop_action=true, beyond the paper) against the paper's game,
    # which ends at the first lattice point inside the success radius: the far view's error and
    # the fine action set's. The stop's recipe: prioritized replay (buffer.alpha=0.6: a stop
    # within the radius is rare while the policy explores, and its TD error large) and 80k frames;
    # with uniform replay and 40k frames the ANN never stopped on the validation starts.
    "stop": [
        Row("far_sd_stop", "paper_far", "far, fixed, sigma-delta, stop action, prioritized replay, 80k frames",
            overrides=_STOP),
        Row("robot_l1_stop", "robot_far",
            "far, robot mode, sparse recipe (stored state, motion-compensated, synops loss 0.25, learnt thresholds), "
            "stop action, prioritized replay, 80k frames", SEEDS,
            overrides=_STORED_MC + _L1 + _STOP),
        # The same with the camera faults on half the episodes (as far_ann_stop_faults_half).
        Row("robot_l1_stop_faults_half", "robot_far",
            "far, robot mode, sparse recipe, stop action, prioritized replay, 80k frames, camera faults on half the episodes",
            SEEDS, overrides=_STORED_MC + _L1 + _STOP + ("env.augment=faults", "env.augment_share=0.5")),
        # And with the detour cost, which put the ANN's clean protocol at the best reachable.
        Row("robot_l1_stop_faults_half_detour", "robot_far",
            "far, robot mode, sparse recipe, stop action, prioritized replay, 80k frames, camera faults on half the episodes, "
            "detour cost 1", SEEDS,
            overrides=_STORED_MC + _L1 + _STOP + ("env.augment=faults", "env.augment_share=0.5", "env.detour_cost=1.0")),
        # The close view (issue #16's last target: 99.9% at a tenth on 3 seeds), its 60k frames
        # raised in proportion to the far view's 40k -> 80k (a little more: 100k), with a buffer of
        # 60k, the close rows' before (a state ring of 100k is 7.3 GB: two runs at once would not fit 24 GB).
        Row("close_robot_l1_stop", "robot_close",
            "close, robot mode, sparse recipe, stop action, prioritized replay, 100k frames, buffer 60k", SEEDS,
            overrides=_STORED_MC + _L1 + _STOP[:2] + ("train.frames=100000", "buffer.capacity=60000")),
        # close_robot_l1_stop never stopped (0% of the validation starts): exploring episodes end
        # at a random stop after about 5 steps, the close starts need 17 moves. Half the starts
        # within three steps of the target, as fine_ann_n3_stop_near, and the detour cost.
        Row("close_robot_l1_stop_near", "robot_close",
            "close, robot mode, sparse recipe, stop action, prioritized replay, 100k frames, buffer 60k, "
            "half the starts within three steps, detour cost 1", SEEDS,
            overrides=_STORED_MC + _L1 + _STOP[:2]
            + ("train.frames=100000", "buffer.capacity=60000", "env.near_starts=0.5", "env.detour_cost=1.0")),
        # Its greedy misses (7 and 4 starts beyond 99.9% on seeds 0 and 1) are loops, and its 256
        # validation starts cannot tell 99.8% from 100% (one start is 0.4 points): the close view's
        # moving average of the weights and 1024 validation starts (close_robot_mc_stored_l1_ema's
        # two, which lifted that recipe from 99.61% to 99.84% on the mean of three seeds) on top.
        Row("close_robot_l1_stop_near_ema", "robot_close",
            "close, robot mode, sparse recipe, stop action, prioritized replay, 100k frames, buffer 60k, "
            "half the starts within three steps, detour cost 1, EMA 0.999, 1024 validation starts", SEEDS,
            overrides=_STORED_MC + _L1 + _STOP[:2]
            + ("train.frames=100000", "buffer.capacity=60000", "env.near_starts=0.5", "env.detour_cost=1.0",
               "eval.ema_decay=0.999", "eval.periodic_starts=1024")),
        # 25 of the 26 greedy misses of the two rows above (seed 1 without EMA, seeds 0-2 with) are
        # loops inside the radius between points whose distances to the target differ by 0.00-0.10 cm
        # (lab.diagnose's loop_spread_cm): the paper's +1 for any gain makes the move to the nearer
        # one and a stop there worth more than a stop now, and 0.01 cm is 0.02 px of the close view.
        # The move paid the distance it gains instead (env.move_reward=distance), the row otherwise
        # as close_robot_l1_stop_near.
        Row("close_robot_l1_stop_near_dist", "robot_close",
            "close, robot mode, sparse recipe, stop action, prioritized replay, 100k frames, buffer 60k, "
            "half the starts within three steps, detour cost 1, moves paid the distance gained", SEEDS,
            overrides=_STORED_MC + _L1 + _STOP[:2]
            + ("train.frames=100000", "buffer.capacity=60000", "env.near_starts=0.5", "env.detour_cost=1.0",
               "env.move_reward=distance")),
        Row("far_ann", "paper_far_ann", "far, fixed, ANN, the paper's game", SEEDS),
        Row("far_ann_per80k", "paper_far_ann", "far, fixed, ANN, the paper's game, prioritized replay, 80k frames",
            overrides=_STOP[1:]),
        # Which of the two does it: prioritized replay alone, 80k frames alone (the paper's game).
        Row("far_ann_per", "paper_far_ann", "far, fixed, ANN, the paper's game, prioritized replay",
            overrides=_STOP[1:2]),
        Row("far_ann_80k", "paper_far_ann", "far, fixed, ANN, the paper's game, 80k frames", overrides=_STOP[2:]),
        Row("far_ann_stop", "paper_far_ann", "far, fixed, ANN, stop action, prioritized replay, 80k frames", SEEDS,
            overrides=_STOP),
        # The robot protocol with camera faults and sway (issue #13: <= 1.25x the best reachable):
        # far_ann_stop's seeds end 1.29x, 1.81x and 1.50x; trained under the camera faults.
        Row("far_ann_stop_faults", "paper_far_ann",
            "far, fixed, ANN, stop action, prioritized replay, 80k frames, trained with camera faults", SEEDS,
            overrides=_STOP + ("env.augment=faults",)),
        # Trained with faults, its clean grid dropped to 87-97%: the faults on half the episodes.
        Row("far_ann_stop_faults_half", "paper_far_ann",
            "far, fixed, ANN, stop action, prioritized replay, 80k frames, camera faults on half the episodes", SEEDS,
            overrides=_STOP + ("env.augment=faults", "env.augment_share=0.5")),
        # Its clean protocol (1.14-1.23x) misses 1.15x by the order of its moves, not by wrong ones:
        # the paper's +1/-1 pays every shortest path alike (README, "The robot's ten steps").
        Row("far_ann_stop_faults_half_detour", "paper_far_ann",
            "far, fixed, ANN, stop action, prioritized replay, 80k frames, camera faults on half the episodes, detour cost 1",
            SEEDS, overrides=_STOP + ("env.augment=faults", "env.augment_share=0.5", "env.detour_cost=1.0")),
        Row("far_ann_detour", "paper_far_ann", "far, fixed, ANN, the paper's game, detour cost 1", SEEDS,
            overrides=("env.detour_cost=1.0",)),
        Row("far_sd_detour", "paper_far", "far, fixed, sigma-delta, the paper's game, detour cost 1", SEEDS,
            overrides=("env.detour_cost=1.0",)),
        # The paper suite's ANN rows below 99.9% (the views, the photo), with the cost.
        Row("varying_ann_detour", "varying", "views 20-40 cm drawn per episode, fixed, ANN, the paper's game, detour cost 1",
            SEEDS, overrides=("model=ann", "env.detour_cost=1.0")),
        Row("photo_far_ann_detour", "photo_far", "photo scene (grace_hopper.jpg), far, fixed, ANN, the paper's game, detour cost 1",
            SEEDS, overrides=("model=ann", "env.detour_cost=1.0")),
        Row("far_ann_stop_detour", "paper_far_ann", "far, fixed, ANN, stop action, prioritized replay, 80k frames, detour cost 1",
            SEEDS, overrides=_STOP + ("env.detour_cost=1.0",)),
        # The two #13 rows the cost left short: the sigma-delta far error (1.71-1.76 cm with the
        # cost alone at 40k; with the stop recipe 1.53 cm at 99.84%, one seed) and the views
        # (99.78-99.92% at 60k frames, loops), with the stop recipe and twice the budget.
        Row("far_sd_stop_detour", "paper_far", "far, fixed, sigma-delta, stop action, prioritized replay, 80k frames, detour cost 1",
            SEEDS, overrides=_STOP + ("env.detour_cost=1.0",)),
        Row("varying_ann_detour_120k", "varying",
            "views 20-40 cm drawn per episode, fixed, ANN, the paper's game, detour cost 1, 120k frames",
            SEEDS, overrides=("model=ann", "env.detour_cost=1.0", "train.frames=120000")),
        # The same recipe for the sigma-delta network, whose paper row centred 99.67% of the
        # on-panel grid (loops; 100% with the memory of the points visited).
        Row("varying_sd_detour_120k", "varying",
            "views 20-40 cm drawn per episode, fixed, sigma-delta, the paper's game, detour cost 1, 120k frames",
            SEEDS, overrides=("env.detour_cost=1.0", "train.frames=120000")),
        Row("fine_ann_n3_stop", "fine_far", "far, fine action set, fixed, ANN, 3-step, stop action, prioritized replay, 80k frames",
            SEEDS, overrides=("model=ann", "loss.n_steps=3") + _STOP),
        # fine_ann_n3_stop never stopped: a random stop inside the 0.75 cm radius is too rare from
        # uniform starts. Half the episodes start within 3 cm of the target (1-4 fine moves), where
        # random stops inside it are common, and the detour cost ranks the moves.
        Row("fine_ann_n3_stop_near", "fine_far",
            "far, fine action set, fixed, ANN, 3-step, stop action, prioritized replay, 80k frames, "
            "half the starts within 3 cm, detour cost 1",
            SEEDS, overrides=("model=ann", "loss.n_steps=3") + _STOP
            + ("env.near_starts=0.5", "env.near_start_cm=3.0", "env.detour_cost=1.0")),
        Row("fine_sd_n3_stop_near", "fine_far",
            "far, fine action set, fixed, sigma-delta, 3-step, stop action, prioritized replay, 80k frames, "
            "half the starts within 3 cm, detour cost 1",
            overrides=("loss.n_steps=3",) + _STOP + ("env.near_starts=0.5", "env.near_start_cm=3.0", "env.detour_cost=1.0")),
    ],
    # Issue #13: one recipe for every row of the paper suite, in the paper's game (no stop, the
    # same success radius and moves): the detour cost, which ranked the shortest paths' tied moves
    # on the far view, the views and the photo, and 120k frames for every row, the views' budget
    # that left no view below 99.9%. Nothing per row: the same two overrides on each experiment.
    # The sigma-delta rows take the same experiments with model=sigma_delta (paper_far_ann with it
    # is paper_far, as paper_close_ann is paper_close).
    "general": [
        Row(f"{name}_general{suffix}", experiment, f"{label}, {kind}, the paper's game, detour cost 1, 120k frames",
            SEEDS, overrides=model + _GENERAL)
        for suffix, kind, model in (("", "ANN", ("model=ann",)), ("_sd", "sigma-delta", ("model=sigma_delta",)))
        for name, experiment, label in (
            ("far", "paper_far_ann", "far 40 cm"),
            ("close", "paper_close_ann", "close 20 cm"),
            ("varying", "varying", "views 20-40 cm drawn per episode"),
            ("fine", "fine_far", "far 40 cm, fine action set (4 cm and 1 cm moves)"),
            ("photo", "photo_far", "photo scene (grace_hopper.jpg), far"),
        )
    ] + [
        # The fine set is the one row whose targets the paper's one-step DQN never reached at 40k
        # (78.9 +- 19.4% over three seeds); 3-step returns did (99.81%): the recipe with them too.
        Row("fine_general_n3", "fine_far",
            "far 40 cm, fine action set (4 cm and 1 cm moves), ANN, the paper's game, detour cost 1, 120k frames, 3-step",
            SEEDS, overrides=("model=ann",) + _GENERAL + ("loss.n_steps=3",)),
    ],
}


# ---------------------------------------------------------------------- running
def run_dir(out: Path, suite: str, row: Row, seed: int) -> Path:
    return out / suite / (row.same_as or row.name) / f"s{seed}"


def train_command(row: Row, seed: int, directory: Path) -> list[str]:
    cmd = [sys.executable, str(ROOT / "train.py"), f"+experiment={row.experiment}", f"seed={seed}",
           f"hydra.run.dir={directory}", "progress=false", *row.overrides]
    if (directory / "checkpoints" / "last.pt").is_file():
        cmd.append("resume=true")  # a run that was cut off goes on where it stopped
    return cmd


def _call(cmd: list[str], log) -> int:
    """Run ``cmd`` from the repository root. On Ctrl-C the child (which got the SIGINT too)
    is waited for, so that train.py writes its checkpoint, and the runner stops."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        proc.wait()
        print("interrupted: run the same command again to go on where the runs stopped", file=sys.stderr)
        sys.exit(130)


def run_missing(suite: str, rows: list[Row], seeds: tuple[int, ...] | None, out: Path, dry_run: bool,
                jobs: int = 1, threads: int | None = 1) -> int:
    """Train every (row, seed) without an ``eval.json``, ``jobs`` at a time, each with ``threads``
    torch threads (None: torch's default); returns the number of failed runs."""
    todo = [(row, seed) for row in rows if not row.same_as for seed in (seeds or row.seeds)
            if not (run_dir(out, suite, row, seed) / "eval.json").is_file()]
    env = dict(os.environ)
    if threads:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    failed, running = 0, []
    try:
        while todo or running:
            while todo and len(running) < jobs:
                row, seed = todo.pop(0)
                d = run_dir(out, suite, row, seed)
                cmd = train_command(row, seed, d)
                print(" ".join(cmd), flush=True)
                if dry_run:
                    continue
                d.mkdir(parents=True, exist_ok=True)
                # The code this run trained with, one line per start (rewritten whole: atomic).
                commits = d / "commit.txt"
                write_text(commits, (commits.read_text() if commits.is_file() else "") + _commit() + "\n")
                log = open(d / "stdout.log", "a")
                proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
                running.append((proc, log, row, seed, d, time.time()))
            for item in [r for r in running if r[0].poll() is not None]:
                running.remove(item)
                failed += _finished(*item)
            if running:
                time.sleep(1)
    except KeyboardInterrupt:
        for proc, *_ in running:  # each child got the SIGINT too and writes its checkpoint
            proc.wait()
        print("interrupted: run the same command again to go on where the runs stopped", file=sys.stderr)
        sys.exit(130)
    return failed


def _finished(proc, log, row: Row, seed: int, d: Path, t0: float) -> int:
    log.close()
    rc = proc.returncode
    print(f"  {row.name} seed {seed}: exit {rc} after {time.time() - t0:.0f} s", flush=True)
    return int(rc != 0)


#: Rows whose seed-0 run is also put through the robot protocol and a grid evaluation under
#: camera faults: (row, what it was trained with).
ROBOT_ROWS = {"far_variable_sd": "a clean camera", "far_variable_sd_faults": "camera faults (env.augment=faults)"}


def run_robot(out: Path, suite: str, dry_run: bool) -> int:
    """``python -m armnet_rl.deploy`` and ``evaluate.py eval.augment=faults`` on the robot rows."""
    failed = 0
    for name in ROBOT_ROWS:
        d = out / suite / name / "s0"
        if not (d / "eval.json").is_file():
            continue
        todo = []
        if not (d / "robot_protocol.json").is_file():
            todo.append([sys.executable, "-m", "armnet_rl.deploy", f"run={d}"])
        if not any(d.glob("eval_*_faults.json")):
            todo.append([sys.executable, str(ROOT / "evaluate.py"), f"run={d}", "eval.augment=faults"])
        for cmd in todo:
            print(" ".join(cmd), flush=True)
            if not dry_run:
                with open(d / "stdout.log", "a") as log:
                    failed += _call(cmd, log) != 0
    return failed


NETX_ROW = "far_variable_sd_netx"


def run_netx_check(out: Path, suite: str, dry_run: bool, episodes: int = 200) -> int:
    """Export the netx row's policy and check the simulator on its episodes (``netx_check.json``)."""
    d = out / suite / NETX_ROW / "s0"
    if not (d / "eval.json").is_file() or (d / "netx_check.json").is_file():
        return 0
    cmd = [sys.executable, "-m", "armnet_rl.export", f"run={d}", "format=netx", f"check={episodes}"]
    print(" ".join(cmd), flush=True)
    if dry_run:
        return 0
    with open(d / "stdout.log", "a") as log:
        return int(_call(cmd, log) != 0)


def netx_text(out: Path, suite: str) -> list[str]:
    f = out / suite / NETX_ROW / "s0" / "netx_check.json"
    if not f.is_file():
        return []
    c = json.loads(f.read_text())
    return [f"Export to Lava-DL netx (`python -m armnet_rl.export run=... format=netx check={c['episodes']}`, row "
            f"{NETX_ROW}, seed 0): on {c['episodes']} greedy episodes ({c['steps']} steps) of the trained policy "
            f"the numpy fixed-point simulator of the exported file took the PyTorch model's action on "
            f"{c['agreement']:.2%} of the steps (max |dQ| {c['max_abs_q_diff']:.3g}, median {c['median_abs_q_diff']:.3g}, "
            f"|Q| up to {c['max_abs_q']:.3g}); states need {c['peak_state_bits']} bits.", ""]


def _fmt(x, spec: str) -> str:
    return "" if x is None else format(x, spec)


def robot_table(out: Path, suite: str) -> str:
    lines = []
    for name, trained in ROBOT_ROWS.items():
        d = out / suite / name / "s0"
        ev, rp = d / "eval.json", d / "robot_protocol.json"
        faulty = sorted(d.glob("eval_*_faults.json"))
        if not (ev.is_file() and rp.is_file() and faulty):
            continue
        clean, noisy, robot = (json.loads(f.read_text()) for f in (ev, faulty[0], rp))
        lines.append(f"| {trained} | {clean['success_rate']:.2%} | {noisy['success_rate']:.2%} | "
                     f"{robot['clean']['mean_final_distance_cm']:.2f} | {robot['with_faults']['mean_final_distance_cm']:.2f} | "
                     f"{_fmt(robot.get('mean_reach_limit_cm'), '.2f')} |")
    if not lines:
        return ""
    head = ("| sigma-delta, variable mode, trained with | grid centred, clean camera | grid centred, camera faults | "
            "robot protocol (cm), clean | robot protocol (cm), faults + sway | best reachable in 10 steps (cm) |")
    return "\n".join([head, "|" + "---|" * 6, *lines]) + "\n"


# ---------------------------------------------------------------------- the table
def _results(out: Path, suite: str, row: Row, seeds) -> list[dict]:
    found = []
    for seed in seeds or row.seeds:
        f = run_dir(out, suite, row, seed) / "eval.json"
        if f.is_file():
            found.append(json.loads(f.read_text()) | {"_dir": str(f.parent)})
    return found


def _spread(values: list[float], fmt: str, scale: float = 1.0) -> str:
    if not values:
        return "not run"
    m = statistics.fmean(values) * scale
    if len(values) == 1:
        return format(m, fmt)
    return f"{format(m, fmt)} ± {format(statistics.stdev(values) * scale, fmt)}"


def _mean(results: list[dict], key: str) -> float | None:
    values = [r[key] for r in results if r.get(key) is not None]
    return statistics.fmean(values) if values else None


def _resumed(result: dict) -> bool:
    log = Path(result["_dir"]) / "stdout.log"
    return log.is_file() and "resuming " in log.read_text(errors="replace")


def _time_to(results: list[dict], rate: float) -> str:
    """Training minutes until the validation success first reached ``rate``, per seed."""
    out = []
    for r in results:
        with open(Path(r["_dir"]) / "metrics.csv", newline="") as f:
            hit = [float(x["time_s"]) / 60 for x in csv.DictReader(f) if x.get("success_rate") and float(x["success_rate"]) >= rate]
        out.append(f"{hit[0]:.1f}" if hit else "never")
    return ", ".join(out)


def _k(x: float | None) -> str:
    return "" if x is None else f"{x / 1000:,.0f}k"


def _machine() -> str:
    torch_version = importlib.metadata.version("torch")
    return (f"{cpu_name()}, {cores()} cores, {platform.system()} {platform.release()}, Python {platform.python_version()}, "
            f"torch {torch_version}")


def _commit() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
        # What this command writes itself (the results and the README's block) does not count.
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!results", ":!README.md"],
                               cwd=ROOT, capture_output=True, text=True).stdout.strip()
        return rev + (" (with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _run_commits(stats: list[dict]) -> set[str]:
    found = set()
    for s in stats:
        for r in s["results"]:
            f = Path(r["_dir"]) / "commit.txt"
            found.update(f.read_text().split("\n") if f.is_file() else ["unknown"])
    found.discard("")
    return found


def table(suite: str, rows: list[Row], out: Path, seeds=None) -> tuple[str, list[dict]]:
    """The Markdown table of ``suite`` and the per-row figures it was made from."""
    head = ("| setting | seeds | starts | frames | centred | mean error (cm) | lattice limit (cm) | paper | "
            "train time (min) | to 99% (min) | synops / decision | first frame | later frames | ANN MACs |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    stats = []
    for row in rows:
        ok = _results(out, suite, row, seeds)
        sr = [r["success_rate"] for r in ok]
        err = [r["mean_error_cm"] for r in ok]
        lim = [r["lattice_limit_cm"] for r in ok]
        # A resumed run's train_time_s: its last segment only where the checkpoint had no clock
        # (before its "clock" entry), and its segments may have run on other machines: leave it out.
        t = [r.get("train_time_s", 0.0) / 60 for r in ok if not _resumed(r)]
        paper = "" if row.paper is None else f"{row.paper[0]:.1%}, {row.paper[1]} cm"
        first = ok[0] if ok else {}
        sd = first.get("model") == "sigma_delta"
        syn = [r.get("synops_exact_per_decision") for r in ok] if sd else []
        cells = [
            row.label, ", ".join(str(r["seed"]) for r in ok) or "-", str(first.get("n_starts", "")),
            f"{first.get('frames', 0):,}" if ok else "", _spread(sr, ".2f", 100) + ("%" if ok else ""),
            _spread(err, ".2f"), _spread(lim, ".2f") if ok else "", paper,
            (_spread(t, ".1f") if t else "") + (" (resumed: " + ", ".join(str(r["seed"]) for r in ok if _resumed(r)) + ")"
                                                 if any(_resumed(r) for r in ok) else ""),
            _time_to(ok, 0.99),
            _k(statistics.fmean(syn)) if syn else ("= MACs" if ok else ""),
            _k(_mean(ok, "synops_exact_per_first_frame")) if sd else "",
            _k(_mean(ok, "synops_exact_per_later_frame")) if sd else "",
            _k(first.get("ann_macs_per_decision")),
        ]
        lines.append("| " + " | ".join(cells) + " |")
        stats.append({"row": row, "results": ok})
    return "\n".join(lines) + "\n", stats


def views_table(stats: list[dict]) -> str:
    """Rows evaluated at several view sides (``eval.views_cm``): one line per row and view."""
    lines = []
    for s in stats:
        for r in s["results"]:
            for view, v in r.get("by_view", {}).items():
                lines.append(f"| {s['row'].name} | {r['seed']} | {view} | {v['step_cm']:g} | {v['n_starts']} | "
                             f"{v['success_rate']:.2%} | {v['mean_error_cm']:.2f} | {v['lattice_limit_cm']:.2f} |")
    if not lines:
        return ""
    head = "| row | seed | view (cm) | step (cm) | starts | centred | mean error (cm) | lattice limit (cm) |"
    return "\n".join([head, "|" + "---|" * 8, *lines]) + "\n"


def panels_table(stats: list[dict]) -> str:
    """Rows evaluated on held-out panels (``eval.panels``): centred and mean error on each, per run."""
    runs = [(s["row"], r) for s in stats for r in s["results"] if r.get("by_panel")]
    if not runs:
        return ""
    names = list(dict.fromkeys(k for _, r in runs for k in r["by_panel"]))
    head = "| row | trained on | seed | own grid | " + " | ".join(names) + " |"
    lines = [head, "|" + "---|" * (4 + len(names))]
    for row, r in runs:
        cells = [f"{r['by_panel'][n]['success_rate']:.2%}, {r['by_panel'][n]['mean_error_cm']:.2f} cm"
                 if n in r["by_panel"] else "" for n in names]
        trained = _ranges(r.get("train_panels") or [r["scene"].removeprefix("builtin-")])
        lines.append(f"| {row.name} | {trained} | {r['seed']} | {r['success_rate']:.2%}, {r['mean_error_cm']:.2f} cm | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _ranges(names: list[str]) -> str:
    """``["plain-0", "plain-1", "plain-2", "hard-5"]`` -> ``"plain-0:3, hard-5"`` (the config's own syntax);
    a bare seed (a run's own plain panel) is ``plain-<seed>``."""
    runs: list[list] = []
    for name in names:
        style, _, seed = name.rpartition("-")
        style, seed = style or "plain", int(seed)
        if runs and runs[-1][0] == style and runs[-1][2] == seed:
            runs[-1][2] = seed + 1
        else:
            runs.append([style, seed, seed + 1])
    return ", ".join(f"{st}-{a}" if b == a + 1 else f"{st}-{a}:{b}" for st, a, b in runs)


def pareto_figure(stats: list[dict], path: Path) -> Path | None:
    """Grid centred against synops per decision (first frames included), one point per run, with
    the ANN's MACs and a tenth of them as lines: the accuracy-cost curve. None (and no file)
    without a sigma-delta run."""
    fig = _pareto(stats)
    if fig is None:
        return None
    save_figure(fig, path, dpi=100)
    return path


def _pareto(stats: list[dict]) -> Figure | None:
    rows = [(s["row"], [r for r in s["results"] if r.get("model") == "sigma_delta"]) for s in stats]
    rows = [(row, runs) for row, runs in rows if runs]
    if not rows:
        return None
    macs = rows[0][1][0]["ann_macs_per_decision"]
    fig = Figure(figsize=(6.4, 4))
    ax = fig.subplots()
    # One colour and marker per row, its seeds together: ten colours times three markers stay apart.
    for i, (row, runs) in enumerate(rows):
        seeds = ",".join(str(r["seed"]) for r in runs)
        ax.scatter([r["synops_exact_per_decision"] for r in runs], [100 * r["success_rate"] for r in runs],
                   color=f"C{i % 10}", marker="os^"[i // 10 % 3], label=f"{row.name} s{seeds}")
    ax.axvline(macs, color="black", ls="--", lw=1, label=f"ANN MACs ({macs / 1e3:,.0f}k)")
    ax.axvline(macs / 10, color="grey", ls=":", lw=1, label="a tenth of them")
    ax.set_xscale("log")
    ax.set_xlabel("synaptic operations per decision (exact, first frames included)")
    ax.set_ylabel("grid centred (%)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def layers_table(stats: list[dict]) -> str:
    """Exact synops per decision by receiving layer (``layers`` of eval.json; ``*_fill``: rebuilding
    the revealed outputs' sums after a move), per sigma-delta run."""
    runs = [(s["row"], r) for s in stats for r in s["results"] if r.get("layers")]
    if not runs:
        return ""
    names = list(dict.fromkeys(n for _, r in runs for n in r["layers"]))
    lines = ["| row | seed | " + " | ".join(names) + " | total |", "|" + "---|" * (len(names) + 3)]
    for row, r in runs:
        cells = [_k(r["layers"][n]["synops_exact"]) if n in r["layers"] else "" for n in names]
        lines.append(f"| {row.name} | {r['seed']} | " + " | ".join(cells) + f" | {_k(r['synops_exact_per_decision'])} |")
    return "\n".join(lines) + "\n"


def gap_table(stats: list[dict]) -> str:
    """The learner's gap against the acting policy (``learner_gap`` of eval.json), per run."""
    head = ("| row | seed | window | steps | same action | mean / max abs dQ | steps past the window | "
            "same action there | mean / max abs dQ there |")
    lines = [head, "|" + "---|" * 9]
    for s in stats:
        for r in s["results"]:
            g = r.get("learner_gap")
            if not g:
                continue
            there = (f"{g['beyond_window_same_action']:.1%} | {g['beyond_window_mean_abs_dq']:.3f} / "
                     f"{g['beyond_window_max_abs_dq']:.3f}") if g["beyond_window_steps"] else "- | -"
            lines.append(f"| {s['row'].name} | {r['seed']} | {g['window'] or 'stored state'} | {g['steps']} | {g['same_action']:.1%} | "
                         f"{g['mean_abs_dq']:.3f} / {g['max_abs_dq']:.3f} | {g['beyond_window_steps']} | {there} |")
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def families_figure(path: Path, seeds=(8, 9)) -> Path:
    """The families of the built-in panel side by side (held-out seeds, resampled to 20 px/cm
    as the suite reads them), the target marked: what ``eval.panels`` of the panels suite evaluates on."""
    names = [(style, k) for style in STYLES for k in seeds]
    fig = Figure(figsize=(4.2 * len(seeds), 3.4 * len(STYLES)))
    axes = fig.subplots(len(STYLES), len(seeds), squeeze=False).ravel()
    for ax, (style, k) in zip(axes, names):
        scene = builtin_panel(seed=k, style=style).rescaled(20.0)
        ax.imshow(scene.image)
        ax.plot(*scene.target_px, marker="*", markersize=14, color="gold", markeredgecolor="black")
        ax.set_title(f"{style}-{k}", fontsize=10)
        ax.axis("off")
    fig.tight_layout()
    return save_figure(fig, path, dpi=80)


def learning_curves(stats: list[dict], path: Path) -> Path | None:
    """Validation success rate vs frames of every run, one panel per row."""
    with_runs = [s for s in stats if s["results"] and not s["row"].same_as]
    if not with_runs:
        return None
    fig = Figure(figsize=(3.2 * len(with_runs), 2.8))
    axes = fig.subplots(1, len(with_runs), squeeze=False, sharey=True)
    for ax, s in zip(axes[0], with_runs):
        for r in s["results"]:
            with open(Path(r["_dir"]) / "metrics.csv", newline="") as f:
                pts = [(int(x["frames"]), float(x["success_rate"])) for x in csv.DictReader(f) if x.get("success_rate")]
            if pts:
                ax.plot(*zip(*pts), marker=".", label=f"seed {r['seed']}")
        ax.set_title(s["row"].name, fontsize=9)
        ax.set_xlabel("frames")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("validation centred")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    return path


def write_results(suite: str, rows: list[Row], out: Path, results_dir: Path, seeds=None, wall_s: float | None = None,
                  readme: Path | None = ROOT / "README.md") -> Path:
    """Write ``results/<suite>.md`` and its figures; put the table into ``readme`` between markers."""
    figures = results_dir / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    md_table, stats = table(suite, rows, out, seeds)
    fig_lines = []
    for s in stats:
        if s["results"] and not s["row"].same_as:
            src = Path(s["results"][0]["_dir"]) / "final_positions.png"
            if src.is_file():
                dst = figures / f"{suite}_{s['row'].name}_final_positions.png"
                copy_file(src, dst)
                fig_lines.append(f"![{s['row'].label}](figures/{dst.name})")
    curves = learning_curves(stats, figures / f"{suite}_learning_curves.png")
    pareto = pareto_figure(stats, figures / f"{suite}_pareto.png") if suite == "sparsity" else None
    total_train = sum(r.get("train_time_s", 0.0) for s in stats if not s["row"].same_as for r in s["results"])
    seeds_used = sorted({r["seed"] for s in stats for r in s["results"]})
    text = [
        f"# Results: {suite}",
        "",
        f"Written by `python -m armnet_rl.lab.experiments {suite}` on {time.strftime('%Y-%m-%d %H:%M %Z')}.",
        "",
        f"- Machine: {_machine()}",
        f"- Commit: {_commit()} (table); runs: {', '.join(sorted(_run_commits(stats))) or 'unknown'}",
        f"- Seeds: {', '.join(map(str, seeds_used)) or 'none yet'}; training time of all runs together: "
        f"{total_train / 3600:.2f} h" + (f"; this command ran {wall_s / 60:.0f} min" if wall_s else ""),
        "- Scene: the built-in panel, except the photo rows; every run is evaluated greedily on the full grid of "
        "starts of its view (1 cm apart; 78 x 64 for the close view).",
        "- Centred and mean error: mean ± standard deviation over seeds. The lattice limit is the best mean "
        "error the step size allows (the distance from the target to the nearest point of each start's lattice, "
        "averaged over the grid).",
        "- Synaptic operations per decision (exact: events of both signs x fan-out) of the sigma-delta network; "
        "a fixed-mode decision runs 5 frames from the zero state, a variable-mode decision one frame with the "
        "state carried. The ANN's MACs are per frame, and a decision is one frame.",
        "- Train time: wall-clock minutes of training (periodic validations and checkpoints included, the final "
        "grid evaluation not), with two runs sharing the 2 cores, one torch thread each (`jobs=2 threads=1`) (a seed marked resumed was "
        "cut off and resumed from its last checkpoint; its time is left out); 'to 99%': minutes until the periodic "
        "validation (256 random starts) first reached 99%, per seed.",
        "- The ANN's variable-mode row reports the fixed-mode ANN runs: an ANN decision sees only the newest "
        "frame in both modes, so the two rows are the same network, trained and evaluated on the same frames "
        "(separate runs of both gave the same figures per seed).",
        "",
        md_table,
    ]
    robot = robot_table(out, suite)
    if robot:
        text += ["On the robot (simulated): the far-view grid evaluated with the simulated camera faults "
                 "(`evaluate.py eval.augment=faults`), and the robot protocol of `python -m armnet_rl.deploy` "
                 "(8 starts near the panel's edges, at most 10 steps, mean final distance; paper: 3.4 cm on the "
                 "real robot), with a clean camera and with camera faults plus arm sway and drift. The starts are 8 cm "
                 "in from the edges, and the target is further than 10 moves from some of them: the last column is "
                 "the best mean final distance any policy could reach in 10 moves.", "", robot]
    text += netx_text(out, suite)
    by_view = views_table(stats)
    if by_view:
        text += ["One policy for all distances: the varying-distance rows on the grid at single view sides.", "",
                 by_view]
    by_panel = panels_table(stats)
    if by_panel:
        families = families_figure(figures / f"{suite}_families.png")
        fig_lines.insert(0, f"![the families, held-out seeds 8 and 9; the star is the target](figures/{families.name})")
        text += [_PANELS_NOTE, "", by_panel]
    if pareto:
        fig_lines.insert(0, f"![accuracy against cost](figures/{pareto.name})")
        text += ["Synaptic operations per decision by the layer that receives them:", "", layers_table(stats),
                 "The learner's gap (`learner_gap` in eval.json): its Q (re-run on the stored window, or one step from "
                 "the stored state) against the Q the policy acted with, over 200 greedy grid episodes:", "",
                 gap_table(stats), ""]
    if curves:
        text += [f"![learning curves](figures/{curves.name})", ""]
    text += fig_lines
    path = results_dir / f"{suite}.md"
    write_text(path, "\n".join(text) + "\n")
    if readme is not None and readme.is_file():
        extra = ["Camera faults and the robot protocol (simulated), sigma-delta ArmNet in variable mode:", "", robot] if robot else []
        extra += [_PANELS_NOTE, "", by_panel] if by_panel else []
        _into_readme(readme, suite, md_table, fig_lines[:1], extra)
    return path


_PANELS_NOTE = ("Held-out panels: each run on the full grid of panels it did not train on (centred, mean error; "
                "`by_panel` in eval.json). The own grid is the run's `env.scene.seed` panel (hard-0 for the row "
                "trained on hard panels); every panel is read at 20 px/cm.")


def _into_readme(readme: Path, suite: str, md_table: str, figures: list[str], extra: list[str] = ()) -> None:
    start, end = f"<!-- results:{suite}:start -->", f"<!-- results:{suite}:end -->"
    text = readme.read_text()
    if start not in text or end not in text:
        return
    figs = [f.replace("](figures/", "](results/figures/") for f in figures]
    block = "\n".join([start, "", md_table, *extra, *figs, "", end])
    before, rest = text.split(start, 1)
    _, after = rest.split(end, 1)
    write_text(readme, before + block + after)


# ---------------------------------------------------------------------- command line
OPTIONS = {
    "only": Option(None, "rows to run, comma-separated (default: all)", kind=list),
    "seeds": Option(None, "comma-separated, e.g. 0,1,2 (default: each row's); with only_table=true the table's too",
                    kind=list),
    "out": Option(ROOT / "outputs" / "experiments", "where the runs go", kind=Path),
    "results": Option(ROOT / "results", "where the table and figures go", kind=Path),
    "jobs": Option(1, "runs trained at the same time (the results: 2 on 2 cores)", minimum=1),
    "threads": Option(1, "torch threads per run (0: torch's default)", minimum=0),
    "table_only": Option(False, "do not train; rewrite the table from the runs"),
    "dry_run": Option(False, "print the train.py commands and stop"),
    "readme": Option(ROOT / "README.md", "the README whose results block to rewrite", kind=Path),
    "no_readme": Option(False, "leave the README as it is"),
    "only_table": Option(False, "the table lists only the rows of only= (give it its own results= folder and no_readme=true)"),
    "ship": Option(None, "ROW,DEST: copy ROW's seed-0 policy (config, best.pt, eval.json; no buffer) to DEST, "
                         "e.g. pretrained/NAME", kind=list),
}
USAGE = f"python -m armnet_rl.lab.experiments {{{','.join(sorted(SUITES))}}}"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    with exit_on_user_error():
        if argv and argv[0] in ("-h", "--help"):
            print(__doc__.splitlines()[0] + "\n")
            parse(USAGE, ["--help"], OPTIONS)
        if not argv or argv[0] not in SUITES:
            got = repr(argv[0]) if argv else "missing"
            raise ConfigError(f"the suite is {got}: expected one of {', '.join(sorted(SUITES))} first (--help)")
        suite, args = argv[0], parse(f"python -m armnet_rl.lab.experiments {argv[0]}", argv[1:], OPTIONS)
        try:
            args.seeds = tuple(int(x) for x in args.seeds) if args.seeds else None
        except ValueError:
            raise ConfigError(f"seeds={','.join(args.seeds)!r} is not valid: expected comma-separated integers") from None
        rows = SUITES[suite]
        names = {r.name for r in rows}
        unknown = [n for n in (args.only or []) + (args.ship or [])[:1] if n not in names]
        if unknown:
            raise ConfigError(f"unknown row {unknown[0]!r} of suite {suite!r}: expected some of {', '.join(sorted(names))}")
        if args.ship and len(args.ship) != 2:
            raise ConfigError(f"ship={','.join(args.ship)!r} is not valid: expected ROW,DEST")
        if args.only_table and (not args.only or not args.no_readme):
            raise ConfigError("only_table=true needs only=ROWS and no_readme=true (the README's table lists every row)")
    if args.ship:
        name, dest = args.ship
        row = next(r for r in rows if r.name == name)
        print(f"shipped {ship_policy(run_dir(args.out, suite, row, (args.seeds or row.seeds)[0]), Path(dest))}")
        return 0
    if args.only:
        rows = [r for r in rows if r.name in args.only]
    t0 = time.time()
    failed = 0 if args.table_only else run_missing(suite, rows, args.seeds, args.out, args.dry_run,
                                                   args.jobs, args.threads or None)
    if not args.table_only:
        failed += run_robot(args.out, suite, args.dry_run)
        failed += run_netx_check(args.out, suite, args.dry_run)
    if args.dry_run:
        return 0
    # A table of the named rows tables the seeds asked for; the whole suite's (the README's) each
    # row's own, whatever seeds this call trained.
    path = write_results(suite, rows if args.only_table else SUITES[suite], args.out, args.results,
                         args.seeds if args.only_table else None, time.time() - t0,
                         None if args.no_readme else args.readme)
    print(f"wrote {path}")
    if failed:
        print(f"error: {failed} run(s) failed; see stdout.log in their directories", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
