"""Path optimality: the fewest moves that end an episode in success, against a breadth-first search;
and what an evaluation leaves behind between its chunks of starts."""
from __future__ import annotations

import gc
import json
from collections import deque

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.data import OneHot
from torchrl.modules import QValueActor

from armnet_rl.agent import make_scene, run_scenario
from armnet_rl.envs import PanelCenteringVectorEnv
from armnet_rl.evaluation import fewest_steps, greedy_episodes
from armnet_rl.lab.bench import __main__ as bench
from armnet_rl.task import Revisits, grid_starts, scenario_from
from armnet_rl.training import build
from conftest import fails_in_process
from test_training import SMALL, make_cfg



def _bfs(start, target, step, radius, fine):
    """Moves of +-step and +-step/fine along each axis, until within radius (after >= 1 move)."""
    unit = step / fine
    moves = [(step, 0), (-step, 0), (0, step), (0, -step)]
    if fine > 1:
        moves += [(unit, 0), (-unit, 0), (0, unit), (0, -unit)]
    bound = int(200 / unit) + 2  # the starts lie within 150 px of the target
    seen, queue = set(), deque([((0, 0), 0)])  # the start is not "seen": an episode may come back to it
    while queue:
        (i, j), d = queue.popleft()
        for dx, dy in moves:
            k = (i + round(dx / unit), j + round(dy / unit))
            if k in seen or max(abs(k[0]), abs(k[1])) > bound:
                continue
            p = np.asarray(start) + np.asarray(k) * unit
            if np.hypot(*(p - target)) < radius:
                return d + 1
            seen.add(k)
            queue.append((k, d + 1))
    return -1


@pytest.mark.parametrize("fine", [1, 4])
def test_fewest_steps_is_the_shortest_path_on_the_lattice(fine):
    rng = np.random.default_rng(fine)
    target = np.array([300.0, 200.0])
    step, radius = 32.0, 24.0  # the far view's 4 cm and 3 cm at 8 px/cm
    if fine > 1:
        radius = 5.0  # a radius that only the fine lattice can hit from most starts
    starts = np.vstack([target + rng.uniform(-150, 150, (40, 2)).round(), target + [3, -2], target])
    got = fewest_steps(starts, target, step, radius, fine)
    want = [_bfs(s, target, step, radius, fine) for s in starts]
    assert got.tolist() == want
    assert got[-1] == 2  # a start on the target still has to move: out and back


@pytest.mark.parametrize("fine", [1, 4])
def test_fewest_steps_with_a_stop_go_to_the_nearest_lattice_point(fine):
    """With a stop action the best episode ends at the lattice point nearest the target: the
    moves there (a search over the lattice) and the stop."""
    rng = np.random.default_rng(10 + fine)
    target = np.array([300.0, 200.0])
    step = 32.0
    unit = step / fine
    starts = np.vstack([target + rng.uniform(-150, 150, (40, 2)).round(), target + [3, -2], target])
    got = fewest_steps(starts, target, step, 0.75 * unit, fine, stop=True)  # the game's radius: just above unit / sqrt(2)
    for s, g in zip(starts, got):
        k = np.round((target - s) / unit)  # the nearest lattice point, in lattice units
        nearest = s + k * unit
        # Reaching it with the radius set just above its distance: the same moves, without the stop.
        d = np.hypot(*(nearest - target))
        want = _bfs(s, target, step, d + 1e-6, fine) if k.any() else 0
        assert g == want + 1, (s, g, want)
    assert got[-1] == 1  # a start on the target: stop at once


def test_fewest_steps_per_start_step_and_unreachable():
    target = np.array([0.0, 0.0])
    starts = np.array([[40.0, 0.0], [40.0, 0.0]])
    # One start with a 4 px step: 10 moves; one with a 40 px step: 1 move.
    assert fewest_steps(starts, target, np.array([4.0, 40.0]), np.array([1.0, 1.0])).tolist() == [10, 1]
    # A radius smaller than the lattice's gap around the target: no policy can succeed.
    assert fewest_steps(np.array([[17.0, 17.0]]), target, 10.0, 1.0).tolist() == [-1]


def test_each_chunk_of_starts_is_freed_before_the_next(tmp_path, photo):
    """A chunk's env (and the tensors it holds) is gone when the next chunk starts. The env sits
    in reference cycles, which only the cycle collector frees: left to Python's own schedule, the
    robot mode's chunks of 1024 starts piled up 0.6-0.7 GB each (armnet_rl.allocator)."""
    cfg = make_cfg("seq=robot", *SMALL, *photo)
    p = build(cfg, tmp_path)
    p.env.close()
    starts = grid_starts(p.scene, run_scenario(cfg.env))[:12]
    alive = []

    def on_reset(lo, td):  # the chunk's own env, and any earlier one not yet freed
        alive.append(sum(type(o) is PanelCenteringVectorEnv for o in gc.get_objects()))

    gc.collect()
    before = sum(type(o) is PanelCenteringVectorEnv for o in gc.get_objects())
    gc.disable()  # no collection but the evaluation's own
    try:
        greedy_episodes(cfg, p.actor, p.qnet, p.scene, starts, 4, lambda *a: None, on_reset)
        after = sum(type(o) is PanelCenteringVectorEnv for o in gc.get_objects())
    finally:
        gc.enable()
    assert alive == [before + 1] * 3 and after == before


def test_the_eval_bench_reports_each_grid(capsys, monkeypatch):
    # In this process, as the bench's __main__ runs it (which sets this for the process; undone after).
    monkeypatch.setenv("RL_LOGGING_LEVEL", "WARNING")
    capsys.readouterr()
    assert bench.main(["eval", "starts=8", "batch=4", "panels=plain-1", "threads=1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [g["panel"] for g in out["grids"]] == ["own", "plain-1"] and all(g["n_starts"] == 8 for g in out["grids"])
    assert out["seq"] == "variable" and out["max_len"] is None  # the shipped robot-mode policy
    assert out["after"]["peak_rss_mb"] >= out["after"]["rss_mb"] > 0
    fails_in_process(lambda: bench.main(["eval", "panels=soft-1"]), "panels entry 'soft-1' is not valid", capsys)


def test_revisits_marks_the_moves_back_to_a_visited_point():
    """Moves in steps from the start (a fine move a quarter of one); the start free until the
    episode first comes back to it; the stop always allowed; every action when each move leads
    back; each env's memory reset on its own."""
    sc = scenario_from("far", fine_step_cm=1.0, stop_action=True)  # 0-3 moves, 4-7 fine moves, 8 stop
    r = Revisits(2, sc)
    r.reset(np.ones(2, bool))
    assert r.unvisited().all()
    r.record(np.array([0, 4]))  # env 0: up a step; env 1: up a quarter step
    assert r.unvisited().all()  # back to the start is allowed (a start inside the radius must move out and back)
    r.record(np.array([0, 4]))
    #                                   up   down   left right  f-up  f-down f-left f-right stop
    assert r.unvisited()[0].tolist() == [True, False, True, True, True, True, True, True, True]
    assert r.unvisited()[1].tolist() == [True, True, True, True, True, False, True, True, True]
    r.record(np.array([1, 5]))  # both back to where they were a move ago
    assert r.unvisited()[0].tolist() == [False, True, True, True, True, True, True, True, True]  # down: the start, still free
    r.record(np.array([1, 5]))  # both back at the start: from now on it counts as visited
    assert r.unvisited()[0].tolist() == [False, True, True, True, True, True, True, True, True]
    assert r.unvisited()[1].tolist() == [True, True, True, True, False, True, True, True, True]
    r.record(np.array([1, 7]))  # env 0: a step below the start; env 1: a quarter step right of it
    assert r.unvisited()[0].tolist() == [False, True, True, True, True, True, True, True, True]
    assert r.unvisited()[1].tolist() == [True, True, True, True, True, True, False, True, True]
    # Boxed in: every move leads back; then every action is allowed.
    r3 = Revisits(1, scenario_from("far"))
    r3.reset(np.ones(1, bool))
    for a in (0, 1, 3, 2, 1, 0, 2, 3):  # out to each neighbour and back to the start
        r3.record(np.array([a]))
    assert r3.unvisited()[0].all()
    r.reset(np.array([True, False]))
    assert r.unvisited()[0].all() and not r.unvisited()[1, 6]
    # The paper's four moves with the stop: action 4 is the stop, not a fine move.
    r5 = Revisits(1, scenario_from("far", stop_action=True))
    r5.reset(np.ones(1, bool))
    r5.record(np.array([0]))
    r5.record(np.array([0]))
    assert r5.unvisited()[0].tolist() == [True, False, True, True, True]


class _Reverser(torch.nn.Module):
    """Q that ranks the reverse of the last move first (up, then down, up, ...: a loop from any start)."""

    def forward(self, move):
        q = torch.tensor([1.0, 0.9, 0.8, 0.7]).expand(*move.shape, 4).clone()
        back = torch.tensor([1, 0, 3, 2])[move.clamp(min=0)]
        q[move >= 0, back[move >= 0]] = 2.0
        return q


@pytest.mark.parametrize("avoid", [False, True])
def test_avoid_revisits_takes_the_next_best_move_instead_of_a_loop(photo, avoid):
    """eval.avoid_revisits: the env's "unvisited" mask limits the greedy choice, so a policy that
    would go up and down for the whole episode takes its next-best move instead."""
    cfg = make_cfg("model=ann", "env.max_steps=6", *SMALL, *photo)
    scene = make_scene(cfg.env.scene)
    qnet = TensorDictModule(_Reverser(), in_keys=["move"], out_keys=["action_value"])
    actor = QValueActor(qnet, in_keys=["move"], spec=OneHot(4), action_space="one_hot")
    scenario = run_scenario(cfg.env)
    step = scene.cm_to_px(scenario.step_cm)
    # A step up and four down stay on the panel and away from the target (no episode ends before the limit).
    starts = np.array([[200.0, 500.0], [1200.0, 600.0]])
    assert (np.abs(starts[:, 0] - scene.target_px[0]) > scene.cm_to_px(scenario.success_radius_cm)).all()
    assert (starts[:, 1] - step >= 0).all() and (starts[:, 1] + 4 * step <= scene.size_px[1] - 1).all()
    paths = {i: [tuple(s)] for i, s in enumerate(starts)}

    def on_step(lo, t, out, finished):
        for i in np.flatnonzero(~finished.numpy()):
            paths[lo + i].append(tuple(out["next", "position_px"][i].tolist()))

    greedy_episodes(cfg, actor, qnet, scene, starts, 2, on_step, avoid_revisits=avoid)
    for i, path in paths.items():
        assert len(path) == 7  # the step limit
        x, y = starts[i]
        if avoid:  # up and back to the start (allowed once), then down: back up would revisit
            assert path == [(x, y + k * step) for k in (0, -1, 0, 1, 2, 3, 4)]
        else:  # up and down to the step limit
            assert path == [(x, y + k * step) for k in (0, -1, 0, -1, 0, -1, 0)]
