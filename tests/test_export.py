"""Export round trips: ONNX of the ANN kind, checked with onnxruntime."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from armnet_rl.export import check_onnx, export_onnx
from armnet_rl.models import ArmNet


def test_onnx_export_matches_pytorch(tmp_path):
    pytest.importorskip("onnx")
    torch.manual_seed(0)
    net = ArmNet("ann")
    path = export_onnx(net, tmp_path / "armnet.onnx")
    frames = np.random.default_rng(0).integers(0, 256, (5, 3, 40, 40), dtype=np.uint8)
    res = check_onnx(path, net, frames)
    if res["max_abs_diff"] is not None:
        assert res["ok"] and res["same_action"] == 1.0, res
    # The same weights run as a sigma-delta net refuse a plain-graph export, with the way out.
    sd = ArmNet("sigma_delta")
    sd.load_state_dict(net.state_dict())
    with pytest.raises(ValueError, match="kind='ann'"):
        export_onnx(sd, tmp_path / "sd.onnx")
