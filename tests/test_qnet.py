"""The TensorDict Q-modules: modes, state in the TensorDict, resets, sequence mode, TorchRL wiring."""
import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Bounded, Composite, OneHot, Unbounded
from torchrl.envs import Compose, EnvBase, InitTracker, TensorDictPrimer
from torchrl.modules import EGreedyModule, QValueActor, set_recurrent_mode

from armnet_rl.qnet import FrameQNet, SigmaDeltaQNet, make_qnet, sequence_resets


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def sliding_frames(B=2, T=7):
    """uint8 ``[B, T, 3, 40, 40]``: a random scene seen through a window moving 1 px per frame."""
    scene = torch.randint(0, 256, (B, 3, 40 + T, 40 + T), dtype=torch.uint8)
    return torch.stack([scene[:, :, t : t + 40, t : t + 40] for t in range(T)], 1)


def twins(threshold=0.5, max_len=5):
    """A fixed-mode and a variable-mode sigma-delta module with the same weights."""
    fixed = make_qnet("sigma_delta", "fixed", threshold=threshold)
    variable = make_qnet("sigma_delta", "variable", threshold=threshold, max_len=max_len)
    variable.net.load_state_dict(fixed.net.state_dict())
    return fixed, variable


def run_steps(qnet, frames, is_init):
    """Act step by step as a collector does: returns Q ``[B, T, 4]`` and the steps' tensordicts."""
    B, T = frames.shape[:2]
    td = TensorDict(batch_size=[B])
    qs, tds = [], []
    for t in range(T):
        td = td.set("observation", frames[:, t]).set("is_init", is_init[:, t].view(B, 1))
        qnet(td)
        qs.append(td["action_value"])
        tds.append(td.clone())
        td = td["next"].clone()  # what step_mdp hands to the next step
    return torch.stack(qs, 1), tds


def test_fixed_mode_q_equals_variable_mode_q_at_step_5():
    fixed, variable = twins(threshold=0.5)
    frames = sliding_frames(T=5)
    q_fixed = fixed(TensorDict(observation=frames, batch_size=[2]))["action_value"]
    is_init = torch.zeros(2, 5, dtype=torch.bool)
    is_init[:, 0] = True
    q_variable, _ = run_steps(variable, frames, is_init)
    torch.testing.assert_close(q_fixed, q_variable[:, 4], atol=1e-5, rtol=1e-4)
    assert not torch.allclose(q_variable[:, 3], q_variable[:, 4])


def test_ann_fixed_mode_uses_the_newest_frame():
    fixed = make_qnet("ann", "fixed")
    variable = make_qnet("ann", "variable")
    variable.net.load_state_dict(fixed.net.state_dict())
    frames = sliding_frames(T=5)
    q_fixed = fixed(TensorDict(observation=frames, batch_size=[2]))["action_value"]
    q_newest = variable(TensorDict(observation=frames[:, -1], batch_size=[2]))["action_value"]
    torch.testing.assert_close(q_fixed, q_newest)
    assert fixed.state_keys == [] and not hasattr(fixed, "make_tensordict_primer")


def test_state_resets_at_is_init():
    qnet = make_qnet("sigma_delta", "variable", threshold=0.5, max_len=None)
    frames = sliding_frames(T=6)
    is_init = torch.zeros(2, 6, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[1, 3] = True
    q, tds = run_steps(qnet, frames, is_init)
    fresh, _ = run_steps(qnet, frames[1:, 3:], is_init[:1, :3] | torch.tensor([[True, False, False]]))
    torch.testing.assert_close(q[1:, 3:], fresh)
    assert not torch.allclose(q[0, 3:], fresh[0])  # env 0 did not reset: its Q differs
    steps = torch.stack([td["next", "sd_state", "step"].squeeze(-1) for td in tds], 1)
    assert steps.tolist() == [[1, 2, 3, 4, 5, 6], [1, 2, 3, 1, 2, 3]]


def test_state_resets_after_max_len_steps():
    qnet = make_qnet("sigma_delta", "variable", threshold=0.5, max_len=3)
    frames = sliding_frames(B=1, T=7)
    is_init = torch.zeros(1, 7, dtype=torch.bool)
    is_init[:, 0] = True
    q, tds = run_steps(qnet, frames, is_init)
    fresh, _ = run_steps(qnet, frames[:, 3:6], is_init[:, :3])
    torch.testing.assert_close(q[:, 3:6], fresh)
    assert [int(td["next", "sd_state", "step"]) for td in tds] == [1, 2, 3, 1, 2, 3, 1]


def test_sequence_resets_follow_is_init_and_max_len():
    is_init = torch.tensor([[False, False, False, True, False, False, False]])
    assert sequence_resets(is_init, 2).tolist() == [[True, False, True, True, False, True, False]]
    assert sequence_resets(is_init, None).tolist() == [[True, False, False, True, False, False, False]]


def test_sequence_mode_equals_acting_step_by_step():
    qnet = make_qnet("sigma_delta", "variable", threshold=0.5, max_len=3)
    frames = sliding_frames(B=2, T=7)
    is_init = torch.zeros(2, 7, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[1, 2] = True
    q_steps, _ = run_steps(qnet, frames, is_init)
    # A replay slice carries no state and its first step need not be marked.
    is_init[:, 0] = False
    td = TensorDict(observation=frames, is_init=is_init.unsqueeze(-1), batch_size=[2, 7])
    with set_recurrent_mode(True):
        qnet(td)
    torch.testing.assert_close(td["action_value"], q_steps, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(qnet.forward_sequence(td.clone())["action_value"], q_steps, atol=1e-5, rtol=1e-4)


def test_sequence_mode_refuses_a_flat_batch():
    qnet = make_qnet("sigma_delta", "variable")
    td = TensorDict(observation=sliding_frames(T=1)[:, 0], is_init=torch.ones(2, 1, dtype=torch.bool), batch_size=[2])
    with pytest.raises(ValueError, match=r"\[B, T\]"), set_recurrent_mode(True):
        qnet(td)


@pytest.mark.parametrize("kind", ["ann", "sigma_delta"])
@pytest.mark.parametrize("seq", ["fixed", "variable"])
def test_gradients_reach_every_weight(kind, seq):
    qnet = make_qnet(kind, seq, threshold=0.5)
    frames = sliding_frames(B=3, T=5)
    if seq == "fixed":
        td = TensorDict(observation=frames, batch_size=[3])
    else:  # variable-mode training: a [B, T] slice in sequence mode
        td = TensorDict(observation=frames, is_init=torch.zeros(3, 5, 1, dtype=torch.bool), batch_size=[3, 5])
    with set_recurrent_mode(True):
        q = qnet(td)["action_value"]
    F.mse_loss(q, torch.randn_like(q)).backward()
    for name, p in qnet.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_works_in_q_value_actor_with_egreedy():
    spec = OneHot(4)
    qnet = make_qnet("sigma_delta", "variable")
    actor = QValueActor(qnet, spec=spec, action_space="one_hot")
    policy = TensorDictSequential(actor, EGreedyModule(spec, eps_init=1.0, eps_end=1.0))
    td = TensorDict(observation=sliding_frames(B=6, T=1)[:, 0], is_init=torch.ones(6, 1, dtype=torch.bool), batch_size=[6])
    out = policy(td)
    assert out["action"].shape == (6, 4) and (out["action"].sum(-1) == 1).all()
    assert out["action_value"].shape == (6, 4)
    assert ("next", "sd_state", "conv1_sigma") in out.keys(True)


def test_primer_declares_exactly_the_state_the_module_writes():
    qnet = make_qnet("sigma_delta", "variable", in_channels=1)
    primer = qnet.make_tensordict_primer()
    assert isinstance(primer, TensorDictPrimer)
    assert set(primer.primers.keys(True, True)) == set(qnet.state_keys)
    td = TensorDict(observation=torch.zeros(2, 1, 40, 40, dtype=torch.uint8), is_init=torch.ones(2, 1, dtype=torch.bool), batch_size=[2])
    qnet(td)
    for key in qnet.state_keys:
        assert td["next", *key].shape[1:] == primer.primers[key].shape, key


class ShiftEnv(EnvBase):
    """A tiny batched env: uint8 frames [3, 40, 40] of a random scene, shifting one pixel per step;
    one-hot 4 actions (ignored); episodes of ``length`` steps. ``stack`` > 0 gives the last
    ``stack`` frames ``[stack, 3, 40, 40]`` as fixed mode wants."""

    def __init__(self, n=2, length=3, stack=0):
        super().__init__(batch_size=torch.Size([n]))
        self.length, self.stack = length, stack
        self.scene = torch.randint(0, 256, (3, 40, 40 + length + 1), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
        frame_shape = (3, 40, 40) if not stack else (stack, 3, 40, 40)
        self.observation_spec = Composite(observation=Bounded(0, 255, shape=(n, *frame_shape), dtype=torch.uint8), shape=(n,))
        self.action_spec = OneHot(4, shape=(n, 4))
        self.reward_spec = Unbounded(shape=(n, 1))
        self.t = torch.zeros(n, dtype=torch.long)

    def _observation(self):
        def frame(t):
            t = int(max(t, 0))
            return self.scene[:, :, t : t + 40]

        if not self.stack:
            return torch.stack([frame(t) for t in self.t])
        return torch.stack([torch.stack([frame(t - k) for k in range(self.stack - 1, -1, -1)]) for t in self.t])

    def _reset(self, td):
        reset = td.get("_reset", None) if td is not None else None
        self.t = torch.where(torch.ones_like(self.t, dtype=torch.bool) if reset is None else reset.view(-1), 0, self.t)
        done = torch.zeros(*self.batch_size, 1, dtype=torch.bool)
        return TensorDict(observation=self._observation(), done=done, terminated=done.clone(), batch_size=self.batch_size)

    def _step(self, td):
        self.t = self.t + 1
        done = (self.t >= self.length).view(-1, 1)
        return TensorDict(observation=self._observation(), reward=torch.zeros(*self.batch_size, 1), done=done, terminated=done.clone(), batch_size=self.batch_size)

    def _set_seed(self, seed):
        pass


def collect(qnet, env, frames=16):
    actor = QValueActor(qnet, spec=env.action_spec, action_space="one_hot")
    policy = TensorDictSequential(actor, EGreedyModule(env.action_spec, eps_init=0.5))
    collector = Collector(env, policy, frames_per_batch=frames, total_frames=frames, auto_register_policy_transforms=True)
    try:
        data = next(iter(collector))
        transform = getattr(collector.env, "transform", None)
        transforms = list(transform) if isinstance(transform, Compose) else [transform]
    finally:
        collector.shutdown()
    return data, transforms


def test_collector_rollout_stores_and_carries_the_state():
    qnet = make_qnet("sigma_delta", "variable", threshold=0.5, max_len=2)
    data, transforms = collect(qnet, ShiftEnv(n=2, length=3), frames=16)
    assert any(isinstance(t, TensorDictPrimer) for t in transforms) and any(isinstance(t, InitTracker) for t in transforms)
    assert data.batch_size == (2, 8)
    for key in qnet.state_keys:
        assert key in data.keys(True) and ("next", *key) in data.keys(True)
    done = data["next", "done"].squeeze(-1)
    for key in qnet.state_keys:
        carried = data["next", *key][:, :-1]
        received = data[key][:, 1:]
        same = (carried == received).flatten(2).all(-1)
        assert same[~done[:, :-1]].all(), key  # within an episode the state goes on
    assert (data["sd_state", "step"][data["is_init"]] == 0).all()  # the primer's zero state at resets
    assert data["next", "sd_state", "step"].squeeze(-1)[0].tolist() == [1, 2, 1, 1, 2, 1, 1, 2]
    # The carried state is what the network computes: rerunning the frames step by step agrees.
    q, _ = run_steps(qnet, data["observation"], data["is_init"].squeeze(-1))
    torch.testing.assert_close(data["action_value"], q)


def test_collector_rollout_in_fixed_mode():
    qnet = make_qnet("sigma_delta", "fixed", threshold=0.5)
    data, _ = collect(qnet, ShiftEnv(n=2, length=3, stack=5), frames=8)
    assert data["observation"].shape == (2, 4, 5, 3, 40, 40)
    assert "sd_state" not in data.keys()
    expected = qnet(TensorDict(observation=data["observation"], batch_size=[2, 4]))["action_value"]
    torch.testing.assert_close(data["action_value"], expected)


def test_count_activity_reports_first_and_later_frames_per_decision():
    fixed, variable = twins(threshold=0.0, max_len=3)
    frames = sliding_frames(B=2, T=6)
    is_init = torch.zeros(2, 6, dtype=torch.bool)
    is_init[:, 0] = True
    with variable.count_activity() as counter:
        run_steps(variable, frames, is_init)
    assert variable.counter is None  # counting stops with the block
    stats = counter.summary()
    assert stats["frames"] == {"first": 4, "later": 8} and stats["decisions"] == 12
    per_decision = stats["per_decision"]["total"]
    assert per_decision["macs"] == 1_612_120  # one frame per variable-mode decision
    first, later = stats["per_frame"]["first"]["total"], stats["per_frame"]["later"]["total"]
    assert per_decision["synops"] == pytest.approx((4 * first["synops"] + 8 * later["synops"]) / 12)
    assert first["events"] > 0 and 0 < later["event_rate"] <= 1

    with fixed.count_activity() as counter:
        fixed(TensorDict(observation=frames[:, :5], batch_size=[2]))
    stats = counter.summary()
    assert stats["frames"] == {"first": 2, "later": 8} and stats["decisions"] == 2
    assert stats["per_decision"]["total"]["macs"] == 5 * 1_612_120


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: make_qnet("snn", "fixed"), "kind"),
        (lambda: make_qnet("ann", "sliding"), "seq"),
        (lambda: make_qnet("sigma_delta", "variable", max_len=0), "max_len"),
        (lambda: FrameQNet(make_qnet("sigma_delta", "fixed").net, "variable"), "SigmaDeltaQNet"),
        (lambda: SigmaDeltaQNet(make_qnet("ann", "fixed").net), "sigma-delta"),
    ],
)
def test_bad_configurations_are_value_errors(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_bad_observations_are_value_errors():
    fixed = make_qnet("sigma_delta", "fixed")
    one_frame = TensorDict(observation=sliding_frames(T=1)[:, 0], batch_size=[2])
    with pytest.raises(ValueError, match=r"\[\*batch, 5, C, H, W\]"):
        fixed(one_frame)
    variable = make_qnet("sigma_delta", "variable")
    with pytest.raises(ValueError, match="is_init"):
        variable(one_frame)


@pytest.mark.parametrize("seq", ["fixed", "variable"])
def test_dqn_loss_trains_through_the_module(seq):
    """DQNLoss runs under set_recurrent_mode(True): a flat batch in fixed mode, [B, T] slices
    (state keys dropped, as a replay buffer may store them) in variable mode."""
    from torchrl.objectives import DQNLoss

    env = ShiftEnv(n=2, length=3, stack=5 if seq == "fixed" else 0)
    qnet = make_qnet("sigma_delta", seq, threshold=0.5)
    data, _ = collect(qnet, env, frames=16)
    sample = data.reshape(-1) if seq == "fixed" else data.exclude("sd_state", ("next", "sd_state"))
    loss = DQNLoss(QValueActor(qnet, spec=env.action_spec, action_space="one_hot"), delay_value=True)
    loss.make_value_estimator(gamma=0.9)
    with pytest.warns(UserWarning, match="target"):  # no target updater in this test
        value = loss(sample)["loss"]
    value.backward()
    assert torch.isfinite(value) and qnet.net.layers.conv1.synapse.weight.grad.abs().sum() > 0
    assert sample["td_error"].shape[: sample.batch_dims] == sample.batch_size
