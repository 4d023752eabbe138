"""``python -m armnet_rl.lab.bench env``: cost of an observation and of a step.

Figures (one JSON object):
  naive_us_per_obs   reference slice + INTER_AREA of one far-view window (us)
  fast_us_per_obs    the camera's fast path for one view (us)
  speedup            naive / fast, measured in this run
  max_abs_error      worst |fast - reference| over edge and random positions, both views,
                     as a fraction of full scale (1/255 = one level)
  vector_steps_per_s PanelCenteringVectorEnv, 256 envs, random actions, resets included
  torchrl_steps_per_s make_env(seq="fixed"), 256 envs (and torchrl_variable_steps_per_s)
  setup_s            one-off cost of the fast path's tables per view scale
"""
from __future__ import annotations

import time

import numpy as np

from ...camera import Camera
from ...envs import PanelCenteringVectorEnv, make_env
from ...scene import builtin_panel
from ..options import Option, parse


def _time_per_call(fn, min_s: float = 0.5, max_calls: int = 100_000) -> float:
    fn()
    n, t0 = 0, time.perf_counter()
    while n < max_calls and time.perf_counter() - t0 < min_s:
        fn()
        n += 1
    return (time.perf_counter() - t0) / n


OPTIONS = {
    "num_envs": Option(256, "envs stepped together", minimum=1),
    "steps": Option(200, "steps timed", minimum=1),
}


def main(argv: list[str]) -> dict:
    args = parse("python -m armnet_rl.lab.bench env", argv, OPTIONS)


    scene = builtin_panel()
    rng = np.random.default_rng(0)
    w, h = scene.size_px
    centers = np.concatenate([rng.uniform((0, 0), (w, h), (40, 2)), [[0, 0], [w - 1, h - 1], [0, h - 1], [w - 1, 0]]])

    out: dict = {}
    worst = 0
    for view in (40.0, 20.0):
        cam = Camera(scene, view)
        t0 = time.perf_counter()
        cam.observe(centers[:1])
        out[f"setup_s_{int(view)}cm"] = round(time.perf_counter() - t0, 2)
        for c in centers:
            worst = max(worst, int(np.abs(cam.reference(c).astype(int) - cam.observe(c[None])[0]).max()))
    far = Camera(scene, 40.0)
    i = iter(range(10**9))
    naive = _time_per_call(lambda: far.reference(centers[next(i) % len(centers)]), min_s=1.0, max_calls=60)
    fast = _time_per_call(lambda: far.observe(centers[next(i) % len(centers)][None]))
    out.update(
        naive_us_per_obs=round(naive * 1e6, 1),
        fast_us_per_obs=round(fast * 1e6, 2),
        speedup=round(naive / fast, 1),
        max_abs_error=worst / 255,
    )

    vec = PanelCenteringVectorEnv(args.num_envs, "far", scene=scene)
    vec.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(args.steps):
        _, _, term, trunc, _ = vec.step(rng.integers(0, 4, args.num_envs))
        done = term | trunc
        if done.any():
            vec.reset(options={"reset_mask": done})
    out["vector_steps_per_s"] = round(args.steps * args.num_envs / (time.perf_counter() - t0))

    for seq, key in (("fixed", "torchrl_steps_per_s"), ("variable", "torchrl_variable_steps_per_s")):
        env = make_env("far", seq, num_envs=args.num_envs, scene=scene, seed=0)
        td = env.reset()
        for _ in range(5):  # warm-up
            td = env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)
        t0 = time.perf_counter()
        for _ in range(args.steps):
            td = env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)
        out[key] = round(args.steps * args.num_envs / (time.perf_counter() - t0))
    out["num_envs"] = args.num_envs
    return out
