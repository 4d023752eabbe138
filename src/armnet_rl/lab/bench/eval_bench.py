"""``python -m armnet_rl.lab.bench eval``: the memory and time of grid evaluations, grid after grid.

Loads a trained run (default: the shipped ``pretrained/far_variable_sparse``, the robot mode:
the state carried through each episode, the largest per-start state there is) and evaluates it
greedily, as ``train.py``'s final evaluation does, on the grid of its own panel and then on each
of ``panels`` (built-in panels, ``STYLE-SEED``), ``starts`` starts each (spread over the grid),
``batch`` of them stepped together. A run's final evaluation with ``eval.panels`` of six panels
evaluates seven grids in one process, which is where memory that a chunk leaves behind adds up.
Reports, per grid and overall:

  rss_mb          the process's resident memory after the grid (its chunks done, a held-out panel let go)
  in_use_mb       what glibc's malloc has handed out and not had back (``mallinfo2().uordblks``,
                  all arenas; null elsewhere than glibc): live memory, whatever the heap keeps aside
  peak_rss_mb     the process's peak resident memory so far (``ru_maxrss``)
  seconds         wall time of the grid
"""
from __future__ import annotations

import ctypes
import platform
import resource
import time
from pathlib import Path

import psutil
import torch

from ... import agent as A
from ...config import panels as panel_names
from ...evaluation import evaluate, select_starts
from ...reevaluate import load_run, trained_weights
from ...task import grid_starts
from ..options import Option, parse

ROOT = Path(__file__).resolve().parents[4]


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]


def _in_use_mb() -> float | None:
    if platform.libc_ver()[0] != "glibc":
        return None
    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = _MallInfo2
    return round(libc.mallinfo2().uordblks / 2**20, 1)


def _memory() -> dict:
    return {"rss_mb": round(psutil.Process().memory_info().rss / 2**20, 1), "in_use_mb": _in_use_mb(),
            # ru_maxrss is in kB on Linux
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10, 1)}


def bench(run: Path, panels: list[str], starts: int, batch: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    cfg, payload = load_run(run, [f"eval.batch={batch}"])
    own = A.make_scene(cfg.env.scene)
    probe = A.make_train_env(cfg, own, num_envs=1)
    actor, qnet = A.make_actor(cfg, probe.action_spec, trained_weights(run, cfg, payload))
    probe.close()
    scenario = A.run_scenario(cfg.env)
    out = {"run": str(run), "model": str(cfg.model.kind), "seq": str(cfg.seq.mode), "max_len": cfg.seq.max_len,
           "starts": starts, "batch": batch, "threads": threads, "before": _memory(), "grids": []}
    t_all = time.perf_counter()
    for name in [None, *panels]:
        scene = own if name is None else A.make_scene(cfg.env.scene, name)
        t0 = time.perf_counter()
        res = evaluate(cfg, actor, qnet, scene, select_starts(grid_starts(scene, scenario), starts))
        scene = None  # a held-out panel is let go, as the final evaluation does (evaluate_panels)
        out["grids"].append({"panel": name or "own", "n_starts": res["n_starts"], "mean_steps": round(res["mean_steps"], 2),
                             "seconds": round(time.perf_counter() - t0, 1), **_memory()})
    out["seconds"] = round(time.perf_counter() - t_all, 1)
    out["after"] = _memory()
    return out


OPTIONS = {
    "run": Option(ROOT / "pretrained" / "far_variable_sparse", "the trained run to evaluate", kind=Path),
    "panels": Option(["plain-8", "plain-9", "plain-10", "hard-8", "hard-9", "hard-10"],
                     "built-in panels evaluated after the run's own (STYLE-SEED each)", kind=list),
    "starts": Option(4096, "grid starts per panel (all of them when the grid has fewer)", minimum=1),
    "batch": Option(1024, "starts stepped together (eval.batch)", minimum=1),
    "threads": Option(2, "torch threads", minimum=1),
}


def main(argv: list[str]) -> dict:
    args = parse("python -m armnet_rl.lab.bench eval", argv, OPTIONS)
    names = panel_names(args.panels, "panels")  # a bad name: one line, before anything is built
    return bench(args.run, names, args.starts, args.batch, args.threads)
