"""A training run: build the parts from the config, collect, learn, evaluate, checkpoint.

``run(cfg, run_dir)`` is what ``python train.py`` calls. The loop is short on purpose; each
part comes from a factory in :mod:`armnet_rl.agent`, one optimisation is ``Agent.update``.

A run directory holds ``metrics.csv`` (one row per collector batch, :mod:`armnet_rl.metrics`),
``checkpoints/last.pt`` with the replay buffer beside it (:mod:`armnet_rl.checkpoints`; the buffer
is deleted once the run has finished, unless ``train.keep_replay``), ``eval.json`` and
``final_positions.png``; every file is written atomically (:mod:`armnet_rl.files`).
``resume=true`` with ``hydra.run.dir=<run dir>`` continues from ``last.pt`` with the run's saved
config; on the CPU it gives the same numbers as an uninterrupted run, to the frame.
"""
from __future__ import annotations

import contextlib
import json
import logging
import random
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from . import agent as A
from .camera import Camera
from .checkpoints import drop_replay, load_checkpoint, restore, save_checkpoint
from .config import panels, validate
from .task import grid_starts
from .errors import ConfigError, DivergedError
from .evaluation import eval_summary, evaluate, evaluate_panels, evaluate_views, learner_gap, plot_final_positions, select_starts
from .files import save_torch, save_yaml, write_json
from .metrics import Metrics, batch_metrics

__all__ = ["run", "build", "collect", "Parts"]

# Under train.py, Hydra sends these to the run's train.log and to stderr (conf/config.yaml).
log = logging.getLogger(__name__)


@dataclass
class Parts:
    cfg: object
    scene: object
    env: object
    actor: object
    qnet: object
    egreedy: object
    collector: object
    agent: A.Agent
    curriculum: A.CoarseFirst | None = None  # exploration.coarse_frames' mask (collect sets its frames)
    # The weights that did best on the validation starts so far: {"frames", "success_rate",
    # "mean_error_cm", "model"}; None before the first periodic evaluation.
    best: dict | None = None
    # The periodic validation's panels ([scene] unless eval.validation_panels names others).
    validation_scenes: list = field(default_factory=list)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def build(cfg, run_dir: Path) -> Parts:
    """All parts of a run, from its config."""
    seed_everything(cfg.seed)
    scene = A.make_scene(cfg.env.scene)
    train_scenes = A.make_train_scenes(cfg.env.scene, scene)
    env = A.make_train_env(cfg, train_scenes, seed=cfg.seed)
    curriculum = A.make_curriculum(cfg.exploration, env.action_spec.shape[-1])
    actor, qnet = A.make_actor(cfg, env.action_spec, curriculum=curriculum)
    policy, egreedy = A.make_exploration(cfg.exploration, actor, env.action_spec, A.run_scenario(cfg.env).stop_index,
                                         masked=curriculum is not None)
    collector = A.make_collector(cfg, env, policy)
    value = A.make_value_network(cfg, qnet, env.action_spec, curriculum)
    loss, target = A.make_loss(cfg.loss, value)
    optim = A.make_optimizer(cfg.optim, loss)
    frames, states = A.make_frame_store(cfg, run_dir), A.make_state_store(cfg, run_dir)
    buffer = A.make_replay_buffer(cfg, frames, run_dir, states)
    agent = A.Agent(cfg, loss, target, optim, buffer, frames, qnet, A.buffer_exclude_keys(cfg, qnet), states=states,
                    average=A.make_weight_average(cfg.eval.ema_decay, qnet), multistep=A.make_multistep(cfg.loss))
    return Parts(cfg, scene, env, actor, qnet, egreedy, collector, agent, curriculum,
                 validation_scenes=A.make_validation_scenes(cfg, scene, train_scenes))


def collect(p: Parts, it, frames: int):
    """The next collector batch (``frames``: collected before it). Some policies also act during
    the warm-up (the first ``collector.init_random_frames``; ``agent.acts_in_warm_up``), with eps
    forced to 1: their actions are random, a state follows the episodes (see ``agent.make_collector``).
    The curriculum's mask follows ``frames``, for this batch and the updates after it."""
    if p.curriculum is not None:
        p.curriculum.set_frames(frames)
    if not (A.acts_in_warm_up(p.cfg) and frames < p.cfg.collector.init_random_frames):
        return next(it)
    annealed = p.egreedy.eps.clone()
    p.egreedy.eps.fill_(1.0)
    try:
        return next(it)
    finally:
        p.egreedy.eps.copy_(annealed)


# ---------------------------------------------------------------------- the run
class _Stop:
    """SIGINT/SIGTERM ask the loop to stop at the end of the current batch."""

    def __init__(self):
        self.signal = None

    def __call__(self, signum, frame):
        self.signal = signum

    def install(self):
        self._old = {s: signal.signal(s, self) for s in (signal.SIGINT, signal.SIGTERM)}

    def uninstall(self):
        for s, h in self._old.items():
            signal.signal(s, h)


def run(cfg, run_dir: str | Path, interrupt_at: int | None = None) -> dict:
    """Train as ``cfg`` says, writing into ``run_dir``; returns the final evaluation (or {} if stopped).

    ``interrupt_at``: behave as if SIGTERM arrived once that many frames are collected
    (checkpoint, then return {}), for testing that a resume continues exactly.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    payload = None
    if cfg.resume:
        payload = load_checkpoint(run_dir / "checkpoints" / "last.pt")
        # The run goes on with the config it was started with (Hydra has just written the
        # newly composed one into .hydra/: put the effective one back).
        cfg = OmegaConf.merge(cfg, payload["config"])
        cfg.resume = True
        if (run_dir / ".hydra").is_dir():
            save_yaml(cfg, run_dir / ".hydra" / "config.yaml")
        if payload["frames"] >= cfg.train.frames and (run_dir / "eval.json").is_file():
            # A finished run (a Slurm job requeued after its end, say): its result stands.
            log.info(f"{run_dir} finished at frame {payload['frames']}: its eval.json stands "
                     f"(python evaluate.py run={run_dir} evaluates it again)")
            if not cfg.train.keep_replay:
                drop_replay(run_dir)
            return json.loads((run_dir / "eval.json").read_text())
    validate(cfg)
    if cfg.model.motion_compensation and A.move_px(cfg.env) % 4:
        raise ConfigError(f"model.motion_compensation=true needs a move of a multiple of 4 px of the {cfg.env.obs_size} px "
                          f"view: env.step_cm={A.run_scenario(cfg.env).step_cm} gives {A.move_px(cfg.env)} px")
    p = build(cfg, run_dir)
    for v in cfg.eval.views_cm:
        Camera(p.scene, v, out_size=cfg.env.obs_size)  # a view that does not fit fails now, not after training
    frames = restore(p, payload, run_dir) if payload else 0
    if payload:
        log.info(f"resuming {run_dir} at frame {frames}")
    else:
        log.info(f"training {cfg.model.kind}/{cfg.seq.mode}/{cfg.env.scenario} for {cfg.train.frames} frames in {run_dir}")
    metrics = Metrics(cfg, run_dir, frames if payload else None)
    budget = cfg.train.frames
    n_updates = A.updates_per_batch(cfg)
    validation = validation_set(p, cfg)
    next_eval = _next_multiple(frames, cfg.eval.every_frames)
    next_ckpt = _next_multiple(frames, cfg.train.checkpoint_every_frames)
    stop = _Stop()
    stop.install()
    pbar = _progress(cfg, budget, frames)
    # The clocks go on from the checkpoint's, so that a resumed run reports its whole time (the
    # work lost after the last checkpoint, redone, counts once).
    clock = payload.get("clock", {}) if payload else {}
    t0 = time.perf_counter() - clock.get("time_s", 0.0)
    validation_s = clock.get("validation_s", 0.0)  # time spent in the periodic evaluations, kept out of "train_s"
    last = {}
    # Log lines go above the progress bar instead of through it.
    with logging_redirect_tqdm() if pbar is not None else contextlib.nullcontext():
        try:
            it = iter(p.collector)
            while frames < budget and stop.signal is None:
                data = collect(p, it, frames)
                n = data.numel()
                frames += n
                p.egreedy.step(n)
                p.agent.store(data)
                row = {"frames": frames, "epsilon": float(p.egreedy.eps)}
                row.update(batch_metrics(data))
                if frames >= cfg.collector.init_random_frames and len(p.agent.buffer) >= cfg.buffer.batch_size:
                    row["beta"] = p.agent.anneal_beta(frames)
                    row["lr"] = p.agent.anneal_lr(frames)
                    # The learner's synops are logged from the batch's last update: a sample is enough.
                    steps = [p.agent.update(measure=i == n_updates - 1) for i in range(n_updates)]
                    row["loss"] = float(np.mean([s["loss"] for s in steps]))
                    row["train_synops_per_frame"] = steps[-1]["synops_per_frame"]
                    if not np.isfinite(row.get("mean_q", 0.0)):
                        raise DivergedError(f"non-finite Q-values at frame {frames}")
                row["updates"] = p.agent.updates
                row["time_s"] = time.perf_counter() - t0
                row["train_s"] = row["time_s"] - validation_s
                if cfg.eval.every_frames and frames >= next_eval:
                    next_eval = _next_multiple(frames, cfg.eval.every_frames)
                    t_eval = time.perf_counter()
                    with p.agent.evaluation_weights():
                        res = validate_on(cfg, p, validation)
                        keep_if_best(p, res, frames)
                    validation_s += time.perf_counter() - t_eval
                    row.update(success_rate=res["success_rate"], mean_final_distance_cm=res["mean_error_cm"],
                               event_rate=res["event_rate"], synops_per_decision=res["synops_exact_per_decision"])
                    last = res
                    where = f" on {len(validation)} panels" if len(validation) > 1 else ""
                    log.info(f"frame {frames}: {res['success_rate']:.1%} of {res['n_starts']} validation starts{where} centred, "
                             f"mean error {res['mean_error_cm']:.2f} cm")
                metrics.log(row)
                if interrupt_at is not None and frames >= interrupt_at:
                    stop.signal = signal.SIGTERM
                if frames >= next_ckpt or frames >= budget or stop.signal is not None:
                    next_ckpt = _next_multiple(frames, cfg.train.checkpoint_every_frames)
                    save_checkpoint(p, run_dir, frames,
                                    clock={"time_s": time.perf_counter() - t0, "validation_s": validation_s})
                if pbar is not None:
                    pbar.update(n)
                    pbar.set_postfix(eps=f"{p.egreedy.eps.item():.2f}",
                                     success=f"{last.get('success_rate', float('nan')):.2f}", refresh=False)
        finally:
            stop.uninstall()
            if pbar is not None:
                pbar.close()
            p.collector.shutdown()
    if stop.signal is not None:
        name = signal.Signals(stop.signal).name
        log.warning(f"stopped by {name} at frame {frames}; checkpoint written. Resume with: "
                    f"python train.py resume=true hydra.run.dir={run_dir}")
        return {}
    summary = finish(cfg, p, run_dir, frames, time.perf_counter() - t0)
    if not cfg.train.keep_replay:
        drop_replay(run_dir)  # a finished run does not resume: its replay is gigabytes of nothing
    return summary


def validation_starts(p: Parts, cfg) -> np.ndarray:
    """The periodic evaluation's starts on the run's own panel (``p.scene``): uniform over the
    panel, fixed by the seed, off the grid.

    Model selection on them does not look at the grid that the final evaluation reports on.
    """
    return _uniform_starts(p.scene, cfg.eval.periodic_starts, np.random.default_rng([cfg.seed, 12345]))


def _uniform_starts(scene, n: int, rng: np.random.Generator) -> np.ndarray:
    w, h = scene.size_px
    starts = np.floor(rng.uniform((0, 0), (w, h), (n, 2))) + 0.5
    # A draw in the last pixel would lie half a px off the panel (x = w - 0.5 > w - 1, see
    # PanelTask.on_panel): half a px inwards instead. The other draws stay as they were.
    return np.minimum(starts, np.array([w, h], dtype=np.float64) - 1.5)


def validation_set(p: Parts, cfg) -> list[tuple[object, np.ndarray]]:
    """``[(scene, starts [n, 2] px)]``: the periodic validation's panels (``p.validation_scenes``)
    and their starts, ``eval.periodic_starts`` split evenly among them (the first panels take one
    more where it does not divide), each panel's drawn from a stream of its own."""
    scenes = p.validation_scenes or [p.scene]
    if len(scenes) == 1 and scenes[0] is p.scene:
        return [(p.scene, validation_starts(p, cfg))]
    k, n = len(scenes), cfg.eval.periodic_starts
    return [(scene, _uniform_starts(scene, n // k + (i < n % k), np.random.default_rng([cfg.seed, 12345, i])))
            for i, scene in enumerate(scenes)]


def validate_on(cfg, p: Parts, validation: list) -> dict:
    """The periodic evaluation over ``validation`` (:func:`validation_set`): one panel's
    :func:`evaluate` result, or the start-weighted mean of its rates and errors over several."""
    results = [evaluate(cfg, p.actor, p.qnet, scene, starts) for scene, starts in validation]
    if len(results) == 1:
        return results[0]
    n = np.array([r["n_starts"] for r in results], dtype=np.float64)
    mean = {k: float(np.dot(n, [r[k] for r in results]) / n.sum())
            for k in ("success_rate", "mean_error_cm", "event_rate", "synops_exact_per_decision")}
    return {**mean, "n_starts": int(n.sum())}


def keep_if_best(p: Parts, res: dict, frames: int) -> None:
    """Remember the weights (those evaluated: the moving average with ``eval.ema_decay``) if
    they beat the best validation result (success, then error). Not while the curriculum holds
    the fine moves back: the weights kept are played with every action."""
    if p.curriculum is not None and not p.curriculum.open:
        return
    score = (res["success_rate"], -res["mean_error_cm"])
    if p.best is None or score > (p.best["success_rate"], -p.best["mean_error_cm"]):
        p.best = {"frames": frames, "success_rate": res["success_rate"], "mean_error_cm": res["mean_error_cm"],
                  "model": {k: v.detach().clone() for k, v in p.qnet.net.state_dict().items()}}


def finish(cfg, p: Parts, run_dir: Path, frames: int, train_time_s: float) -> dict:
    """The final evaluation over the grid: ``eval.json`` and ``final_positions.png``.

    With ``eval.select_best`` it evaluates the weights that did best on the validation starts
    (the network is left with them, and ``checkpoints/best.pt`` holds them).
    """
    scenario = A.run_scenario(cfg.env)
    starts = select_starts(grid_starts(p.scene, scenario), cfg.eval.starts)
    selected = {"frames": int(frames), "rule": "last"}
    if p.agent.average is not None:
        # The last weights' moving average is what "last" means then (last.pt holds it too).
        p.qnet.net.load_state_dict(p.agent.average.module.state_dict())
        selected["rule"] = "last, moving average"
        selected["ema_decay"] = float(cfg.eval.ema_decay)
    if cfg.eval.select_best and p.best is not None:
        p.qnet.net.load_state_dict(p.best["model"])
        selected = {**selected, "frames": int(p.best["frames"]), "rule": "best on validation starts",
                    "validation_success_rate": p.best["success_rate"],
                    "validation_mean_error_cm": p.best["mean_error_cm"]}
        save_torch({"model": p.best["model"], **selected, "model_kind": str(cfg.model.kind)},
                   run_dir / "checkpoints" / "best.pt")
    t0 = time.perf_counter()
    res = evaluate(cfg, p.actor, p.qnet, p.scene, starts)
    summary = eval_summary(cfg, res, frames)
    summary["selected"] = selected
    summary["train_time_s"] = round(train_time_s, 2)
    summary["buffer_bytes_per_transition"] = p.agent.bytes_per_transition()
    if cfg.eval.views_cm:
        summary["by_view"] = evaluate_views(cfg, p.actor, p.qnet, p.scene, starts)
    if cfg.eval.panels:
        summary["by_panel"] = evaluate_panels(cfg, p.actor, p.qnet, panels(cfg.eval.panels), cfg.eval.starts)
    if A.is_stateful(cfg):
        summary["learner_gap"] = learner_gap(cfg, p.actor, p.qnet, p.scene, select_starts(starts, cfg.eval.gap_starts))
    summary["eval_time_s"] = round(time.perf_counter() - t0, 2)
    write_json(run_dir / "eval.json", summary)
    log.info(f"final evaluation ({selected['rule']}, frame {selected['frames']}): {res['success_rate']:.2%} of "
             f"{res['n_starts']} grid starts centred, mean error {res['mean_error_cm']:.2f} cm; wrote {run_dir / 'eval.json'}")
    plot_final_positions(p.scene, res, run_dir / "final_positions.png",
                         title=f"{cfg.model.kind} / {cfg.seq.mode} / {scenario.name}: {res['success_rate']:.1%} centred, "
                               f"mean error {res['mean_error_cm']:.2f} cm (limit {res['lattice_limit_cm']:.2f})")
    return summary


def _next_multiple(frames: int, every: int) -> int:
    if not every:
        return 1 << 62
    return (frames // every + 1) * every


def _progress(cfg, total: int, start: int):
    if not cfg.progress:
        return None
    return tqdm(total=total, initial=start, unit="frame", dynamic_ncols=True, desc=f"{cfg.model.kind}/{cfg.seq.mode}")
