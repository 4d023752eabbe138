"""``python -m armnet_rl.lab.bench train`` times the real training loop per model and mode."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def test_bench_train_times_the_loop_and_the_networks_share_of_it():
    r = subprocess.run([sys.executable, "-m", "armnet_rl.lab.bench", "train", "frames=320", "threads=1",
                        "only=ann/fixed,sigma_delta/robot"],
                       cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert set(out) == {"ann/fixed", "sigma_delta/robot", "threads", "load_average_1min", "machine"}
    assert out["machine"]["cores"] >= 1 and out["machine"]["matmul_gflops_1thread"] > 0 and out["machine"]["cpu"]
    for combo in ("ann/fixed", "sigma_delta/robot"):
        row = out[combo]
        assert row["frames"] == 320 and row["frames_per_s"] > 0 and row["updates_per_frame"] == 0.1
        assert 0 < row["network_share"] < 1 and abs(row["network_share"] + row["rest_share"] - 1) < 1e-3
