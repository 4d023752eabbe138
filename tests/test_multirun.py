"""Grids: Hydra multirun over model x seq, the summary table, a failing job, submitit's local launcher."""
from __future__ import annotations

import json

from armnet_rl.lab import summary
from test_training import SMALL, _cli


def test_multirun_grid_and_summary(tmp_path, photo, capsys):
    sweep = tmp_path / "grid"
    r = _cli("train.py", "-m", "model=ann,sigma_delta", "seq=fixed,variable", "train.frames=160", *SMALL, *photo,
             f"hydra.sweep.dir={sweep}", timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    evals = sorted(sweep.glob("*/eval.json"))
    assert len(evals) == 4
    combos = {(json.loads(p.read_text())["model"], json.loads(p.read_text())["seq"]) for p in evals}
    assert combos == {(m, s) for m in ("ann", "sigma_delta") for s in ("fixed", "variable")}
    # The summary in this process, as its __main__ runs it (from a new interpreter: test_reliability).
    capsys.readouterr()
    assert summary.main([f"dir={sweep}"]) == 0
    md = (sweep / "summary.md").read_text()
    assert md.count("| ok |") == 4 and (sweep / "summary.csv").is_file()
    assert md == capsys.readouterr().out


def test_a_failing_job_does_not_lose_the_others(tmp_path, photo):
    sweep = tmp_path / "grid"
    r = _cli("train.py", "-m", "model=sigma_delta", "model.threshold=0.5,-1", "train.frames=160", *SMALL, *photo,
             f"hydra.sweep.dir={sweep}", timeout=600)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "1 job(s) of the sweep failed" in r.stderr.strip().splitlines()[-1] and "model.threshold=-1" in r.stderr
    assert len(list(sweep.glob("*/eval.json"))) == 1
    assert summary.main([f"dir={sweep}"]) == 0
    md = (sweep / "summary.md").read_text()
    assert md.count("| ok |") == 1 and "failed: model.threshold=-1" in md


def test_submitit_local_launcher(tmp_path, photo):
    sweep = tmp_path / "slurm_like"
    r = _cli("train.py", "-m", "hydra/launcher=local", "model=ann", "train.frames=160", *SMALL, *photo,
             f"hydra.sweep.dir={sweep}", timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert len(list(sweep.rglob("eval.json"))) == 1
