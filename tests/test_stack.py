"""The pinned stack loads together: a broken torch/torchrl pairing fails here, loudly."""


def test_torchrl_extension_loads():
    import torchrl._torchrl  # noqa: F401  (prioritized replay's segment trees live here)
    from torchrl.data import TensorDictPrioritizedReplayBuffer, LazyTensorStorage

    rb = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, storage=LazyTensorStorage(8))
    import torch
    from tensordict import TensorDict

    rb.extend(TensorDict({"x": torch.arange(4.0)}, batch_size=[4]))
    assert rb.sample(2)["x"].shape == (2,)
