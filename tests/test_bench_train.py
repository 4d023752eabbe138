"""``python -m armnet_rl.lab.bench train`` times the real training loop per model and mode."""
from __future__ import annotations

import json

from armnet_rl.lab.bench import __main__ as bench


def test_bench_train_times_the_loop_and_the_networks_share_of_it(capsys):
    # In this process, as the bench's __main__ runs it (its JSON on stdout from a new interpreter: test_peer).
    capsys.readouterr()
    assert bench.main(["train", "frames=320", "threads=1", "only=ann/fixed,sigma_delta/robot"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"ann/fixed", "sigma_delta/robot", "threads", "load_average_1min", "machine"}
    assert out["machine"]["cores"] >= 1 and out["machine"]["matmul_gflops_1thread"] > 0 and out["machine"]["cpu"]
    for combo in ("ann/fixed", "sigma_delta/robot"):
        row = out[combo]
        assert row["frames"] == 320 and row["frames_per_s"] > 0 and row["updates_per_frame"] == 0.1
        assert 0 < row["network_share"] < 1 and abs(row["network_share"] + row["rest_share"] - 1) < 1e-3
