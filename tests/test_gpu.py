"""The CUDA path: training, evaluation and the buffer's sampling with device=cuda.

Collection runs in CPU envs whose outputs go to the GPU (``collector`` device), the replay buffer
stays in host memory and each sampled batch moves to the GPU (``Agent.update``). These tests run
where a CUDA GPU is present and are reported as skipped, with the reason, where none is.
"""
from __future__ import annotations

import json

import pytest
import torch

from conftest import fails_in_process
from test_training import SMALL, make_cfg, run_cfg, train_main

needs_gpu = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU on this machine (device=cuda)")


@needs_gpu
@pytest.mark.parametrize("model, seq", [("ann", "fixed"), ("sigma_delta", "fixed"), ("sigma_delta", "variable")])
def test_a_run_trains_and_evaluates_on_the_gpu(tmp_path, photo, model, seq):
    ev = run_cfg(make_cfg(f"model={model}", f"seq={seq}", "train.frames=320", "device=cuda", *SMALL, *photo), tmp_path)
    assert ev["frames"] >= 320 and 0.0 <= ev["success_rate"] <= 1.0 and ev["n_starts"] == 24
    saved = json.loads((tmp_path / "eval.json").read_text())
    assert saved["success_rate"] == ev["success_rate"]
    weights = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)["model"]
    assert all(t.device.type == "cpu" for t in weights.values())  # checkpoints load without a GPU


@needs_gpu
def test_a_sampled_batch_reaches_the_gpu_with_its_frames(tmp_path, photo):
    from armnet_rl.training import build, collect

    p = build(make_cfg("model=sigma_delta", "seq=fixed", "device=cuda", *SMALL, *photo), tmp_path)
    try:
        data = collect(p, iter(p.collector), 0)
        p.agent.store(data)
        out = p.agent.update()
    finally:
        p.collector.shutdown()
    assert torch.isfinite(torch.tensor(out["loss"]))
    assert next(p.qnet.net.parameters()).device.type == "cuda"


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU: device=cuda is valid here")
def test_device_cuda_without_a_gpu_is_a_one_line_error(tmp_path, capsys):
    fails_in_process(lambda: train_main("device=cuda", run_dir=tmp_path), "no CUDA GPU", capsys)
