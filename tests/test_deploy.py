"""The robot side: the step-by-step controller and the simulated robot protocol."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from armnet_rl.agent import make_scene
from armnet_rl.augment import CameraFaults
from armnet_rl.errors import ConfigError
from armnet_rl.deploy import main as deploy_main
from armnet_rl.reevaluate import reevaluate
from armnet_rl.deploy import (ArmController, SimulatedArm, SimulatedCamera, edge_starts, reach_limit_cm,
                              run_protocol)
from conftest import fails_in_process
from test_training import ROOT, SMALL, make_cfg


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory, photo):
    from armnet_rl.training import run

    d = tmp_path_factory.mktemp("deploy") / "run"
    run(make_cfg("model=sigma_delta", "seq=fixed", "train.frames=160", "seq.max_len=3", *SMALL, *photo), d)
    return d


def _frames(n, size=(240, 320), seed=0):
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 255, (size[0] + 4 * n, size[1] + 4 * n, 3), dtype=np.uint8)
    return [np.ascontiguousarray(base[4 * i : 4 * i + size[0], 4 * i : 4 * i + size[1]]) for i in range(n)]


@pytest.mark.parametrize("engine", ["events", "dense"])
def test_controller_carries_state_like_the_variable_mode_and_resets(trained_run, engine):
    ctl = ArmController(trained_run, max_steps=50, engine=engine)
    assert ctl.engine == engine
    frames = _frames(7)
    q = np.stack([ctl.step(f).q_values for f in frames])
    # The same frames through the network in sequence mode (zero state, reset every max_len = 3).
    obs = torch.from_numpy(np.stack([ctl.preprocess(f) for f in frames]))[None]
    ref = ctl.qnet.q_sequence(obs, torch.zeros(1, 7, dtype=torch.bool))[0].detach().numpy()
    assert np.allclose(q, ref, atol=1e-5)
    # Without the carried state the later steps would differ (so the check above can fail).
    fresh = ctl.qnet.q_sequence(obs[:, 1:2], torch.ones(1, 1, dtype=torch.bool))[0, 0].detach().numpy()
    assert not np.allclose(fresh, q[1], atol=1e-4)
    ctl.reset()
    again = np.stack([ctl.step(f).q_values for f in frames])
    assert np.allclose(again, q, atol=1e-6)


def test_controller_step_limit_and_any_input_size(trained_run):
    ctl = ArmController(trained_run, max_steps=3)
    decisions = [ctl.step(f) for f in _frames(3, size=(480, 640))]
    assert [d.step for d in decisions] == [1, 2, 3] and decisions[-1].done
    ctl.reset()
    assert ctl.step(_frames(1, size=(97, 61))[0]).q_values.shape == (4,)
    with pytest.raises(ValueError, match=r"\[H, W, 3\] uint8"):
        ctl.step(np.zeros((50, 50), np.uint8))
    with pytest.raises(ValueError, match="max_steps"):
        ArmController(trained_run, max_steps=0)


def test_a_stop_decision_ends_the_approach_without_a_move(small_scene):
    """With env.stop_action the controller's last action is the stop: the approach is done there
    (centred), nothing moves, and the robot protocol ends it where the arm stands."""
    from armnet_rl.models import ArmNet

    cfg = make_cfg("model=ann", "seq=variable", "env.stop_action=true")
    net = ArmNet("ann", n_actions=5)
    weights = net.state_dict()
    bias = next(k for k in weights if k.endswith("bias") and weights[k].shape == (5,))
    weights[bias] = torch.tensor([0.0, 0.0, 0.0, 0.0, 100.0])  # the stop wins on any frame
    ctl = ArmController.from_weights(cfg, weights, max_steps=10)
    d = ctl.step(_frames(1)[0])
    assert (d.action, d.centred, d.done, d.step_cm) == (4, True, True, 0.0) and d.q_values.shape == (5,)
    start = np.array(small_scene.target_px) + [40.0, 0.0]
    res = run_protocol(ctl, small_scene, start[None], faults=False)
    assert len(res["paths"][0]) == 1 and res["final_distance_cm"][0] == pytest.approx(40.0 / small_scene.px_per_cm)


def test_the_protocol_reports_each_start_s_moves_and_how_many_were_the_steepest(small_scene):
    """From (30, 7) cm a policy that always moves left goes closer on all 7 moves, and each of the
    first 6 is the steepest (the x offset the larger), the 7th not: up from (6, 7) leaves it nearer."""
    from armnet_rl.models import ArmNet

    cfg = make_cfg("model=ann", "seq=variable")
    weights = ArmNet("ann", n_actions=4).state_dict()
    bias = next(k for k in weights if k.endswith("bias") and weights[k].shape == (4,))
    weights[bias] = torch.tensor([0.0, 0.0, 100.0, 0.0])  # left wins on any frame
    ctl = ArmController.from_weights(cfg, weights, max_steps=7)
    start = np.array(small_scene.target_px) + np.array([30.0, 7.0]) * small_scene.px_per_cm
    res = run_protocol(ctl, small_scene, start[None], faults=False)
    assert res["moves"] == ["LLLLLLL"] and res["moves_closer"] == 1.0 and res["moves_steepest"] == pytest.approx(6 / 7)
    assert res["final_distance_cm"][0] == pytest.approx(np.hypot(2.0, 7.0))


def _scripted(ctl, ranks):
    """Make ``ctl``'s network give, at its i-th step, Q-values that rank the actions ``ranks[i]``
    best first (the others below), whatever the frame."""
    qs = iter(ranks)

    def step(obs, move):
        order = next(qs)
        q = np.full(ctl.scenario.n_actions, -10.0)
        q[list(order)] = -np.arange(len(order), dtype=float)
        return q

    ctl._dense_step = step


U, D, L, R, STOP = 0, 1, 2, 3, 4


def test_the_memory_of_the_points_visited_replaces_a_move_back_and_keeps_the_undo_as_centred():
    """avoid_revisits: the greedy move to a point the approach has been to gives way to the best
    move to a new one; the start may be returned to once; undoing the last move still ends the
    approach as centred (the paper's game has no other sign of it)."""
    cfg = make_cfg("model=ann", "seq=variable")
    ranks = [[U], [R], [D], [L], [U, R, L, D], [R]]
    ctl = ArmController.from_weights(cfg, None, max_steps=20, avoid_revisits=True)
    _scripted(ctl, ranks)
    with_memory = [ctl.step(_frames(1)[0]) for _ in ranks]
    ctl = ArmController.from_weights(cfg, None, max_steps=20, avoid_revisits=False)
    _scripted(ctl, ranks)
    greedy = [ctl.step(_frames(1)[0]) for _ in ranks[:5]]
    # U R D L goes round a square back to the start; then U (visited) and R (visited) give way to L.
    assert [d.action for d in with_memory] == [U, R, D, L, L, R]
    assert [d.revisit_avoided for d in with_memory] == [False] * 4 + [True, False]
    assert with_memory[-1].centred and not any(d.centred for d in with_memory[:-1])
    # Without the memory the same Q-values go round again.
    assert [d.action for d in greedy] == [U, R, D, L, U] and not any(d.revisit_avoided for d in greedy)


def test_with_the_stop_action_the_memory_keeps_the_undo_as_centred_and_the_stop_as_a_free_choice():
    """With env.stop_action an undo still ends the approach (a policy that passed the point to
    stop on wants back to it); a move back into a longer loop gives way to the next-best action,
    the stop included; a new approach forgets the points."""
    cfg = make_cfg("model=ann", "seq=variable", "env.stop_action=true")
    ctl = ArmController.from_weights(cfg, None, max_steps=20, avoid_revisits=True)
    _scripted(ctl, [[U], [D]])
    d = [ctl.step(_frames(1)[0]) for _ in range(2)]
    assert [x.centred for x in d] == [False, True] and not d[1].revisit_avoided
    ctl.reset()
    ranks = [[U], [R], [D], [L], [U, STOP, R]]
    _scripted(ctl, ranks)
    d = [ctl.step(_frames(1)[0]) for _ in ranks]
    assert [x.action for x in d] == [U, R, D, L, STOP] and d[-1].revisit_avoided and d[-1].centred and d[-1].done
    assert d[-1].step_cm == 0.0 and not any(x.centred for x in d[:-1])


def test_bgr_frames_are_converted(trained_run):
    rgb = _frames(1)[0]
    a = ArmController(trained_run).preprocess(rgb)
    b = ArmController(trained_run, bgr=True).preprocess(np.ascontiguousarray(rgb[..., ::-1]))
    assert np.array_equal(a, b)


def test_simulated_camera_faults_and_arm_errors(small_scene):
    arm = SimulatedArm(small_scene, np.array([600.0, 500.0]))
    clean = SimulatedCamera(arm, 40.0).read()
    assert clean.shape == (240, 240, 3)
    arm.move(3, 4.0)  # right, 4 cm: exactly 80 px at 20 px/cm without errors
    assert np.allclose(arm.position_px, [680.0, 500.0])
    moved = SimulatedCamera(arm, 40.0).read()
    blurred = SimulatedCamera(arm, 40.0, faults=CameraFaults(blur_px=1.0)).read()
    assert not np.array_equal(moved, blurred)
    cam = SimulatedCamera(arm, 40.0, faults=CameraFaults(white_balance=0.2, exposure=0.3), rng=np.random.default_rng(3))
    cam.new_approach()
    assert not np.allclose(cam.gains, 1.0) and not np.array_equal(cam.read(), moved)
    swaying = SimulatedArm(small_scene, np.array([600.0, 500.0]), sway_cm=1.0)
    swaying.move(3, 4.0)
    assert not np.allclose(swaying.position_px, [680.0, 500.0])


def test_reach_limit_is_the_best_point_within_the_step_budget(small_scene):
    t, ppc = np.asarray(small_scene.target_px, dtype=float), small_scene.px_per_cm
    assert reach_limit_cm(small_scene, t, 4.0, 10) == 0.0
    assert reach_limit_cm(small_scene, t + [50 * ppc, 0], 4.0, 10) == pytest.approx(10.0)  # 10 steps of 4 cm short
    assert reach_limit_cm(small_scene, t + [2 * ppc, 0], 4.0, 10) == pytest.approx(2.0)  # between two lattice points
    # The budget is shared by both axes: 8 cm off and 40 cm off needs 12 moves; 1 + 9 leave (4, 4) cm.
    assert reach_limit_cm(small_scene, t + [8 * ppc, 40 * ppc], 4.0, 10) == pytest.approx(4 * 2 ** 0.5)


def test_reach_limit_with_fine_moves_matches_a_search_over_move_sequences(small_scene):
    t, ppc = np.asarray(small_scene.target_px, dtype=float), small_scene.px_per_cm
    moves = [(4, 0), (-4, 0), (0, 4), (0, -4), (1, 0), (-1, 0), (0, 1), (0, -1)]  # in cm: steps of 4 and 1
    reach, frontier = {(0, 0)}, {(0, 0)}
    for _ in range(6):
        frontier = {(x + dx, y + dy) for x, y in frontier for dx, dy in moves} - reach
        reach |= frontier
    for off in [(0.0, 0.0), (2.5, 0.0), (17.3, -5.2), (30.0, 30.0), (-9.5, 13.0)]:
        best = min(np.hypot(off[0] + x, off[1] + y) for x, y in reach)
        got = reach_limit_cm(small_scene, t + np.asarray(off) * ppc, 4.0, 6, fine_step_cm=1.0)
        assert got == pytest.approx(best), off
    # Fine moves can only help: never above the four-move bound.
    assert reach_limit_cm(small_scene, t + [9.5 * ppc, 0], 4.0, 6, 1.0) < reach_limit_cm(small_scene, t + [9.5 * ppc, 0], 4.0, 6)


def test_robot_protocol_and_cli(trained_run, small_scene, capsys):
    ctl = ArmController(trained_run, max_steps=10)
    starts = edge_starts(small_scene, 8)
    assert starts.shape == (8, 2)
    res = run_protocol(ctl, small_scene, starts, faults=False)
    assert len(res["final_distance_cm"]) == 8 and all(len(p) <= 11 for p in res["paths"])
    # A clean arm lands exactly on its lattice, so no start ends below what 10 steps can reach.
    assert all(f >= lim - 1e-9 for f, lim in zip(res["final_distance_cm"], res["reach_limit_cm"]))
    # The command in this process, as its __main__ runs it (a new interpreter's exit code 2: below).
    capsys.readouterr()
    assert deploy_main([f"run={trained_run}", "starts=4"]) == 0
    report = json.loads((trained_run / "robot_protocol.json").read_text())
    assert report["starts"] == 4 and {"clean", "with_faults"} <= set(report)
    assert len(report["clean"]["moves"]) == 4 and all(0 <= report["clean"][k] <= 1 for k in ("moves_closer", "moves_steepest"))
    assert (trained_run / "robot_protocol.png").is_file() and "with faults" in capsys.readouterr().out
    # Another seed of the faults and the sway: its own files, the default's left as they were.
    assert deploy_main([f"run={trained_run}", "starts=4", "seed=3"]) == 0
    other = json.loads((trained_run / "robot_protocol_seed3.json").read_text())
    assert other["seed"] == 3 and other["clean"] == report["clean"] and other["with_faults"] != report["with_faults"]
    assert json.loads((trained_run / "robot_protocol.json").read_text()) == report
    assert (trained_run / "robot_protocol_seed3.png").is_file()
    # With the memory of the points visited: its own files, and how many moves it replaced.
    assert deploy_main([f"run={trained_run}", "starts=4", "eval.avoid_revisits=true"]) == 0
    memory = json.loads((trained_run / "robot_protocol_revisits.json").read_text())
    assert memory["avoid_revisits"] is True and all(isinstance(n, int) for n in memory["revisits_avoided"].values())
    assert json.loads((trained_run / "robot_protocol.json").read_text()) == report
    r = subprocess.run([sys.executable, "-m", "armnet_rl.deploy", "run=/nonexistent"], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 2 and "not a directory" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    for args, message in (([f"run={trained_run}", "starts=x"], "starts='x' is not valid"),
                          ([f"run={trained_run}", "env.nonsense=1"], "env.nonsense=1 is not valid: Key 'nonsense'")):
        fails_in_process(lambda: deploy_main(args), message, capsys)


def test_controller_latency_bench_runs_the_shipped_policies_in_closed_loop():
    from armnet_rl.lab.bench.deploy_bench import main

    out = main(["starts=2", "steps=3"])
    ann, sd = out["pretrained/far_ann"], out["pretrained/far_variable_sparse"]
    assert set(ann) >= {"dense", "ann_dense_floor_ms"} and set(sd) >= {"events", "dense"}
    assert 2 <= sd["frames"] <= 6 and 0 < sd["events"]["synops_per_frame_mean"] < 1_612_120
    assert out["events_over_ann_dense_median"] > 0
    with pytest.raises(ConfigError, match="starts=0 is not valid: expected a number >= 1"):
        main(["starts=0"])


def test_controller_engine_is_checked():
    with pytest.raises(ValueError, match="engine must be one of"):
        ArmController.from_weights(make_cfg("model=sigma_delta"), None, engine="fast")
    with pytest.raises(ValueError, match="avoid_revisits must be True, False or None"):
        ArmController.from_weights(make_cfg("model=ann"), None, avoid_revisits="yes")
    with pytest.raises(ValueError, match="sigma-delta network on the CPU"):
        ArmController.from_weights(make_cfg("model=ann"), None, engine="events")
    assert ArmController.from_weights(make_cfg("model=ann"), None).engine == "dense"


def _copy_shipped(name: str, tmp_path):
    """A copy of ``pretrained/NAME``, so that an evaluation's files stay out of the repository;
    checked to be what a shipped policy is: no training state, under 2 MB."""
    run = tmp_path / name
    shutil.copytree(ROOT / "pretrained" / name, run)
    assert not (run / "checkpoints" / "last.pt").exists()
    assert sum(f.stat().st_size for f in run.rglob("*") if f.is_file()) < 2 * 1024 * 1024
    return run


def test_a_shipped_policy_loads_and_centres_without_training(tmp_path):
    """pretrained/far_variable_sparse: config + best.pt, no training state; evaluate.py and the
    controller load it on a fresh clone."""
    run = _copy_shipped("far_variable_sparse", tmp_path)
    r = subprocess.run([sys.executable, str(ROOT / "evaluate.py"), f"run={run}", "eval.starts=40"], capture_output=True,
                       text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    res = json.loads((run / "eval_far_variable.json").read_text())
    assert res["success_rate"] >= 0.95 and res["synops_exact_per_decision"] < res["ann_macs_per_decision"] / 5
    ctl = ArmController(run)
    assert ctl.qnet.max_len is None and ctl.qnet.motion_compensation
    assert ctl.step(_frames(1)[0]).q_values.shape == (4,)


def test_the_deploy_command_runs_the_shipped_sparse_policy_as_the_readme_reports(tmp_path, capsys):
    """``python -m armnet_rl.deploy run=pretrained/far_variable_sparse`` (pretrained/README.md's
    second command) on a fresh clone: the robot protocol, clean and with faults and sway, ends
    where the README says (Sparse by training, "Camera faults": 5.83 and 5.59 cm), against the
    4.29 cm that 10 moves can reach at best. The protocol is seeded, so the figures are exact."""
    run = _copy_shipped("far_variable_sparse", tmp_path)
    capsys.readouterr()
    assert deploy_main([f"run={run}"]) == 0
    rep = json.loads((run / "robot_protocol.json").read_text())
    assert rep["starts"] == 8 and rep["max_steps"] == 10 and round(rep["mean_reach_limit_cm"], 2) == 4.29
    assert round(rep["clean"]["mean_final_distance_cm"], 2) == 5.83
    assert round(rep["with_faults"]["mean_final_distance_cm"], 2) == 5.59
    assert "clean camera: 5.83 cm, with faults: 5.59 cm" in capsys.readouterr().out


def test_the_shipped_robot_policy_ends_each_clean_protocol_start_on_its_best_point():
    """pretrained/far_robot (the sparse robot recipe with the stop, faults on half the episodes and
    the detour cost; README, "The robot's ten steps"): through the event-driven controller and the
    simulated camera, each of the 8 edge starts ends on the point nearest the target that 10 moves
    can reach, as the README reports (1.00x the best reachable)."""
    ctl = ArmController(ROOT / "pretrained" / "far_robot")
    assert ctl.engine == "events" and ctl.scenario.stop_action and ctl.qnet.max_len is None
    scene = make_scene(ctl.cfg.env.scene)
    res = run_protocol(ctl, scene, edge_starts(scene, 8), faults=False)
    np.testing.assert_allclose(res["final_distance_cm"], res["reach_limit_cm"], atol=1e-6)


def test_the_shipped_panels_policy_centres_panels_it_never_saw(tmp_path):
    """pretrained/panels_ann (README, "Panels it has not seen"): trained on 128 drawn panels of the
    wide decoys family, it centres every start of the held-out hard family's hardest panel and of
    an unseen panel of its own family, as its full-grid figures (100.00% each) say, on 64 of each
    grid's starts."""
    run = _copy_shipped("panels_ann", tmp_path)
    res = reevaluate([f"run={run}", "eval.starts=64", "eval.panels=[hard-9,decoys_wide-201]"])
    assert set(res["by_panel"]) == {"hard-9", "decoys_wide-201"}
    for name, panel in res["by_panel"].items():
        assert panel["n_starts"] == 64 and panel["success_rate"] == 1.0, (name, panel)
        assert panel["mean_error_cm"] < panel["lattice_limit_cm"] + 0.3, (name, panel)
