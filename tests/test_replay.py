"""The replay buffer stores each camera frame once and gives back the collector's frame stacks."""
from __future__ import annotations

import pytest
import torch

from armnet_rl.errors import RunError
from test_training import make_cfg

# Few envs and two steps per batch (a stack of 5 spans three batches), short episodes (many
# resets), a buffer of 40 transitions that wraps several times in 30 batches.
TINY = ["env.num_envs=4", "collector.frames_per_batch=8", "collector.init_random_frames=0", "env.max_steps=4",
        "buffer.capacity=40", "train.frames=10000", "progress=false"]


def _collect(cfg, tmp_path, batches: int):
    from armnet_rl.training import build, collect

    p = build(cfg, tmp_path)
    it, frames = iter(p.collector), 0
    try:
        for _ in range(batches):
            data = collect(p, it, frames)
            frames += data.numel()
            yield p, data
    finally:
        p.collector.shutdown()


@pytest.mark.parametrize("mode", [("seq=fixed",), ("seq=variable",), ("model=ann", "seq=variable"),
                                  ("seq=robot", "seq.learner=stored"), ("seq=fixed", "buffer.storage=memmap"),
                                  ("seq=robot", "seq.learner=stored", "buffer.storage=memmap")],
                         ids=["fixed", "window", "single", "stored", "fixed-memmap", "stored-memmap"])
def test_stacks_come_back_bit_for_bit(tmp_path, mode):
    cfg = make_cfg("model=sigma_delta", *mode, *TINY)
    expected, ended = {}, 0  # buffer row -> the observation and next observation the collector gave
    for p, data in _collect(cfg, tmp_path, 30):
        keys = [ring.key for ring in p.agent.rings()]  # the frames, and the stored-state learner's states
        index = p.agent.store(data)
        flat = data.reshape(-1)
        for i, row in enumerate(index.tolist()):
            expected[row] = flat[i].select(*keys, *(("next", k) for k in keys)).clone()
        ended += int(data["next", "done"].sum())
        got = p.agent.buffer[index]
        for k in keys:
            assert (got[k] == flat[k]).all() and (got["next", k] == flat["next", k]).all()
    assert ended >= 20 and all(ring.written > ring.capacity for ring in p.agent.rings())  # resets, and the rings wrapped
    rows = sorted(expected)
    got = p.agent.buffer[torch.tensor(rows)]  # every row still held, after the wrap-arounds
    want = torch.stack([expected[r] for r in rows])
    for k in keys:
        assert (got[k] == want[k]).all() and (got["next", k] == want["next", k]).all()
        assert k not in p.agent.buffer.storage[0].keys()  # the rows hold numbers, not frames or states
    if p.agent.states is not None:
        # A state is stored once: the ring holds one per transition (none for an episode's first,
        # the zero state) and the in-flight margin, where the rows held a state and a next state.
        state = sum(v.numel() * v.element_size() for v in flat[0]["sd_state"].values(True, True))
        assert p.agent.states.capacity == 40 + 2 * 8
        without_frames = p.agent.bytes_per_transition() - p.agent.frames.frame_bytes() / 40
        assert (p.agent.states.capacity / 40) * state < without_frames < (p.agent.states.capacity / 40) * state + 2000
    if "buffer.storage=memmap" in mode:  # both storages are files under the run directory
        assert any((tmp_path / "frame_storage").rglob("*.memmap")) and any((tmp_path / "buffer_storage").rglob("*.memmap"))
        assert (p.agent.states is not None) == any((tmp_path / "state_storage").rglob("*.memmap"))


def test_fixed_mode_keeps_one_frame_per_transition(tmp_path):
    cfg = make_cfg("model=sigma_delta", "seq=fixed", *TINY[:-2], "buffer.capacity=100000", "train.frames=40000")
    for p, data in _collect(cfg, tmp_path, 1):
        p.agent.store(data)
    frame = 3 * 40 * 40
    # 1.25 frames (the reserve for episode starts) and the in-flight margin, over 40k rows; a
    # whole stack and the next one would be 10 frames.
    assert frame * 1.25 < p.agent.bytes_per_transition() < frame * 1.25 + 400


def test_too_many_episode_starts_stop_the_run(tmp_path):
    cfg = make_cfg("model=ann", "seq=fixed", *TINY, "env.max_steps=1", "buffer.frame_reserve=0")
    with pytest.raises(RunError, match="buffer.frame_reserve=0"):
        for p, data in _collect(cfg, tmp_path, 40):
            p.agent.store(data)


def test_bench_replay_reports_the_buffer_against_the_stacks_stored_whole():
    # In this process: the bench's figures are its own buffer's, measured on it (a new interpreter
    # would add 8 s of imports to each). Its exit code 2 on a bad value: test_reliability.
    from armnet_rl.lab.bench import replay_bench

    out = replay_bench.main(["capacity=2000", "samples=5"])
    frame = 3 * 40 * 40
    assert out["capacity"] == 2000 and out["frames_written"] >= 2000  # each transition's next frame, and resets
    assert out["stacks_bytes_per_transition"] > 10 * frame  # five frames and the next five
    assert frame < out["bytes_per_transition"] < out["stacks_bytes_per_transition"] / 3
    assert out["rss_full_mb"] > 0 and out["sample_ms"] > 0
    # The stored-state learner: each state once, where the rows held a state and a next state.
    out = replay_bench.main(["learner=stored", "capacity=1600", "samples=5"])
    assert out["learner"] == "stored" and out["stacks_bytes_per_transition"] > 2 * 72_000  # two states of 18,246 numbers
    assert out["bytes_per_transition"] < 0.62 * out["stacks_bytes_per_transition"]  # one state, 1.2 with the margin


@pytest.mark.parametrize("mode", [("model=sigma_delta", "seq=fixed"), ("model=ann", "seq=variable"),
                                  ("model=sigma_delta", "seq=variable"),
                                  ("model=sigma_delta", "seq=robot", "seq.learner=stored", "model.motion_compensation=true")],
                         ids=["fixed", "single", "window", "stored"])
def test_n_step_transitions_against_the_trajectories(tmp_path, mode):
    """Each stored n-step transition against its env's whole trajectory, step by step: the
    discounted sum of the next n rewards (fewer at an episode's end), the steps, the done flags
    of the window's last step, and the observation n steps on, across batch boundaries; with a
    carried state, the learner's window or the policy's state and move there too."""
    n, gamma = 3, 0.9
    cfg = make_cfg(*mode, *TINY, f"loss.n_steps={n}", f"loss.gamma={gamma}")
    batches, rows = [], []
    for p, data in _collect(cfg, tmp_path, 12):  # 2 steps per batch: every window spans batches
        keys = [ring.key for ring in p.agent.rings()]
        index = p.agent.store(data)
        batches.append(data.clone())
        rows.append(p.agent.buffer[index] if len(index) else None)
    traj = torch.cat(batches, dim=1)  # [E, 24]: each env's steps in order
    E, T = batches[0].batch_size
    assert rows[0] is None and rows[1].shape[0] == E * (2 * T - n)  # each env's last n steps wait for their future
    ended = terminated_windows = 0
    for b, got in enumerate(rows):
        if got is None:
            continue
        t0 = max(0, b * T - n)
        got = got.reshape(E, -1)
        for e in range(E):
            for j in range(got.shape[1]):
                t, row = t0 + j, got[e, j]
                done = traj["next", "done"][e, :, 0]
                k = next((i + 1 for i in range(n) if t + i >= traj.shape[1] or done[t + i]), n)
                reward = sum(gamma ** i * float(traj["next", "reward"][e, t + i]) for i in range(k))
                assert int(row["steps_to_next_obs"]) == k
                assert float(row["next", "reward"]) == pytest.approx(reward, rel=1e-5, abs=1e-5)
                end = t + k - 1
                for key in ("done", "terminated", "truncated"):
                    assert bool(row["next", key]) == bool(traj["next", key][e, end])
                for key in keys:  # the observation, the learner's window or the stored state
                    assert (row[key] == traj[key][e, t]).all()
                    assert (row["next", key] == traj["next", key][e, end]).all()
                if "move" in row.keys():
                    assert torch.equal(row["next", "move"], traj["next", "move"][e, end])
                ended += bool(done[t : t + k].any())
                terminated_windows += bool(row["next", "terminated"]) and k > 1
    assert ended >= 10 and terminated_windows >= 1  # windows cut by episode ends, some by a termination
