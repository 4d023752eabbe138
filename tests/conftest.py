"""Shared fixtures: scenes are built once per test session.

Every test process, and every process it starts (``train.py`` through ``subprocess``), runs torch
on one thread: ``make test`` runs two pytest workers on the two cores (pytest-xdist), and one
thread everywhere makes the float results, and so the golden runs below, the same on any core count.
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import runpy
import subprocess
import sys
from pathlib import Path

os.environ["OMP_NUM_THREADS"] = "1"  # inherited by subprocesses; before torch is imported
os.environ["MKL_NUM_THREADS"] = "1"

import cv2  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402
from hydra.core.global_hydra import GlobalHydra  # noqa: E402

from armnet_rl.allocator import tune_malloc  # noqa: E402
from armnet_rl.cli import exit_on_user_error  # noqa: E402
from armnet_rl.scene import builtin_panel  # noqa: E402

torch.set_num_threads(1)
tune_malloc()  # as every command does (train.py, evaluate.py, ...): the same allocator under test


@pytest.fixture(scope="session")
def full_scene():
    """The default built-in panel, 6798 x 5399 px at 100 px/cm (cached on disk after the first run)."""
    return builtin_panel()


@pytest.fixture(scope="session")
def small_scene():
    """The same panel drawn at 20 px/cm (1360 x 1080 px): cheap, for tests of the rules."""
    return builtin_panel(width_px=1360, height_px=1080, px_per_cm=20.0, pad_px=400)


@pytest.fixture(scope="session")
def photo(tmp_path_factory):
    """The built-in panel at 1/5 scale written as a photo + annotation (also tests that path)."""
    d = tmp_path_factory.mktemp("photo")
    scene = builtin_panel(width_px=1360, height_px=1080, px_per_cm=20.0, pad_px=400)
    cv2.imwrite(str(d / "panel.png"), cv2.cvtColor(scene.image, cv2.COLOR_RGB2BGR))
    (d / "panel.yaml").write_text(yaml.safe_dump(
        {"target_px": list(scene.target_px), "px_per_cm": 20.0, "pad_px": 400}))
    return [f"env.scene.image={d / 'panel.png'}", f"env.scene.annotation={d / 'panel.yaml'}"]


# ---------------------------------------------------------------- golden runs
# A run with a fixed seed must give the same eval.json before and after a refactor. These files
# hold such runs' results, written on a 2-core AMD EPYC (torch 2.14.1, CPU, one thread). Rewrite them only when a
# change is meant to alter what a run computes: ARMNET_RL_WRITE_GOLDEN=1 pytest tests/test_training.py
GOLDEN = Path(__file__).parent / "golden"
# Wall-clock times and the per-run photo path differ between two runs of the same seed.
_NOT_COMPARED = {"train_time_s", "eval_time_s", "scene"}


def assert_matches_golden(name: str, result: dict) -> None:
    """``result`` (an eval.json) equals ``tests/golden/<name>.json``: counts and strings exactly,
    floats to 1e-6 relative or absolute (another CPU's kernels may round the last bits differently)."""
    got = {k: v for k, v in json.loads(json.dumps(result)).items() if k not in _NOT_COMPARED}
    path = GOLDEN / f"{name}.json"
    if os.environ.get("ARMNET_RL_WRITE_GOLDEN") == "1":
        path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    g, w = dict(_flat(got)), dict(_flat(json.loads(path.read_text())))
    bad = [f"{k}: {g.get(k, '<missing>')!r} != golden {w.get(k, '<missing>')!r}"
           for k in sorted(set(g) | set(w)) if k not in g or k not in w or not _same(g[k], w[k])]
    assert not bad, "the run differs from its golden eval.json:\n  " + "\n  ".join(bad[:20])


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and (
            # abs_tol: Q differences of float rounding (learner_gap's ~1e-7) are not results.
            math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6) or (math.isnan(a) and math.isnan(b)))
    return a == b


def _flat(d, prefix=""):
    """The nested dict/list as (key path, value) pairs."""
    out = []
    for k, v in d.items() if isinstance(d, dict) else enumerate(d):
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, (dict, list)):
            out += _flat(v, key)
        else:
            out.append((key, v))
    return out


# ---------------------------------------------------------------------- the tools' bad input
def fails_in_process(entry, match, capsys):
    """``entry()``, a tool's entry point as its ``__main__`` calls it, run in this process, ends with
    exit code 2 and one line on stderr holding ``match``. Each tool keeps one case through a new
    interpreter (:func:`fails_in_new_interpreter`); the others run here, where starting one costs
    4-9 s of imports on a 2-core machine."""
    capsys.readouterr()
    try:
        code = entry()
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    lines = [l for l in err.splitlines() if l.strip()]
    assert code == 2, (code, err[-1500:])
    assert len(lines) == 1 and match in lines[0], err[-1500:]


def fails_in_new_interpreter(args, match):
    """``python ARGS`` in a new interpreter, from the repository, ends with exit code 2 and one line
    on stderr holding ``match``."""
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    r = subprocess.run([sys.executable, *args], cwd=Path(__file__).resolve().parents[1], capture_output=True,
                       text=True, timeout=300, env=env)
    assert r.returncode == 2, (r.returncode, r.stderr[-1500:])
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and match in lines[0], r.stderr[-1500:]
    return r


def train_script(*argv):
    """``python train.py ARGV`` in this process: the script's ``__main__`` block, Hydra's command line
    included (``runpy``). Only for what Hydra refuses before the task starts: should the task start,
    its training is refused (exit 1 with a traceback), so that a value Hydra wrongly accepts fails
    the test instead of training in it. Under a tracer (a debugger, coverage) Hydra raises its
    error instead of exiting, and these cases fail."""
    # Imported here, not at the top: `pytest tests/test_scene.py` alone need not load TorchRL (~5 s).
    from armnet_rl import training

    def refused(cfg, run_dir):
        raise RuntimeError(f"train.py's task started on {argv}: Hydra accepted the config")

    old, old_run = sys.argv, training.run  # train.py's task imports run() from armnet_rl.training
    sys.argv, training.run = ["train.py", *argv], refused
    try:
        runpy.run_path(str(Path(__file__).resolve().parents[1] / "train.py"), run_name="__main__")
    finally:
        sys.argv, training.run = old, old_run
        GlobalHydra.instance().clear()  # as a new interpreter would have it; compose() needs it clear


def evaluate_main(*argv):
    """``evaluate.py ARGV`` as its ``__main__`` runs it."""
    spec = importlib.util.spec_from_file_location("evaluate_cli", Path(__file__).resolve().parents[1] / "evaluate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with exit_on_user_error():
        sys.exit(module.main(list(argv)))
