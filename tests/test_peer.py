"""``python -m armnet_rl.lab.bench peer`` trains both DQNs side by side on the same network and task."""
from __future__ import annotations

import json

import pytest

from armnet_rl.lab.bench import __main__ as bench
from conftest import fails_in_process

pytest.importorskip("stable_baselines3", reason="bench peer needs the 'peer' extra: pip install -e '.[peer]'")


def test_peer_bench_trains_both_with_the_same_network_and_reports_each(capsys, monkeypatch, tmp_path):
    # The parent in this process, as the bench's __main__ runs it (its two sides are new interpreters;
    # a bench's stdout from a new interpreter: test_bench_train).
    monkeypatch.setenv("RL_LOGGING_LEVEL", "WARNING")  # the bench's __main__ sets it for the process; undone after
    monkeypatch.setenv("TMPDIR", str(tmp_path))  # the sides' temp dir (this process has cached its own)
    capsys.readouterr()
    assert bench.main(["peer", "frames=1200", "eval_every=600", "eval_starts=16"]) == 0
    out = json.loads(capsys.readouterr().out)
    sb3, ours = out["sb3"], out["armnet_rl"]
    # The same ArmNet shape on both sides, the same frames (this project's in whole collector batches).
    assert sb3["parameters"] == ours["parameters"] == 197_088
    assert sb3["frames"] == 1200 and 1200 <= ours["frames"] < 1200 + 160
    for side in (sb3, ours):
        assert side["train_s"] > 0 and side["frames_per_s"] == pytest.approx(side["frames"] / side["train_s"], rel=0.01)
        assert [c[0] for c in side["curve"]] == sorted(c[0] for c in side["curve"]) and len(side["curve"]) >= 2
        assert all(0 <= c[1] <= 1 for c in side["curve"]) and side["peak_rss_mb"] > 0
    # SB3 keeps a uint8 RGB 40 x 40 frame and the next one per transition; this project each frame
    # once, in a ring 1.25 frames per transition plus a margin of two collector batches (armnet_rl.replay).
    frame = 3 * 40 * 40
    assert 2 * frame <= sb3["bytes_per_transition"] < 2 * frame + 400
    assert 1.25 * frame < ours["bytes_per_transition"] < sb3["bytes_per_transition"]
    assert out["ratio_train_s"] == pytest.approx(ours["train_s"] / sb3["train_s"], rel=0.01)
    assert set(out["machine"]) == {"cpu", "cores", "matmul_gflops_1thread"}  # once, from the parent
    assert list(tmp_path.iterdir()) == []  # neither side leaves anything behind (SB3's logger made a folder)


def test_peer_bench_refuses_bad_options(capsys, monkeypatch):
    # In this process, before any side starts (the bench's exit code 2 through a new interpreter: test_reliability).
    monkeypatch.setenv("RL_LOGGING_LEVEL", "WARNING")  # the bench's __main__ sets it for the process; undone after

    fails_in_process(lambda: bench.main(["peer", "frames=0"]),
                     "error: python -m armnet_rl.lab.bench peer: frames=0 is not valid: expected a number >= 1", capsys)
