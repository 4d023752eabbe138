"""The DQN pipeline: every model x seq trains, writes its files, resumes exactly, learns."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from armnet_rl.cli import exit_on_user_error
from armnet_rl.config import register, validate
from conftest import assert_matches_golden, evaluate_main, fails_in_new_interpreter, fails_in_process, train_script

ROOT = Path(__file__).resolve().parents[1]
register()

# A small run: the built-in panel at 20 px/cm saved as a user photo, few envs, few frames.
SMALL = [
    "env.num_envs=8", "collector.frames_per_batch=80", "collector.init_random_frames=80",
    "optim.frames_per_update=20", "eval.starts=24", "eval.every_frames=160", "eval.periodic_starts=8",
    "eval.batch=24", "train.checkpoint_every_frames=160", "progress=false", "buffer.batch_size=16",
]


def make_cfg(*overrides):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def run_cfg(cfg, run_dir, **kw):
    from armnet_rl.training import run

    return run(cfg, run_dir, **kw)


@pytest.mark.parametrize("model", ["ann", "sigma_delta"])
@pytest.mark.parametrize("seq", ["fixed", "variable"])
def test_each_model_and_seq_trains_and_writes_its_files(tmp_path, photo, model, seq):
    cfg = make_cfg(f"model={model}", f"seq={seq}", "train.frames=320", *SMALL, *photo)
    run_cfg(cfg, tmp_path)
    for name in ("metrics.csv", "eval.json", "final_positions.png", "checkpoints/last.pt"):
        assert (tmp_path / name).is_file(), name
    ev = json.loads((tmp_path / "eval.json").read_text())
    for key in ("success_rate", "mean_error_cm", "median_error_cm", "n_starts", "mean_steps", "synops_per_decision",
                "ann_macs_per_decision", "layers", "model", "seq", "env", "frames", "lattice_limit_cm"):
        assert key in ev, key
    assert ev["n_starts"] == 24 and ev["frames"] == 320 and (ev["model"], ev["seq"]) == (model, seq)
    assert ev["ann_macs_per_decision"] == 1_612_120
    if model == "sigma_delta":
        assert set(ev["layers"]) >= {"conv1", "conv2", "conv3", "dense1"} and 0 < ev["event_rate"] < 1
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert {"loss", "mean_q", "epsilon", "episode_return", "success_rate", "event_rate"} <= set(header)
    assert len(rows) == 1 + 4  # one row per batch of 80 frames
    last = dict(zip(header, rows[-1].split(",")))
    # Learning starts once the 80 random frames are in: 4 batches x (80 / 20) updates.
    assert float(last["loss"]) > 0 and int(last["updates"]) == 4 * 4
    ck = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)
    assert ck["frames"] == 320 and ck["model_kind"] == model and not list((tmp_path / "checkpoints").glob(".*.tmp*"))
    # The final evaluation used the weights that did best on the validation starts.
    evals = [dict(zip(header, r.split(","))) for r in rows[1:]]
    evals = [(float(r["success_rate"]), -float(r["mean_final_distance_cm"]), int(r["frames"])) for r in evals
             if r["success_rate"]]
    best_frames = max(evals, key=lambda e: (e[0], e[1], -e[2]))[2]
    assert ev["selected"]["frames"] == best_frames and ev["selected"]["validation_success_rate"] == max(evals)[0]
    best = torch.load(tmp_path / "checkpoints" / "best.pt", weights_only=False)
    assert best["frames"] == best_frames
    assert_matches_golden(f"small_{model}_{seq}", ev)


@pytest.mark.parametrize("seq", ["fixed", "variable"])
def test_random_actions_take_the_stop_at_the_share_asked(tmp_path, photo, seq):
    """exploration.random_stop=S: a random action (the warm-up's, epsilon's) is the stop with
    probability S, a move otherwise, and the greedy policy still stops; null (the default): the
    stop is one of the uniform random actions (1/5). 0: random actions never stop."""
    from armnet_rl.training import build, collect

    shares = {}
    for share in ("0", "0.5", "null"):
        cfg = make_cfg("model=sigma_delta", f"seq={seq}", "env.stop_action=true", f"exploration.random_stop={share}",
                       *SMALL, "collector.frames_per_batch=400", "env.num_envs=40", *photo)
        p = build(cfg, tmp_path / share)
        it = iter(p.collector)
        warm = collect(p, it, frames=0)  # the first of collector.init_random_frames: random actions only
        shares[share] = float((warm["action"].argmax(-1) == 4).float().mean())
        if share == "0":
            # eps = 1 after the warm-up: still no stop; eps = 0, a network that ranks the stop first
            # (its bias far above any Q the frames add): all stop.
            p.egreedy.eps.fill_(1.0)
            assert int((collect(p, it, frames=400)["action"].argmax(-1) == 4).sum()) == 0
            last = [m for m in p.qnet.modules() if isinstance(m, torch.nn.Linear)][-1]
            with torch.no_grad():
                last.weight.zero_()
                last.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 0.0, 100.0]))
            p.egreedy.eps.fill_(0.0)
            assert bool((collect(p, it, frames=800)["action"].argmax(-1) == 4).all())
        p.collector.shutdown()
    # 400 draws each: 3 standard deviations are 0.075 at 0.5, 0.06 at 0.2.
    assert shares["0"] == 0 and abs(shares["0.5"] - 0.5) < 0.075 and abs(shares["null"] - 0.2) < 0.06, shares


@pytest.mark.parametrize("mode", [("model=ann", "seq=fixed"),
                                  ("model=sigma_delta", "seq=robot", "seq.learner=stored")], ids=["ann-fixed", "robot-stored"])
def test_the_coarse_first_curriculum_holds_the_fine_moves_back(tmp_path, photo, mode):
    """exploration.coarse_frames=N: before N collected frames no fine move (actions 4-7) is taken,
    at random or greedily, and the learner's max is over the coarse moves; from N on, every action.
    The weights kept for the final evaluation are never those of the coarse phase."""
    from armnet_rl.training import build, collect, keep_if_best

    cfg = make_cfg(*mode, "env.actions=fine", "exploration.coarse_frames=800", *SMALL, "collector.frames_per_batch=400",
                   "env.num_envs=40", "train.frames=2000", *photo)
    p = build(cfg, tmp_path)
    it = iter(p.collector)
    fine = lambda td: int(((td["action"].argmax(-1) >= 4) & (td["action"].argmax(-1) < 8)).sum())
    assert fine(collect(p, it, frames=0)) == 0  # the warm-up's random actions
    last = [m for m in p.qnet.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():  # a network that ranks "fine down" first, then "down"
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, 50.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0]))
    p.egreedy.eps.fill_(0.0)
    data = collect(p, it, frames=400)
    assert bool((data["action"].argmax(-1) == 1).all())  # greedy, the fine move held back
    # The learner's value network (the targets' max, double DQN's choice) keeps to the mask too.
    value = p.agent.loss.value_network
    batch = data.reshape(-1)[:16].exclude("action_mask")
    if "seq.learner=stored" in mode:
        batch = batch.exclude("action")
    with torch.no_grad():
        out = value(batch)
    assert torch.allclose(out["chosen_action_value"].squeeze(-1), torch.full((16,), 50.0), atol=1e-3)
    assert keep_if_best(p, {"success_rate": 1.0, "mean_error_cm": 0.0}, 400) is None and p.best is None
    p.agent.store(data)
    data = collect(p, it, frames=800)  # the curriculum is over: the fine move, greedily
    assert bool((data["action"].argmax(-1) == 5).all())
    with torch.no_grad():
        assert torch.allclose(value(batch)["chosen_action_value"].squeeze(-1), torch.full((16,), 100.0), atol=1e-3)
    keep_if_best(p, {"success_rate": 0.5, "mean_error_cm": 1.0}, 800)
    assert p.best["frames"] == 800
    p.egreedy.eps.fill_(1.0)
    # Random actions over all 8 once it is over: 400 draws, half fine (3 sd: 0.075).
    assert abs(fine(collect(p, it, frames=1200)) / 400 - 0.5) < 0.075
    p.collector.shutdown()


def test_validation_starts_lie_on_the_panel(full_scene):
    """The periodic evaluation's random starts: on the panel, off the grid's whole px; at 20 px/cm
    seed 4 once drew 2 of 1024 in the last pixel, half a px outside."""
    from types import SimpleNamespace

    from armnet_rl.training import validation_starts

    scene = full_scene.rescaled(20.0)
    w, h = scene.size_px
    for seed in range(5):
        s = validation_starts(SimpleNamespace(scene=scene), SimpleNamespace(seed=seed, eval=SimpleNamespace(periodic_starts=1024)))
        assert s.shape == (1024, 2) and s.min() >= 0.5 and s[:, 0].max() <= w - 1 and s[:, 1].max() <= h - 1, seed
        assert np.all(s % 1 == 0.5)


# The first: camera faults on half the episodes, whose choice per episode goes into the checkpoint.
# The second: the fixed mode's frame ring (armnet_rl.replay) carried across the resume, in files;
# the third: the stored-state learner's state ring.
# The second also carries the weights' moving average (eval.ema_decay) across the resume.
# The fourth: n-step returns, whose transitions waiting for their n-th step go into the checkpoint
# (with the stored-state learner: their states wait in the state ring).
@pytest.mark.parametrize("mode", [("seq=variable", "env.augment=faults", "env.augment_share=0.5"), ("seq=fixed", "buffer.storage=memmap", "eval.ema_decay=0.9"),
                                  ("seq=robot", "seq.learner=stored", "model.motion_compensation=true"),
                                  ("seq=robot", "seq.learner=stored", "model.motion_compensation=true", "loss.n_steps=3")],
                         ids=["variable", "fixed-memmap", "stored", "n-step"])
def test_resume_continues_exactly_like_an_uninterrupted_run(tmp_path, photo, mode):
    overrides = ["model=sigma_delta", *mode, "train.frames=480", *SMALL, *photo]
    full = run_cfg(make_cfg(*overrides), tmp_path / "full")
    assert run_cfg(make_cfg(*overrides), tmp_path / "cut", interrupt_at=240) == {}
    assert torch.load(tmp_path / "cut" / "checkpoints" / "last.pt", weights_only=False)["frames"] == 240
    resumed = run_cfg(make_cfg(*overrides, "resume=true"), tmp_path / "cut")
    for key in ("success_rate", "mean_error_cm", "synops_per_decision", "mean_steps"):
        assert resumed[key] == full[key], key
    a = torch.load(tmp_path / "full" / "checkpoints" / "last.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "cut" / "checkpoints" / "last.pt", weights_only=False)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    a, b = (torch.load(tmp_path / d / "checkpoints" / "last.pt", weights_only=False)["average"] for d in ("full", "cut"))
    assert (a is None) == (b is None) == ("eval.ema_decay=0.9" not in mode)
    assert a is None or all(torch.equal(a[k], b[k]) for k in a)
    # The metrics of the resumed run are those of the full run, row for row (the clocks aside).
    def table(p):
        lines = [l.split(",") for l in (p / "metrics.csv").read_text().splitlines()]
        clocks = {lines[0].index("time_s"), lines[0].index("train_s")}
        return [",".join(c for i, c in enumerate(l) if i not in clocks) for l in lines]
    assert table(tmp_path / "full") == table(tmp_path / "cut")
    # The clocks go on across the resume: the resumed run reports its whole time.
    lines = [l.split(",") for l in (tmp_path / "cut" / "metrics.csv").read_text().splitlines()]
    times = [float(l[lines[0].index("time_s")]) for l in lines[1:]]
    assert times == sorted(times) and resumed["train_time_s"] >= times[-1] > 0
    # Once finished, a run keeps its weights, not its replay (buffer, frame ring, state ring), and a
    # resume of it (a Slurm job requeued after its end) returns its result without training again.
    for d in ("full", "cut"):
        assert sorted(p.name for p in (tmp_path / d / "checkpoints").iterdir()) == ["best.pt", "last.pt"], d
    metrics = (tmp_path / "cut" / "metrics.csv").read_text()
    assert run_cfg(make_cfg(*overrides, "resume=true"), tmp_path / "cut") == resumed
    assert (tmp_path / "cut" / "metrics.csv").read_text() == metrics


def test_train_keep_replay_keeps_a_finished_runs_replay_checkpoint(tmp_path, photo):
    run_cfg(make_cfg("model=ann", "seq=fixed", "train.frames=160", *SMALL, *photo, "train.keep_replay=true"), tmp_path)
    ck = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)
    names = {p.name for p in (tmp_path / "checkpoints").iterdir()}
    assert {ck["buffer_dir"], "buffer-rows", "frame-rows", "best.pt", "last.pt"} == names


def test_the_moving_average_follows_each_update_and_is_what_evaluations_use(tmp_path, photo):
    """eval.ema_decay: after each optimisation step avg = d x avg + (1 - d) x w (the first step
    copies); evaluation_weights() swaps it in and gives the network its own weights back."""
    from armnet_rl.training import build, collect

    d = 0.75
    cfg = make_cfg("model=sigma_delta", "seq=fixed", f"eval.ema_decay={d}", *SMALL, *photo)
    p = build(cfg, tmp_path)
    it = iter(p.collector)
    p.agent.store(collect(p, it, 0))
    avg = None
    for _ in range(3):
        p.agent.update(measure=False)
        w = {k: v.detach().clone() for k, v in p.qnet.net.state_dict().items()}
        avg = w if avg is None else {k: d * avg[k] + (1 - d) * w[k] for k in w}
    p.collector.shutdown()
    got = p.agent.average.module.state_dict()
    assert all(torch.allclose(got[k], avg[k], atol=1e-7) for k in avg)
    assert not all(torch.equal(avg[k], w[k]) for k in w)  # the average is not the last weights
    with p.agent.evaluation_weights():
        assert all(torch.equal(v, got[k]) for k, v in p.qnet.net.state_dict().items())
    assert all(torch.equal(v, w[k]) for k, v in p.qnet.net.state_dict().items())


def test_a_run_with_a_moving_average_reports_on_it_and_evaluate_loads_the_same(tmp_path, photo):
    from armnet_rl.reevaluate import reevaluate

    cfg = make_cfg("model=ann", "seq=fixed", "train.frames=320", "eval.ema_decay=0.9", "eval.select_best=false",
                   *SMALL, *photo)
    ev = run_cfg(cfg, tmp_path)
    assert ev["selected"]["rule"] == "last, moving average" and ev["selected"]["ema_decay"] == 0.9
    again = reevaluate([f"run={tmp_path}"])
    assert again["selected"]["rule"] == "last, moving average"
    for key in ("success_rate", "mean_error_cm", "mean_steps"):
        assert again[key] == ev[key], key
    # eval.ema_decay=0: the network's own last weights, which play differently.
    own = reevaluate([f"run={tmp_path}", "eval.ema_decay=0"])
    assert own["selected"]["rule"] == "last"
    assert (own["mean_error_cm"], own["mean_steps"]) != (ev["mean_error_cm"], ev["mean_steps"])


def test_variable_mode_targets_use_the_state_the_policy_had(photo):
    """The learner re-runs the network on stored windows; its Q must equal what the policy
    computed step by step with its carried state (threshold 0.5, so the state matters), and
    the target's next Q must equal the policy's Q at the next step."""
    from armnet_rl import agent as A
    from armnet_rl.training import build

    cfg = make_cfg("model=sigma_delta", "seq=variable", "seq.max_len=3", "train.frames=320", *SMALL, *photo)
    p = build(cfg, Path("/tmp"))
    env = A.make_train_env(cfg, p.scene, num_envs=4, seed=1)
    env.append_transform(p.qnet.make_tensordict_primer())
    with torch.no_grad():
        data = env.rollout(12, p.actor, break_when_any_done=False)
        window = A.WindowQNet(p.qnet)
        q_now = window(data.select("frames", "step_count").clone())["action_value"]
        q_next = window(data["next"].select("frames", "step_count").clone())["action_value"]
    assert torch.allclose(q_now, data["action_value"], atol=1e-5)
    cont = ~data["next", "done"].squeeze(-1)[:, :-1]
    assert torch.allclose(q_next[:, :-1][cont], data["action_value"][:, 1:][cont], atol=1e-5)
    # Sanity: the state matters here (a one-frame re-run would differ), so the test can fail.
    fresh = p.qnet.q_sequence(data["observation"].unsqueeze(-4), torch.ones(*data.batch_size, 1, dtype=torch.bool))
    assert not torch.allclose(fresh[..., -1, :], data["action_value"], atol=1e-3)


def test_hard_update_period_is_what_the_config_says(photo):
    from armnet_rl.training import build

    cfg = make_cfg("model=ann", "loss.target_update_period=5", "train.frames=320", *SMALL, *photo)
    p = build(cfg, Path("/tmp"))
    copies = []
    for i in range(1, 16):
        p.agent.target.step()
        if p.agent.target.counter == 0:
            copies.append(i)
    assert copies == [5, 10, 15]


def _cli(*args, timeout=300):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)


def train_main(*overrides, run_dir):
    """What ``train.py``'s task does before training, in this process: validate, then run."""
    cfg = make_cfg(*overrides)
    with exit_on_user_error():
        if not cfg.resume:  # a resume validates the run's saved config instead
            validate(cfg)
        run_cfg(cfg, run_dir)


# Hydra refuses these before the task starts: a group's option, a value's type or choice, a key
# that is not in the config. In this process through train.py's __main__, one through a new interpreter.
@pytest.mark.parametrize(
    "args, match",
    [
        (["model=spiking"], "model"),
        (["train.frames=abc"], "train.frames"),
        (["env.scenario=middle"], "env.scenario=middle: Invalid value 'middle', expected one of [far, close, varying]"),
        (["model.dense_activation=gelu"], "expected one of [tanh, relu]"),
        (["trian.frames=10"], "trian"),
        (["env.scene.style=shiny"], "expected one of [plain, hard, decoys, decoys_wide]"),
        (["env.stop_action=maybe"], "env.stop_action"),
    ],
)
def test_a_config_hydra_refuses_exits_2_with_one_line(tmp_path, args, match, capsys):
    fails_in_process(lambda: train_script(*args, f"hydra.run.dir={tmp_path}/run"), match, capsys)
    assert not (tmp_path / "run").exists()


def test_a_config_hydra_refuses_exits_2_with_one_line_from_a_new_interpreter(tmp_path):
    fails_in_new_interpreter(["train.py", "seq=bogus", f"hydra.run.dir={tmp_path}/run"],
                             "Could not find 'seq/bogus': Available options in 'seq': fixed, robot, variable")


# The task's validation refuses these (train.py's CLI on such values: test_reliability).
@pytest.mark.parametrize(
    "args, match",
    [
        (["train.frames=0"], "train.frames=0"),
        (["optim.lr=-1"], "optim.lr=-1"),
        (["+trian.frames=10"], "trian is not a config key: the config has env, model"),
        (["+train.frmes=10"], "train.frmes is not a config key: train has frames"),
        (["env.scene.panels=[plain-0:2]"], "env.scene.panels=['plain-0:2'] needs env.scene.px_per_cm (e.g. 20): got None"),
        (["env.scene.panels=[plain-0:3,plain-1]", "env.scene.px_per_cm=20"], "expected each panel once"),
        (["eval.panels=[hard-1,shiny-3]"], "eval.panels entry 'shiny-3' is not valid: expected STYLE-SEED or STYLE-FROM:TO"),
        (["eval.panels=[hard-3:3]"], "eval.panels entry 'hard-3:3' is not valid"),
        (["eval.validation_panels=[plain-0:9]", "env.scene.px_per_cm=10", "eval.periodic_starts=4"],
         "eval.validation_panels=['plain-0:9'] names 9 panels: expected at most eval.periodic_starts=4"),
        (["env.scene.image=a.jpg", "env.scene.annotation=a.yaml", "env.scene.style=hard"],
         "env.scene.seed, .style and .panels are the built-in panel's"),
        (["loss.n_steps=0"], "loss.n_steps=0 is not valid: expected a number > 0"),
        (["exploration.random_stop=0.1"], "exploration.random_stop=0.1 is not valid without a stop action"),
        (["env.stop_action=true", "exploration.random_stop=2"], "exploration.random_stop=2.0 is not valid: expected a number in [0, 1] or null"),
        (["model=sigma_delta", "seq=variable", "seq.max_len=null"], "seq.window"),
    ],
)
def test_a_bad_value_exits_2_with_one_line(tmp_path, args, match, capsys):
    fails_in_process(lambda: train_main(*args, run_dir=tmp_path / "run"), match, capsys)


def test_resume_without_checkpoint_exits_2(tmp_path, capsys):
    fails_in_process(lambda: train_main("resume=true", run_dir=tmp_path / "empty"), "no checkpoint", capsys)


def test_evaluate_cli_reevaluates_a_run_in_another_mode(tmp_path, photo, capsys):
    # In this process (evaluate.py from a new interpreter: the shipped policy in test_deploy, bad input in test_reliability).
    run = tmp_path / "run"
    train_main("model=sigma_delta", "seq=fixed", "train.frames=160", *SMALL, *photo, run_dir=run)
    assert (run / "eval.json").is_file()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        evaluate_main(f"run={run}", "seq=variable", "eval.starts=12")
    assert exc.value.code == 0 and "centred" in capsys.readouterr().out and (run / "eval_far_variable.json").is_file()
    ev = json.loads((run / "eval_far_variable.json").read_text())
    assert ev["seq"] == "variable" and ev["n_starts"] == 12
    with pytest.raises(SystemExit) as exc:  # the policy with a memory of its points: its own file
        evaluate_main(f"run={run}", "eval.avoid_revisits=true", "eval.starts=12")
    rev = json.loads((run / "eval_far_fixed_revisits.json").read_text())
    assert exc.value.code == 0 and rev["avoid_revisits"] is True and rev["n_starts"] == 12
    assert "avoid_revisits" not in json.loads((run / "eval.json").read_text())
    fails_in_process(lambda: evaluate_main(f"run={tmp_path}"), "not a run directory", capsys)
    with pytest.raises(SystemExit) as exc:
        evaluate_main(f"run={run}", "--help")  # --help anywhere: the usage, nothing evaluated
    out = capsys.readouterr().out
    assert exc.value.code == 0 and "env=close|far|varying" in out and "seq=fixed|robot|variable" in out


def test_varying_distance_run_is_evaluated_at_each_view(tmp_path, photo):
    """env=varying draws a view per episode in training; eval.views_cm adds one grid evaluation
    per view, each with its own step and lattice limit."""
    cfg = make_cfg("model=ann", "env=varying", "env.scene.px_per_cm=10", "train.frames=160", "eval.views_cm=[20,40]",
                   *SMALL, *photo)
    run_cfg(cfg, tmp_path)
    ev = json.loads((tmp_path / "eval.json").read_text())
    assert ev["env"] == "varying" and set(ev["by_view"]) == {"20", "40"}
    v20, v40 = ev["by_view"]["20"], ev["by_view"]["40"]
    assert (v20["step_cm"], v40["step_cm"]) == (2.0, 4.0) and v20["n_starts"] == v40["n_starts"] == 24
    # The lattice limit scales with the step: about 0.38 x step on a fine grid of starts.
    assert v20["lattice_limit_cm"] < v40["lattice_limit_cm"]


def test_a_run_trains_on_several_panels_and_is_evaluated_on_unseen_ones(tmp_path, photo):
    """env.scene.panels: episodes drawn on several built-in panels; eval.panels: the grid of each
    held-out panel in eval.json; evaluate.py on another panel, or on a photo, writes its own file."""
    run = tmp_path / "run"
    train_main("model=ann", "env.scene.panels=[plain-0:2]", "env.scene.px_per_cm=10", "eval.panels=[plain-2,hard-0]",
               "train.frames=160", *SMALL, run_dir=run)
    ev = json.loads((run / "eval.json").read_text())
    assert ev["scene"] == "builtin-0" and ev["train_panels"] == ["plain-0", "plain-1"]
    assert set(ev["by_panel"]) == {"plain-2", "hard-0"}
    assert all(v["n_starts"] == 24 for v in ev["by_panel"].values())
    # Each panel on its own grid: the hard panel's target is elsewhere, so its lattice limit is too.
    assert ev["by_panel"]["hard-0"]["lattice_limit_cm"] != ev["by_panel"]["plain-2"]["lattice_limit_cm"]
    with pytest.raises(SystemExit) as exc:
        evaluate_main(f"run={run}", "env.scene.style=hard", "env.scene.seed=0", "eval.starts=12")
    assert exc.value.code == 0
    other = json.loads((run / "eval_far_fixed_builtin-hard-0.json").read_text())
    assert other["scene"] == "builtin-hard-0" and other["n_starts"] == 12
    assert not (run / "eval_far_fixed.json").exists()  # the run's own panel's file is left alone
    # A photo gets a file of its own name (the plain panel 0's style and seed, as a photo's config has).
    with pytest.raises(SystemExit) as exc:
        evaluate_main(f"run={run}", *photo, "env.scene.panels=[]", "eval.panels=[]", "eval.starts=12")
    assert exc.value.code == 0
    assert json.loads((run / "eval_far_fixed_panel.json").read_text())["scene"] == photo[0].split("=", 1)[1]
    assert not (run / "eval_far_fixed.json").exists()


def test_fine_action_set_trains_and_deploys_with_eight_actions(tmp_path, photo):
    from armnet_rl.deploy import ArmController

    cfg = make_cfg("model=ann", "env.actions=fine", "train.frames=160", *SMALL, *photo)
    run_cfg(cfg, tmp_path)
    ev = json.loads((tmp_path / "eval.json").read_text())
    # The reachable lattice is the 1 cm one: no start is farther than half its diagonal from it.
    assert ev["lattice_limit_cm"] <= 0.5 ** 0.5 + 1e-9
    controller = ArmController(tmp_path)
    d = controller.step(np.zeros((60, 80, 3), np.uint8))
    assert d.q_values.shape == (8,) and 0 <= d.action < 8


def test_varying_run_resumes_with_each_episodes_view(tmp_path, photo):
    """The checkpoint keeps each env's view: a resumed varying run equals an uninterrupted one."""
    args = ("model=ann", "env=varying", "env.scene.px_per_cm=10", "train.frames=320", *SMALL, *photo)
    run_cfg(make_cfg(*args), tmp_path / "whole")
    run_cfg(make_cfg(*args), tmp_path / "cut", interrupt_at=160)
    run_cfg(make_cfg(*args, "resume=true"), tmp_path / "cut")
    whole, cut = (json.loads((tmp_path / d / "eval.json").read_text()) for d in ("whole", "cut"))
    assert whole["success_rate"] == cut["success_rate"] and whole["mean_error_cm"] == cut["mean_error_cm"]
    a, b = (torch.load(tmp_path / d / "checkpoints" / "last.pt", weights_only=False) for d in ("whole", "cut"))
    assert np.array_equal(a["task"]["view"], b["task"]["view"])
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k


def test_the_validation_can_play_on_several_panels(tmp_path):
    """eval.validation_panels: the periodic validation's starts split over the panels named, a
    training panel reused, the score the start-weighted mean of each panel's."""
    from armnet_rl.evaluation import evaluate
    from armnet_rl.training import build, validate_on, validation_set

    cfg = make_cfg("model=ann", "env.scene.panels=[plain-0:3]", "env.scene.px_per_cm=10",
                   "eval.validation_panels=[plain-1:3,hard-0]", *SMALL)
    p = build(cfg, tmp_path)
    assert [s.name for s in p.validation_scenes] == ["builtin-1@10px/cm", "builtin-2@10px/cm", "builtin-hard-0@10px/cm"]
    train = p.env.base_env._env.task.scenes  # the training panels, plain-0 to 2: 1 and 2 reused
    assert p.validation_scenes[0] is train[1] and p.validation_scenes[1] is train[2]
    validation = validation_set(p, cfg)
    assert [len(starts) for _, starts in validation] == [3, 3, 2]  # eval.periodic_starts=8
    assert not np.array_equal(validation[0][1], validation[1][1])  # a stream per panel
    each = [evaluate(cfg, p.actor, p.qnet, scene, starts) for scene, starts in validation]
    res = validate_on(cfg, p, validation)
    assert res["n_starts"] == 8
    assert res["success_rate"] == pytest.approx(sum(r["success_rate"] * r["n_starts"] for r in each) / 8)
    assert res["mean_error_cm"] == pytest.approx(sum(r["mean_error_cm"] * r["n_starts"] for r in each) / 8)
    # Without it, the run's own panel and its starts as ever.
    own = build(make_cfg("model=ann", *SMALL), tmp_path / "own")
    [(scene, starts)] = validation_set(own, own.cfg)
    assert scene is own.scene and len(starts) == 8
    p.collector.shutdown()
    own.collector.shutdown()


def test_a_run_on_several_panels_resumes_with_each_episodes_panel(tmp_path):
    """The checkpoint keeps each env's panel: a resumed multi-panel run equals an uninterrupted one."""
    args = ("model=ann", "env.scene.panels=[plain-0:3]", "env.scene.px_per_cm=10", "train.frames=320", *SMALL)
    run_cfg(make_cfg(*args), tmp_path / "whole")
    run_cfg(make_cfg(*args), tmp_path / "cut", interrupt_at=160)
    run_cfg(make_cfg(*args, "resume=true"), tmp_path / "cut")
    a, b = (torch.load(tmp_path / d / "checkpoints" / "last.pt", weights_only=False) for d in ("whole", "cut"))
    assert len(set(a["task"]["panel"].tolist())) > 1 and np.array_equal(a["task"]["panel"], b["task"]["panel"])
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k


@pytest.mark.parametrize("learner", [
    ["seq=variable", "seq.max_len=4"],  # the window re-run, reset every 4 frames
    ["seq=robot", "seq.learner=stored", "model.motion_compensation=true"],  # the stored state, never reset
])
def test_a_stateful_policy_acts_through_the_warm_up_so_the_learner_q_is_the_acting_q(tmp_path, photo, learner):
    """Random warm-up frames first, then the policy; episodes end (6-step limit) and others are in
    flight at the handover. On every collected step the learner's Q (the window re-run, or one
    step from the stored state) must equal the Q the policy acted with, and the target pass's next
    Q the policy's Q at the next step."""
    from armnet_rl import agent as A
    from armnet_rl.training import build, collect

    cfg = make_cfg("model=sigma_delta", *learner, "env.max_steps=6", *SMALL, *photo)
    p = build(cfg, tmp_path)
    window = A.make_learner_qnet(cfg, p.qnet)
    it, frames, warm_up, ended = iter(p.collector), 0, [], 0
    try:
        for _ in range(3):
            data = collect(p, it, frames)
            greedy = data["action"].argmax(-1) == data["action_value"].argmax(-1)
            if frames < cfg.collector.init_random_frames:
                warm_up.append(greedy.float().mean())
            frames += data.numel()
            ended += int(data["next", "done"].sum())
            # What the learner samples: the stored transitions, as the buffer gives them back.
            stored = p.agent.buffer[p.agent.store(data)].reshape(data.batch_size)
            with torch.no_grad():
                q_learn = window(stored.select(*window.in_keys, strict=False).clone())["action_value"]
                q_next = window(stored["next"].select(*window.in_keys, strict=False).clone())["action_value"]
            torch.testing.assert_close(q_learn, data["action_value"], atol=1e-5, rtol=1e-4)
            going = ~data["next", "done"].squeeze(-1)[:, :-1]
            torch.testing.assert_close(q_next[:, :-1][going], data["action_value"][:, 1:][going], atol=1e-5, rtol=1e-4)
    finally:
        p.collector.shutdown()
    assert ended >= 8 and len(warm_up) == 1
    assert warm_up[0] < 0.5  # random actions in the warm-up (a quarter agree with greedy by chance)


@pytest.mark.parametrize("learner", ["window", "stored"])
def test_robot_mode_with_motion_compensation_and_the_sparsity_loss_trains(tmp_path, photo, learner):
    """State carried through the episode, moves compensated, synops penalised: it trains, logs the
    training batches' synops and reports the learner's gap against the acting policy (none with
    the stored state; past the window, some with a 4-frame window)."""
    cfg = make_cfg("seq=robot", f"seq.learner={learner}", "seq.window=4", "model.motion_compensation=true",
                   "loss.synops_weight=0.25", "train.frames=240", "eval.gap_starts=8", *SMALL, *photo)
    res = run_cfg(cfg, tmp_path)
    gap = res["learner_gap"]
    assert gap["learner"] == learner and 0 <= gap["same_action"] <= 1 and gap["max_abs_dq"] >= gap["mean_abs_dq"] >= 0
    if learner == "window":
        assert gap["window"] == 4 and gap["steps"] > gap["beyond_window_steps"] > 0
    else:
        assert gap["window"] is None and gap["steps"] > 0 and gap["same_action"] == 1 and gap["max_abs_dq"] < 1e-5
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    col = rows[0].split(",").index("train_synops_per_frame")
    logged = [float(r.split(",")[col]) for r in rows[1:] if r.split(",")[col]]
    assert logged and all(0 < v < 1_612_120 for v in logged)
    assert res["synops_exact_per_later_frame"] < res["synops_exact_per_first_frame"]
    assert_matches_golden(f"small_robot_mc_synops_{learner}", json.loads((tmp_path / "eval.json").read_text()))


@pytest.mark.parametrize("learner", ["window", "stored"])
def test_the_sparsity_loss_counts_the_learner_pass_alone(tmp_path, photo, learner):
    """The DQN loss's target pass runs with autograd on but the target's detached weights: its
    events train nothing, so the penalty is the online pass's cost per frame of that pass."""
    from armnet_rl.training import build

    cfg = make_cfg("seq=robot", f"seq.learner={learner}", "seq.window=4", "model.motion_compensation=true",
                   "loss.synops_weight=0.25", "model.learnable_threshold=true", *SMALL, *photo)
    p = build(cfg, tmp_path)
    try:
        p.agent.store(next(iter(p.collector)))
        batch = p.agent.buffer.sample()
        with p.qnet.measure_cost() as cost:
            p.agent.loss(batch)
    finally:
        p.collector.shutdown()
    frames_per_sample = 4 if learner == "window" else 1  # the window re-runs 4 frames; the stored state one
    assert cost.frames == batch.numel() * frames_per_sample
    assert cost.penalty().requires_grad and float(cost.penalty().detach()) > 0


def test_controller_with_motion_compensation_acts_as_the_policy_in_the_env(tmp_path, photo):
    from armnet_rl import agent as A
    from armnet_rl.deploy import ArmController
    from armnet_rl.training import build

    cfg = make_cfg("seq=robot", "model.motion_compensation=true", *SMALL, *photo)
    p = build(cfg, tmp_path)
    env = A.make_train_env(cfg, p.scene, num_envs=1, seed=3)
    env.append_transform(p.qnet.make_tensordict_primer())
    with torch.no_grad():
        data = env.rollout(8, p.actor, break_when_any_done=True)[0]
    ctl = ArmController.from_weights(cfg, p.qnet.net.state_dict(), max_steps=50)
    for t in range(data.shape[0]):
        d = ctl.step(data["observation"][t].permute(1, 2, 0).numpy())
        assert np.allclose(d.q_values, data["action_value"][t].numpy(), atol=1e-5)
        assert d.action == int(data["action"][t].argmax())


def test_the_input_threshold_can_be_given_in_grey_levels():
    from armnet_rl import agent as A

    cfg = make_cfg("model.input_levels=4")
    qnet = A.make_run_qnet(cfg, "fixed", 4)
    assert qnet.net.layers["input"].delta.threshold == pytest.approx(4 / 255)
    assert A.make_run_qnet(make_cfg(), "fixed", 4).net.layers["input"].delta.threshold == pytest.approx(0.5 / 255)


def test_local_contrast_normalisation_reaches_the_network_from_the_config():
    from armnet_rl import agent as A

    assert A.make_run_qnet(make_cfg("model=ann", "model.local_norm_px=9"), "fixed", 4).net.local_norm_px == 9
    assert A.make_run_qnet(make_cfg(), "fixed", 4).net.local_norm_px is None  # the paper's input by default
