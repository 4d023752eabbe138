"""Runs lose nothing: SIGKILL at any moment (checkpoint writes included), SIGTERM, non-finite losses."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import torch

from armnet_rl.errors import DivergedError
from conftest import evaluate_main, fails_in_new_interpreter, fails_in_process
from test_training import ROOT, SMALL, make_cfg, train_main

RUN = ["model=ann", "seq=fixed", "train.frames=800", *SMALL, "train.checkpoint_every_frames=80"]
KEYS = ("success_rate", "mean_error_cm", "median_error_cm", "mean_steps", "frames")


def _start(run_dir, *extra, photo_args):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.Popen([sys.executable, "train.py", *RUN, *photo_args, f"hydra.run.dir={run_dir}", *extra],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _checkpoint_ok(run_dir: Path) -> int:
    """Frames of the checkpoint, after checking it loads and its buffer is there."""
    ck = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False)
    assert (run_dir / "checkpoints" / ck["buffer_dir"]).is_dir()
    return ck["frames"]


def _wait_for(pred, proc, timeout=240.0, poll=0.0005):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(poll)
    return False


def _stopped(proc) -> str:
    """The end of a training process's stderr, once it is killed (a wait that ran out must not hang)."""
    proc.kill()
    return proc.communicate()[1][-2000:]


def test_sigkill_at_any_moment_then_resume_equals_uninterrupted(tmp_path, photo):
    from armnet_rl.training import run

    # The uninterrupted run in this process, the killed ones through train.py: one torch thread
    # in both, so the same seed gives the same numbers.
    expected = run(make_cfg(*RUN, *photo), tmp_path / "full")

    run_dir = tmp_path / "killed"
    ck = run_dir / "checkpoints"
    # 1: kill while a checkpoint is being written (its temporary file or buffer dir exists). The
    # write lasts milliseconds: polled fast, from the first checkpoint on (the start-up keeps its
    # CPU); should four more checkpoints pass unseen, the kill comes right after the fourth.
    proc = _start(run_dir, photo_args=photo)
    writing = lambda: ck.is_dir() and any(p.name.startswith(".") for p in ck.iterdir())  # noqa: E731
    assert _wait_for(lambda: (ck / "last.pt").is_file(), proc, poll=0.05), _stopped(proc)
    seen = set()

    def writing_or_four_later():
        seen.add((ck / "last.pt").stat().st_mtime_ns)  # replaced atomically: always there
        return writing() or len(seen) > 4

    _wait_for(writing_or_four_later, proc)
    proc.kill()
    proc.wait()
    first = _checkpoint_ok(run_dir)
    assert first <= 480, first  # checkpoints every 80 frames: at least four more of the 800 to come
    # 2: resume, and kill in the middle of work: as soon as the resumed run has written a
    # checkpoint of its own (whatever this machine's start-up time), while it works on the next batch.
    written = (ck / "last.pt").stat().st_mtime_ns
    proc = _start(run_dir, "resume=true", photo_args=photo)
    assert _wait_for(lambda: (ck / "last.pt").stat().st_mtime_ns != written, proc, poll=0.01), _stopped(proc)
    proc.kill()
    proc.wait()
    assert _checkpoint_ok(run_dir) > first
    # Finally let it finish.
    proc = _start(run_dir, "resume=true", photo_args=photo)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-2000:]
    got = json.loads((run_dir / "eval.json").read_text())
    assert {k: got[k] for k in KEYS} == {k: expected[k] for k in KEYS}


def test_sigterm_writes_a_checkpoint_and_says_how_to_resume(tmp_path, photo):
    run_dir = tmp_path / "run"
    proc = _start(run_dir, "train.frames=100000", photo_args=photo)
    assert _wait_for(lambda: (run_dir / "checkpoints" / "last.pt").is_file(), proc, poll=0.05)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0
    assert "resume=true" in err and str(run_dir) in err
    frames = _checkpoint_ok(run_dir)
    rows = (run_dir / "metrics.csv").read_text().splitlines()[1:]
    assert int(rows[-1].split(",")[0]) == frames  # metrics up to the checkpoint are on disk
    assert not (run_dir / "eval.json").exists()


def test_a_job_slurm_restarted_resumes_from_its_checkpoint(tmp_path, photo):
    # A requeued Slurm job runs its script again, with SLURM_RESTART_COUNT >= 1 (tools/check_slurm.sh
    # does it on a real one-node cluster): the run goes on from its checkpoint instead of frame 0.
    from armnet_rl.training import run

    run_dir = tmp_path / "run"
    assert run(make_cfg(*RUN, *photo, "train.frames=320"), run_dir, interrupt_at=160) == {}
    env = dict(os.environ, PYTHONWARNINGS="ignore", SLURM_RESTART_COUNT="1", SLURM_JOB_ID="7")
    r = subprocess.run([sys.executable, "train.py", *RUN, *photo, "train.frames=320", f"hydra.run.dir={run_dir}"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"resuming {run_dir} at frame 160" in r.stderr
    # The run's own log says so too, and what it ended with (README, Logs).
    log = (run_dir / "train.log").read_text()
    assert f"resuming {run_dir} at frame 160" in log and "grid starts centred" in log and "final evaluation" in log
    frames = [int(line.split(",")[0]) for line in (run_dir / "metrics.csv").read_text().splitlines()[1:]]
    assert frames == sorted(set(frames)) and frames[-1] == 320
    # With the restart count but no checkpoint (a job requeued before its first one), a new run starts.
    fresh = tmp_path / "fresh"
    r = subprocess.run([sys.executable, "train.py", *RUN, *photo, "train.frames=160", f"hydra.run.dir={fresh}"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "resuming" not in r.stderr and (fresh / "eval.json").is_file()
    assert (fresh / ".hydra" / "config.yaml").is_file()  # Hydra's record of the run's config


def test_non_finite_loss_stops_with_the_step_and_keeps_the_last_good_checkpoint(tmp_path, photo):
    from armnet_rl.training import run

    cfg = make_cfg("model=ann", "train.frames=800", *SMALL, *photo, "optim.lr=1e30", "optim.max_grad_norm=1e30",
                   "collector.init_random_frames=160", "train.checkpoint_every_frames=80")
    with pytest.raises(DivergedError, match=r"non-finite .* at (optimisation step|frame) \d+"):
        run(cfg, tmp_path)
    ck = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)
    # Learning starts at frame 160; the checkpoint before it is the one kept, and it is sound.
    assert ck["frames"] == 80 and all(torch.isfinite(v).all() for v in ck["model"].values())


# ---------------------------------------------------------------------- bad input from the command line
@pytest.fixture()
def bad_files(tmp_path):
    import cv2
    import numpy as np

    cv2.imwrite(str(tmp_path / "ok.png"), np.zeros((600, 800, 3), np.uint8))
    (tmp_path / "text.png").write_text("not an image")
    ok, jpg = cv2.imencode(".jpg", np.full((300, 300, 3), 90, np.uint8))
    (tmp_path / "cut.jpg").write_bytes(jpg.tobytes()[:300])
    (tmp_path / "ok.yaml").write_text("target_px: [400, 300]\npx_per_cm: 10\npad_px: 400\n")
    (tmp_path / "nofield.yaml").write_text("target_px: [400, 300]\n")
    (tmp_path / "wrongtype.yaml").write_text("target_px: [400, 300]\npx_per_cm: [1, 2]\n")
    (tmp_path / "outside.yaml").write_text("target_px: [900, 300]\npx_per_cm: 10\npad_px: 400\n")
    (tmp_path / "smallpad.yaml").write_text("target_px: [400, 300]\npx_per_cm: 10\npad_px: 100\n")
    return tmp_path


@pytest.mark.parametrize(
    "image, annotation, extra, match",
    [
        ("missing.png", "ok.yaml", [], "panel image not found"),
        ("text.png", "ok.yaml", [], "could not be decoded"),
        ("cut.jpg", "ok.yaml", [], "truncated JPEG"),
        ("ok.png", "missing.yaml", [], "annotation file not found"),
        ("ok.png", "nofield.yaml", [], "missing 'px_per_cm'"),
        ("ok.png", "wrongtype.yaml", [], "px_per_cm must be a number > 0"),
        ("ok.png", "outside.yaml", [], "outside the image"),
        ("ok.png", "smallpad.yaml", [], "does not fit the padded scene"),
        ("ok.png", "ok.yaml", ["env.step_cm=-2"], "env.step_cm=-2"),
        ("ok.png", "ok.yaml", ["model.threshold=-0.5"], "model.threshold=-0.5"),
        ("ok.png", "ok.yaml", ["env.obs_size=0"], "env.obs_size=0"),
        ("ok.png", "ok.yaml", ["model.local_norm_px=8"],
         "model.local_norm_px=8 is not valid: expected null or an odd number of px from 3 to env.obs_size=40"),
        ("ok.png", "ok.yaml", ["device=abacus"], "device='abacus' is not valid"),
        ("ok.png", "ok.yaml", ["exploration.coarse_frames=1000"],
         "exploration.coarse_frames=1000 is not valid with env.actions=paper: expected env.actions=fine"),
        ("ok.png", "ok.yaml", ["env.actions=fine", "exploration.coarse_frames=40000"],
         "exploration.coarse_frames=40000 is not valid: expected a whole number of frames in [0, train.frames=40000)"),
    ],
)
def test_train_refuses_bad_scenes_and_values(bad_files, image, annotation, extra, match, capsys):
    run_dir = bad_files / "run"
    fails_in_process(lambda: train_main(f"env.scene.image={bad_files / image}",
                                        f"env.scene.annotation={bad_files / annotation}", *extra, run_dir=run_dir),
                     match, capsys)
    # Nothing that looks like a finished run is left behind.
    assert not (run_dir / "eval.json").exists() and not (run_dir / "checkpoints").exists()


@pytest.mark.parametrize("image, extra, match", [
    ("missing.png", [], "panel image not found"),
    ("ok.png", ["model.threshold=-0.5"], "model.threshold=-0.5"),
])
def test_train_cli_refuses_a_bad_scene_and_a_bad_value(bad_files, image, extra, match):
    run_dir = bad_files / "run"
    fails_in_new_interpreter(["train.py", f"env.scene.image={bad_files / image}", f"env.scene.annotation={bad_files / 'ok.yaml'}",
                *extra, f"hydra.run.dir={run_dir}", "progress=false"], match)
    assert not (run_dir / "eval.json").exists() and not (run_dir / "checkpoints").exists()


def test_truncated_or_foreign_checkpoints_are_refused(tmp_path, photo, capsys):
    from armnet_rl.training import run

    run_dir = tmp_path / "run"
    run(make_cfg("model=ann", "train.frames=160", *SMALL, *photo), run_dir)
    last = run_dir / "checkpoints" / "last.pt"
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 3])
    fails_in_new_interpreter(["train.py", "resume=true", f"hydra.run.dir={run_dir}"], "not a readable checkpoint")
    fails_in_new_interpreter(["evaluate.py", f"run={run_dir}"], "not a readable checkpoint")
    torch.save({"weights": 1}, last)
    fails_in_process(lambda: evaluate_main(f"run={run_dir}"), "not an armnet_rl checkpoint", capsys)
    # A truncated best.pt (the weights the run reports on) is refused too.
    last.write_bytes(data)
    best = run_dir / "checkpoints" / "best.pt"
    best.write_bytes(best.read_bytes()[:100])
    fails_in_process(lambda: evaluate_main(f"run={run_dir}"), "best.pt' is not a readable checkpoint", capsys)
    best.unlink()
    # A checkpoint of another model kind under a run whose weights are then loaded.
    ck = torch.load(io_bytes(data), weights_only=False)
    ck["config"]["model"]["kind"] = "sigma_delta"
    ck["model_kind"] = "sigma_delta"
    ck["model"] = {"bogus": torch.zeros(1)}
    torch.save(ck, last)
    fails_in_process(lambda: evaluate_main(f"run={run_dir}"), "do not fit model=sigma_delta", capsys)


def io_bytes(data: bytes):
    import io

    return io.BytesIO(data)


def test_bench_and_summary_refuse_bad_arguments(tmp_path, capsys, monkeypatch):
    from armnet_rl.lab import summary
    from armnet_rl.lab.bench import __main__ as bench

    monkeypatch.setenv("RL_LOGGING_LEVEL", "WARNING")  # the bench's __main__ sets it for the process; undone after
    fails_in_new_interpreter(["-m", "armnet_rl.lab.bench", "gpu"], "bench command must be one of")
    fails_in_new_interpreter(["-m", "armnet_rl.lab.summary", f"dir={tmp_path / 'nothing'}"], "is not a directory")
    fails_in_process(lambda: bench.main(["replay", "capacity=0"]), "capacity=0 is not valid: expected a number >= 1",
                     capsys)
    for argv, match in [([f"dir={tmp_path}"], "holds no runs"), ([str(tmp_path)], "expected key=value"),
                        ([], "dir=PATH is missing"),
                        ([f"dir={tmp_path}", "env=close"], "expected key=value with key one of dir"),
                        ([f"dir={tmp_path}", f"dir={tmp_path}"], "given twice")]:
        fails_in_process(lambda: summary.main(argv), match, capsys)


def test_same_seed_same_eval_json(tmp_path, photo):
    from armnet_rl.training import run

    cfg = ["model=sigma_delta", "seq=fixed", "train.frames=240", *SMALL, *photo]
    a = run(make_cfg(*cfg), tmp_path / "a")
    b = run(make_cfg(*cfg), tmp_path / "b")
    drop = {"train_time_s", "eval_time_s"}
    assert {k: v for k, v in a.items() if k not in drop} == {k: v for k, v in b.items() if k not in drop}


def test_only_user_errors_become_one_line_exit_2():
    """A user error is one line and exit 2; a bug (here numpy's broadcast error, a ValueError) keeps
    its traceback, in the guard itself and through ``train.py``'s Hydra entry point."""
    import numpy as np

    from omegaconf import OmegaConf
    from omegaconf.errors import ConfigAttributeError

    from armnet_rl.cli import exit_on_user_error
    from armnet_rl.config import Config
    from armnet_rl.errors import ConfigError

    with pytest.raises(SystemExit) as exc:
        with exit_on_user_error():
            raise ConfigError("model.threshold=-1 is not valid: expected a number >= 0")
    assert exc.value.code == 2
    with pytest.raises(ValueError, match="broadcast"):
        with exit_on_user_error():
            np.ones(2) + np.ones(3)
    # A key misspelt in the code is OmegaConf's error, and a bug: it keeps its traceback too.
    with pytest.raises(ConfigAttributeError, match="treshold"):
        with exit_on_user_error():
            OmegaConf.structured(Config).model.treshold
    bug = ("import runpy, sys, numpy as np, armnet_rl.training as T\n"
           "T.run = lambda cfg, run_dir: np.ones(2) + np.ones(3)\n"
           "sys.argv = ['train.py', 'progress=false', 'hydra.run.dir=' + sys.argv[1]]\n"
           "runpy.run_path('train.py', run_name='__main__')\n")
    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run([sys.executable, "-c", bug, d], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "Traceback" in r.stderr and "broadcast" in r.stderr, r.stderr[-2000:]
    assert "error: operands" not in r.stderr
