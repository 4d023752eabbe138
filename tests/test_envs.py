"""The centring task: rules, Gymnasium conformance, vector env, TorchRL env."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import armnet_rl  # noqa: F401  (importing registers the env)
from armnet_rl.envs import PanelCenteringEnv, PanelCenteringVectorEnv, make_env
from armnet_rl.errors import ConfigError
from armnet_rl.camera import Camera
from armnet_rl.scene import builtin_panel
from armnet_rl.task import RandomStarts, build_task, scenario_from

UP, DOWN, LEFT, RIGHT = range(4)


def test_registered_env_passes_gymnasium_check_env(small_scene):
    from gymnasium.utils.env_checker import check_env

    env = gym.make("armnet_rl/PanelCentering-v0", scenario="far", scene=small_scene)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (3, 40, 40) and obs.dtype == np.uint8
    assert set(info) >= {"distance_cm", "position_px", "success"}


def test_grid_counts_are_the_papers(full_scene):
    far = PanelCenteringEnv("far", scene=full_scene)
    close = PanelCenteringEnv("close", scene=full_scene)
    assert far.unwrapped.grid_starts.shape == (3672, 2)
    assert close.unwrapped.grid_starts.shape == (4992, 2)
    g = far.grid_starts
    # 1 cm spacing, inside the panel
    assert np.allclose(np.diff(np.unique(g[:, 0])), 100) and np.allclose(np.diff(np.unique(g[:, 1])), 100)
    assert g.min() >= 0 and g[:, 0].max() <= 6797 and g[:, 1].max() <= 5398


@pytest.mark.parametrize("px_per_cm", [8.0, 20.0, 40.0])
def test_the_grid_lies_on_the_panel_at_every_resolution(full_scene, px_per_cm):
    """The far grid (1 cm apart) is the same 68 x 54 points at any px per cm, each on the panel,
    also where the panel is a whole number of spacings wide (1360 px at 20 px/cm: once a column
    half a px outside it, which every move but one inwards ended as leaving the panel)."""
    from armnet_rl.task import grid_starts

    scene = full_scene.rescaled(px_per_cm)
    w, h = scene.size_px
    g = grid_starts(scene, scenario_from("far"))
    assert g.shape == (3672, 2), (scene.size_px, g.shape)
    assert g.min() >= 0 and g[:, 0].max() <= w - 1 and g[:, 1].max() <= h - 1
    assert np.allclose(np.diff(np.unique(g[:, 0])), px_per_cm, atol=1) and np.allclose(np.diff(np.unique(g[:, 1])), px_per_cm, atol=1)


def test_grid_start_walks_the_grid_in_order(small_scene):
    env = PanelCenteringEnv("far", scene=small_scene, start="grid")
    seen = [env.reset()[1]["position_px"] for _ in range(len(env.grid_starts) + 2)]
    assert np.array_equal(np.array(seen[:-2]), env.grid_starts)
    assert np.array_equal(seen[-2], env.grid_starts[0])  # wraps around


def _env_at(scene, offset_cm, **kw):
    env = PanelCenteringEnv("far", scene=scene, **kw)
    start = np.array(scene.target_px) + np.array(offset_cm) * scene.px_per_cm
    env.reset(options={"start_px": start})
    return env


def test_reward_is_plus_one_closer_minus_one_otherwise(small_scene):
    env = _env_at(small_scene, (12.0, 8.0))
    _, r, term, trunc, _ = env.step(LEFT)  # closer in x
    assert (r, term, trunc) == (1.0, False, False)
    _, r, *_ = env.step(DOWN)  # farther in y (y grows downward)
    assert r == -1.0
    _, r, *_ = env.step(UP)
    assert r == 1.0


def test_success_terminates_with_final_reward(small_scene):
    env = _env_at(small_scene, (4.0, 0.0))  # one step right of the target
    _, r, term, trunc, info = env.step(LEFT)
    assert term and not trunc and info["success"] and info["distance_cm"] < 1e-9
    assert r == pytest.approx(1.0 + 5.0 + 10.0)  # distance 0: the whole final reward, and the success bonus
    env = _env_at(small_scene, (6.5, 0.0), success_radius_cm=3.0, final_reward_scale=2.0, success_reward=0.5)
    _, r, term, _, info = env.step(LEFT)
    assert term and info["success"] and info["distance_cm"] == pytest.approx(2.5)
    assert r == pytest.approx(1.0 + 2.0 * (1 - 2.5 / 3.0) + 0.5)  # scale * (1 - d / radius) + bonus


def test_leaving_the_panel_terminates_without_success(small_scene):
    env = PanelCenteringEnv("far", scene=small_scene)
    env.reset(options={"start_px": (2.0, 500.0)})
    _, r, term, trunc, info = env.step(LEFT)
    assert term and not trunc and not info["success"]
    assert info["distance_cm"] > 6.0 and r == pytest.approx(-1.0 - 5.0)  # the penalty is bounded


def test_step_limit_truncates(small_scene):
    env = _env_at(small_scene, (20.0, 20.0), max_steps=3)
    outs = [env.step(a) for a in (LEFT, RIGHT, LEFT)]
    assert [o[3] for o in outs] == [False, False, True] and not any(o[2] for o in outs)


def test_random_starts_are_on_the_panel_and_reproducible(small_scene):
    env = PanelCenteringEnv("far", scene=small_scene)
    a = [env.reset(seed=5)[1]["position_px"]] + [env.reset()[1]["position_px"] for _ in range(20)]
    b = [env.reset(seed=5)[1]["position_px"]] + [env.reset()[1]["position_px"] for _ in range(20)]
    assert np.array_equal(a, b)
    a = np.array(a)
    assert (a >= 0).all() and (a[:, 0] < 1360).all() and (a[:, 1] < 1080).all()


def test_vector_env_is_bit_identical_to_single_envs(small_scene):
    n, steps = 6, 40
    rng = np.random.default_rng(1)
    vec = PanelCenteringVectorEnv(n, "far", scene=small_scene)
    singles = [PanelCenteringEnv("far", scene=small_scene) for _ in range(n)]
    starts = rng.uniform((0, 0), (1360, 1080), (n, 2)).round()
    obs_v, _ = vec.reset(options={"start_px": starts})
    obs_s = [e.reset(options={"start_px": s})[0] for e, s in zip(singles, starts)]
    assert np.array_equal(obs_v, np.stack(obs_s))
    for _ in range(steps):
        actions = rng.integers(0, 4, n)
        ov, rv, tv, uv, iv = vec.step(actions)
        outs = [e.step(a) for e, a in zip(singles, actions)]
        assert np.array_equal(ov, np.stack([o[0] for o in outs]))
        assert np.array_equal(rv, [o[1] for o in outs])
        assert np.array_equal(tv, [o[2] for o in outs]) and np.array_equal(uv, [o[3] for o in outs])
        assert np.array_equal(iv["distance_cm"], [o[4]["distance_cm"] for o in outs])
        done = tv | uv
        if done.any():
            new = rng.uniform((0, 0), (1360, 1080), (int(done.sum()), 2)).round()
            obs_r, _ = vec.reset(options={"reset_mask": done, "start_px": new})
            last = [o[0] for o in outs]
            for i, s in zip(np.flatnonzero(done), new):
                last[i] = singles[i].reset(options={"start_px": s})[0]
            # A partial reset renders only the envs it moved; every row is still the env's view.
            assert np.array_equal(obs_r, np.stack(last))


def test_vector_env_same_step_autoreset(small_scene):
    vec = PanelCenteringVectorEnv(2, "far", scene=small_scene, autoreset_mode="same_step")
    t = np.array(small_scene.target_px)
    vec.reset(seed=0, options={"start_px": [t + (80.0, 0.0), t + (400.0, 400.0)]})
    obs, r, term, trunc, info = vec.step(np.array([LEFT, LEFT]))
    assert term.tolist() == [True, False]
    assert info["_final_obs"].tolist() == [True, False] and info["final_info"]["success"][0]
    assert not np.array_equal(info["position_px"][0], t)  # already restarted


@pytest.mark.parametrize("seq", ["fixed", "variable"])
def test_torchrl_env_specs_and_rollout(small_scene, seq):
    from torchrl.envs.utils import check_env_specs

    env = make_env("far", seq, num_envs=3, scene=small_scene, seed=0)
    check_env_specs(env)
    td = env.rollout(30, break_when_any_done=False)
    obs = td["observation"]
    assert obs.dtype == torch.uint8
    if seq == "fixed":
        assert obs.shape == (3, 30, 5, 3, 40, 40)
        # At reset the first frame is repeated into all five slots.
        first = td[:, 0]["observation"]
        assert (first == first[:, -1:]).all()
        # The stack shifts by one per step, the newest frame last (episodes that go on).
        going = ~td["next", "done"].squeeze(-1)
        now, nxt = td["observation"][going], td["next", "observation"][going]
        assert going.sum() > 10
        assert torch.equal(nxt[:, :-1], now[:, 1:])
        assert not torch.equal(nxt[:, -1], now[:, -1])
    else:
        assert obs.shape == (3, 30, 3, 40, 40)
        assert td[:, 0]["is_init"].all()
    assert {"step_count", "episode_reward", "distance_cm", "success", "position_px"} <= set(td.keys())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(scenario="middle"), "unknown scenario 'middle'"),
        (dict(step_cm=0.0), "step_cm must be a number > 0"),
        (dict(step_cm=-2.0), "step_cm must be a number > 0"),
        (dict(view_cm=45.0), "does not fit the padded scene"),
        (dict(max_steps=0), "max_steps must be an integer >= 1"),
        (dict(start="corner"), "start must be 'random', 'grid', a RandomStarts or an array"),
        (dict(spin=3), "unknown scenario fields"),
    ],
)
def test_bad_env_arguments_raise_before_work(small_scene, kwargs, match):
    with pytest.raises(ValueError, match=match):
        PanelCenteringEnv(scene=small_scene, **kwargs)


def test_scenario_defaults_follow_the_paper():
    far, close = scenario_from("far"), scenario_from("close")
    assert (far.view_cm, close.view_cm) == (40.0, 20.0)
    # Every lattice of moves has a point inside the success radius.
    assert far.success_radius_cm > far.step_cm / np.sqrt(2) and close.success_radius_cm > close.step_cm / np.sqrt(2)


def test_varying_views_scale_step_radius_and_limit_per_episode(small_scene):
    """Each episode draws its view; its step, success radius and step limit follow the view,
    and its frames are that view's camera image."""
    env = PanelCenteringVectorEnv(64, "varying", small_scene, views_cm=(20.0, 30.0, 40.0))
    obs, info = env.reset(seed=0)
    task = env.task
    assert set(np.unique(info["view_cm"])) == {20.0, 30.0, 40.0}  # 64 draws of 3 views
    for i in range(64):
        assert np.array_equal(obs[i], task.cameras[task.view[i]].observe(task.positions[i : i + 1])[0])
    before = task.positions.copy()
    _, _, _, _, info = env.step(np.full(64, RIGHT))
    moved_cm = (task.positions - before)[:, 0] / small_scene.px_per_cm
    np.testing.assert_allclose(moved_cm, info["view_cm"] / 10)  # 4 cm at 40, 2 cm at 20
    np.testing.assert_allclose(task.radius_px / small_scene.px_per_cm, info["view_cm"] * 3.0 / 40)
    assert task.view_max_steps.tolist() == [100, 67, 50]
    assert env.scenario.longest_episode == 100
    # One view of the varying scenario plays as that view's own scenario.
    at20 = env.scenario.at_view(20.0)
    assert (at20.view_cm, at20.step_cm, at20.success_radius_cm, at20.max_steps, at20.views_cm) == (20.0, 2.0, 1.5, 100, None)


def test_rescaled_scene_keeps_the_panel_and_target(full_scene):
    small = full_scene.rescaled(40)
    assert small is full_scene.rescaled(40.0)  # made once, so cameras share their tables
    assert small.size_px == (round(6798 * 0.4), round(5399 * 0.4)) and small.px_per_cm == 40
    np.testing.assert_allclose(np.array(small.target_px) / 40, np.array(full_scene.target_px) / 100, atol=0.02)
    assert small.pad_px == 800
    with pytest.raises(ValueError, match="px_per_cm"):
        full_scene.rescaled(0)


def test_fine_action_set_moves_a_quarter_step_paid_per_cm(small_scene):
    """env.actions=fine: actions 4-7 move by the fine step, their reward is scaled by length,
    and the lattice the policy can reach is the fine one."""
    env = _env_at(small_scene, (12.0, 8.0), fine_step_cm=1.0, success_radius_cm=0.75)
    assert env.action_space.n == 8
    x0 = env.unwrapped.task.positions[0, 0]
    _, r, *_ = env.step(6)  # fine left: closer in x by 1 cm
    assert r == pytest.approx(0.25) and env.unwrapped.task.positions[0, 0] == pytest.approx(x0 - 20.0)
    _, r, *_ = env.step(7)  # fine right: back, farther
    assert r == pytest.approx(-0.25)
    _, r, *_ = env.step(LEFT)  # a coarse move keeps +1
    assert r == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"integers in \[0, 8\)"):
        env.unwrapped.task.step(np.array([8]))
    with pytest.raises(ValueError, match="fine_step_cm"):
        scenario_from("far", fine_step_cm=4.0)  # not finer than the step


def test_stop_action_ends_the_episode_and_succeeds_only_within_the_radius(small_scene):
    """env.stop_action=true: a fifth action, "stop"; entering the radius no longer ends the
    episode, a stop does (the final reward, and the bonus within the radius), and the camera does
    not move on it."""
    STOP = 4
    env = _env_at(small_scene, (4.0, 0.0), stop_action=True)  # one step right of the target
    assert env.action_space.n == 5 and env.unwrapped.task.scenario.action_names[STOP] == "stop"
    _, r, term, trunc, info = env.step(LEFT)  # onto the target: inside the radius, not yet a success
    assert (r, term, trunc, info["success"]) == (1.0, False, False, False) and info["distance_cm"] < 1e-9
    p = env.unwrapped.task.positions.copy()
    _, r, term, trunc, info = env.step(STOP)
    assert term and not trunc and info["success"] and r == pytest.approx(5.0 + 10.0)  # final reward at d = 0, bonus
    assert (env.unwrapped.task.positions == p).all() and info["move"] == -1  # no move: nothing to compensate
    env = _env_at(small_scene, (4.5, 0.0), success_radius_cm=3.0, stop_action=True)
    _, r, term, _, info = env.step(STOP)  # outside the radius (4.5 cm): ends without success
    assert term and not info["success"] and r == pytest.approx(5.0 * (1 - 4.5 / 3.0))
    env = _env_at(small_scene, (4.0, 0.0), stop_action=True, max_steps=2)
    outs = [env.step(a) for a in (LEFT, RIGHT)]  # inside, then out again: the step limit truncates
    assert [o[2] for o in outs] == [False, False] and outs[1][3] and not outs[1][4]["success"]
    with pytest.raises(ValueError, match=r"integers in \[0, 5\)"):
        env.unwrapped.task.step(np.array([5]))
    with pytest.raises(ValueError, match="stop_action must be true or false"):
        scenario_from("far", stop_action="yes")
    assert scenario_from("far", stop_action=True, fine_step_cm=1.0).n_actions == 9


def test_detour_cost_charges_each_action_what_it_gives_away_against_the_best_one(small_scene):
    """env.detour_cost (beyond the paper): from (23, 30) cm both up and left go closer and pay +1
    in the paper's game; with the cost, up (along the larger offset) keeps its +1 and left pays
    the cost times how much farther it leaves the view (in 4 cm steps), a move away more still."""
    def reward(offset, action, **kw):
        return _env_at(small_scene, offset, **kw).step(action)[1]

    best = np.hypot(23, 26)  # after the move up
    for cost in (0.0, 1.0, 2.5):
        assert reward((23.0, 30.0), UP, detour_cost=cost) == pytest.approx(1.0)
        assert reward((23.0, 30.0), LEFT, detour_cost=cost) == pytest.approx(1.0 - cost * (np.hypot(19, 30) - best) / 4)
        assert reward((23.0, 30.0), DOWN, detour_cost=cost) == pytest.approx(-1.0 - cost * (np.hypot(23, 34) - best) / 4)
    # With the stop, staying put is an action: 1 cm from the target it is the best one.
    STOP = 4
    assert reward((1.0, 0.0), STOP, stop_action=True, detour_cost=1.0) == pytest.approx(5.0 * (1 - 1 / 3) + 10.0)
    assert reward((1.0, 0.0), LEFT, stop_action=True, detour_cost=1.0) == pytest.approx(-1.0 - (3.0 - 1.0) / 4)
    # With the fine set, the fine moves count: the 1 cm move left lands on the target.
    fine = dict(fine_step_cm=1.0, success_radius_cm=0.75, detour_cost=1.0)
    assert reward((1.0, 0.0), 4 + LEFT, **fine) == pytest.approx(0.25 + 5.0 + 10.0)  # centred: final reward, bonus
    assert reward((1.0, 0.0), LEFT, **fine) == pytest.approx(-1.0 - 3.0 / 4)
    for bad in (-0.5, float("nan"), True):
        with pytest.raises(ConfigError, match=f"detour_cost must be a number >= 0, got {bad!r}"):
            scenario_from("far", detour_cost=bad)


def test_move_reward_distance_pays_the_gain_so_an_unseen_gain_is_not_worth_a_move(small_scene):
    """env.move_reward=distance (beyond the paper) pays a move the distance it gains, in 4 cm steps;
    the paper's sign pays +1 for any gain. Between two points 2.01 and 1.99 cm from the target
    (both inside the 3 cm radius), the paper's reward makes a move to the nearer one and a stop
    there worth more than stopping now (discount 0.95): the near-tie the close view's greedy
    policies circled on. With the distance, stopping at once is worth more."""
    def rewards(offset, actions, **kw):
        env = _env_at(small_scene, offset, **kw)
        return [env.step(a)[1] for a in actions]

    STOP, gamma = 4, 0.95
    for kind, move in (("sign", 1.0), ("distance", 0.02 / 4)):
        here, there = (5.0 * (1 - d / 3.0) + 10.0 for d in (2.01, 1.99))  # the stop's final reward and bonus
        assert rewards((2.01, 0.0), [LEFT, STOP], stop_action=True, move_reward=kind) == pytest.approx([move, there])
        assert rewards((2.01, 0.0), [STOP], stop_action=True, move_reward=kind) == pytest.approx([here])
        assert (move + gamma * there > here) == (kind == "sign")
    # A whole step straight at the target earns +1 either way, away -1; across, the gain in steps.
    assert rewards((12.0, 0.0), [LEFT, RIGHT], move_reward="distance") == pytest.approx([1.0, -1.0])
    assert rewards((12.0, 8.0), [LEFT], move_reward="distance") == pytest.approx([(np.hypot(12, 8) - np.hypot(8, 8)) / 4])
    # A fine move of 1 cm gains a quarter step at most; the cost composes with it.
    fine = dict(fine_step_cm=1.0, success_radius_cm=0.75, move_reward="distance")
    assert rewards((1.0, 0.0), [4 + LEFT], **fine) == pytest.approx([0.25 + 5.0 + 10.0])
    assert rewards((1.0, 0.0), [LEFT], **fine, detour_cost=1.0) == pytest.approx([-0.5 - 3.0 / 4])
    with pytest.raises(ConfigError, match=r"move_reward must be one of \['sign', 'distance'\], got 'gain'"):
        scenario_from("far", move_reward="gain")


def test_a_seeded_reset_on_the_grid_is_reproducible(small_scene):
    from gymnasium.utils.env_checker import check_env

    env = PanelCenteringEnv("far", scene=small_scene, start="grid")
    first = env.reset(seed=3)[1]["position_px"]
    env.reset()  # walks on to the next grid start
    assert np.array_equal(env.reset(seed=3)[1]["position_px"], first)
    check_env(PanelCenteringEnv("far", scene=small_scene, start="grid"), skip_render_check=True)


def test_a_panel_inside_the_success_radius_is_refused_at_once():
    from armnet_rl.scene import PanelScene

    tiny = PanelScene(np.zeros((20, 20, 3), np.uint8), px_per_cm=100.0, target_px=(10.0, 10.0), pad_px=2000)
    with pytest.raises(ValueError, match="every point of the 20 x 20 px panel lies within the success radius"):
        PanelCenteringEnv("far", scene=tiny)



def test_near_starts_put_that_fraction_of_episodes_near_the_target(small_scene):
    near_task = build_task("far", small_scene, 4, RandomStarts(0.5, 6.0), 40, False, {})
    plain = build_task("far", small_scene, 4, "random", 40, False, {})
    half = small_scene.cm_to_px(6.0)

    def in_box(starts):
        return np.mean(np.all(np.abs(starts - plain.target) <= half, axis=1))

    starts = near_task.draw_starts(4000, np.random.default_rng(0))
    assert np.all(near_task.distance_px(starts) >= near_task.view_radius_px.max()) and np.all(starts == np.floor(starts))
    # Half of them drawn in the box, plus the uniform half's own share of it.
    uniform_share = in_box(plain.draw_starts(4000, np.random.default_rng(1)))
    assert uniform_share < 0.3 and abs(in_box(starts) - (0.5 + 0.5 * uniform_share)) < 0.04
    # The default draws exactly the random numbers it always drew (the paper's runs stay the same).
    default = build_task("far", small_scene, 4, RandomStarts(), 40, False, {})
    assert np.array_equal(plain.draw_starts(50, np.random.default_rng(3)), default.draw_starts(50, np.random.default_rng(3)))


def test_near_starts_that_cannot_leave_the_success_radius_are_refused(small_scene):
    with pytest.raises(ConfigError, match="near_cm"):
        build_task("far", small_scene, 4, RandomStarts(0.5, 1.0), 40, False, {})
    with pytest.raises(ConfigError, match="near_fraction=2"):
        RandomStarts(2)


def _panels(*seeds, style="plain"):
    return [builtin_panel(seed=k, width_px=1360, height_px=1080, px_per_cm=20.0, pad_px=400, style=style) for k in seeds]


def test_training_on_several_panels_draws_one_per_episode_with_its_own_target_and_camera():
    panels = _panels(0, 1, 2)
    env = PanelCenteringVectorEnv(48, "far", panels)
    obs, info = env.reset(seed=0)
    task = env.task
    assert set(task.panel.tolist()) == {0, 1, 2}  # 48 draws of 3 panels
    targets = np.array([p.target_px for p in panels])
    assert len({t[0] for t in targets}) == 3  # the seeds move the target
    for i in range(48):
        k = task.panel[i]
        assert np.array_equal(obs[i], Camera(panels[k], 40.0).observe(task.positions[i : i + 1])[0])
        d = np.hypot(*(task.positions[i] - targets[k])) / 20.0
        assert info["distance_cm"][i] == pytest.approx(d)
        # A random start lies outside the success radius of every panel's target.
        assert (np.hypot(*(task.positions[i] - targets).T) / 20.0 >= 3.0).all()
    # The reward follows the env's own panel: a move towards its target pays +1.
    before = task.distance_px()
    _, reward, terminated, truncated, _ = env.step(np.full(48, RIGHT))
    going = ~(terminated | truncated)
    closer = task.distance_px() < before
    assert going.sum() > 40 and closer[going].any() and not closer[going].all()
    np.testing.assert_array_equal(reward[going], np.where(closer[going], 1.0, -1.0))
    # A partial reset gives every env its own panel's view, the moved ones and the others.
    mask = np.arange(48) % 3 == 0
    obs, _ = env.reset(options={"reset_mask": mask})
    for i in range(48):
        assert np.array_equal(obs[i], Camera(panels[task.panel[i]], 40.0).observe(task.positions[i : i + 1])[0])
    # Resets draw again: after more episodes every env has met more than one panel.
    seen = [set() for _ in range(48)]
    for _ in range(5):
        env.reset()
        for i, k in enumerate(task.panel.tolist()):
            seen[i].add(k)
    assert sum(len(s) > 1 for s in seen) > 40


def test_one_panel_draws_no_panel_numbers():
    # The paper's runs: a task of one panel draws exactly the random numbers it always drew.
    one = PanelCenteringVectorEnv(16, "far", _panels(0)[0])
    listed = PanelCenteringVectorEnv(16, "far", _panels(0))
    a, _ = one.reset(seed=4)
    b, _ = listed.reset(seed=4)
    assert np.array_equal(a, b) and np.array_equal(one.task.positions, listed.task.positions)
    assert np.array_equal(one.np_random.random(4), listed.np_random.random(4))


def test_panels_of_other_sizes_are_refused():
    small = builtin_panel(seed=1, width_px=680, height_px=540, px_per_cm=10.0, pad_px=200)
    with pytest.raises(ConfigError, match="must share one size and scale"):
        PanelCenteringVectorEnv(4, "far", _panels(0) + [small])


def test_near_starts_on_several_panels_lie_near_each_episode_s_own_target():
    """Each episode's panel is drawn before its start, so that half the starts fall in the box
    around that panel's own target, at the rate one panel has, and every start lies outside the
    success radius of every target."""
    panels = _panels(6, 8, 10, style="decoys")  # the targets 14.9, 29.2 and 50.4 cm from the left
    targets = np.array([p.target_px for p in panels])
    assert np.diff(np.sort(targets[:, 0])).min() > 2 * 6.0 * 20  # the boxes (half-side 6 cm) apart
    env = PanelCenteringVectorEnv(200, "far", panels, start=RandomStarts(0.5, 6.0))
    own, other, n = 0, 0, 0
    for seed in range(10):
        env.reset(seed=seed)
        t = env.task
        inside = np.all(np.abs(t.positions[:, None, :] - targets[None]) <= 6.0 * 20, axis=2)  # [N, P]
        own += inside[np.arange(200), t.panel].sum()
        other += (inside.sum(1) - inside[np.arange(200), t.panel]).sum()
        n += 200
        assert (np.hypot(*(t.positions[:, None, :] - targets[None]).transpose(2, 0, 1)) / 20.0 >= 3.0).all()
        assert set(t.panel.tolist()) == {0, 1, 2}
    uniform = (2 * 6.0 * 20) ** 2 / (1360 * 1080)  # a uniform start's chance to be in one box
    assert abs(own / n - (0.5 + 0.5 * uniform)) < 0.04 and other / n < 0.5 * 2 * uniform + 0.02


def test_render_shows_the_episodes_own_panel():
    env = PanelCenteringEnv("far", _panels(0, 1, 2), render_mode="rgb_array")
    seen = set()
    for seed in range(12):
        obs, _ = env.reset(seed=seed)
        frame = env.render()
        assert frame.shape == (160, 160, 3) and np.array_equal(frame[::4, ::4], obs.transpose(1, 2, 0))
        seen.add(int(env.task.panel[0]))
    assert len(seen) > 1
