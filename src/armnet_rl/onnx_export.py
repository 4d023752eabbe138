"""ONNX export of ArmNet's ANN kind: ``uint8 [N, C, H, W] -> float [N, 4]`` (the normalisation is
inside), for ordinary inference runtimes; :func:`check_onnx` runs the file with onnxruntime (or,
without it, checks the graph with ``onnx``) against PyTorch. ``onnx`` and ``onnxruntime`` are
optional (the dev extra), imported only by :func:`check_onnx`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from .errors import ConfigError
from .files import atomic_path
from .models import ArmNet

__all__ = ["export_onnx", "check_onnx"]


class _FramesToQ(nn.Module):
    """One frame per sample through the plain network: ``uint8 [N, C, H, W] -> [N, n_actions]``."""

    def __init__(self, net: ArmNet):
        super().__init__()
        self.net = net

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = frames.float().div(255.0).unsqueeze(1)  # [N, 1, C, H, W]
        return self.net._plain(x, None)[:, 0]


def export_onnx(net: ArmNet, path: str | Path, opset: int = 17) -> Path:
    """Write ``net`` (ANN kind; a sigma-delta net computes the same at threshold 0) as ONNX.

    The batch dimension is dynamic. Returns the path.
    """
    if net.kind != "ann":
        raise ConfigError(f"ONNX export is for kind='ann' (a plain graph), got kind={net.kind!r}; "
                         "load its state_dict into ArmNet(kind='ann') to export the same weights")
    path = Path(path)
    model = _FramesToQ(net).eval()
    example = torch.zeros(2, net.in_channels, net.image_size, net.image_size, dtype=torch.uint8)
    with atomic_path(path) as tmp:
        torch.onnx.export(model, (example,), str(tmp), input_names=["frames"], output_names=["q_values"],
                          dynamic_axes={"frames": {0: "batch"}, "q_values": {0: "batch"}}, opset_version=opset,
                          dynamo=False)
    return path


def check_onnx(path: str | Path, net: ArmNet, frames: np.ndarray, atol: float = 1e-4) -> dict:
    """Run the ONNX file on ``frames`` ``[N, C, H, W]`` uint8 and compare with PyTorch.

    Returns ``{"runtime": ..., "max_abs_diff": ..., "same_action": fraction}``.
    """
    with torch.no_grad():
        ref = _FramesToQ(net).eval()(torch.from_numpy(frames)).numpy()
    try:
        import onnxruntime as ort
    except ImportError:  # fall back to a structural check of the graph
        import onnx

        onnx.checker.check_model(onnx.load(str(path)))
        return {"runtime": "onnx.checker only", "max_abs_diff": None, "same_action": None}
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out = sess.run(None, {"frames": frames})[0]
    diff = float(np.abs(out - ref).max())
    return {"runtime": f"onnxruntime {ort.__version__}", "max_abs_diff": diff,
            "same_action": float((out.argmax(1) == ref.argmax(1)).mean()), "ok": diff <= atol}
