"""The stop's learning run at several shares of random stops (README, "Random stops are needed").

    .venv/bin/python tools/stop_share.py [SHARE ...]      # default: 0 0.05 0.1 null

Trains ``tests/test_learning.py``'s stop run (``STOP_RUN`` on its easy crop, seed 0, 4000
frames, one torch thread) once per ``exploration.random_stop`` value and prints one JSON object:
per share, the grid starts centred, the mean error above the lattice limit (cm) and the mean steps.
"""
from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the learning test's run and scene: one definition

from test_learning import STOP_RUN, _easy_scene  # noqa: E402
from test_training import make_cfg  # noqa: E402

from armnet_rl.cli import exit_on_user_error  # noqa: E402
from armnet_rl.config import validate  # noqa: E402
from armnet_rl.errors import ConfigError  # noqa: E402
from armnet_rl.training import run  # noqa: E402


def main(shares: list[str]) -> dict:
    torch.set_num_threads(1)
    for share in shares:
        try:
            share == "null" or float(share)
        except ValueError:
            raise ConfigError(f"share {share!r} is not valid: expected a number in [0, 1] or null") from None
    out = {}
    for share in shares:
        with tempfile.TemporaryDirectory() as d:
            cfg = make_cfg(*STOP_RUN, f"exploration.random_stop={share}", *_easy_scene(Path(d)))
            validate(cfg)  # a share outside [0, 1]
            res = run(cfg, Path(d) / "run")
        out[share] = {"success_rate": res["success_rate"], "mean_steps": res["mean_steps"],
                      "error_above_limit_cm": round(res["mean_error_cm"] - res["lattice_limit_cm"], 3)}
    return out


if __name__ == "__main__":
    with exit_on_user_error():
        print(json.dumps(main(sys.argv[1:] or ["0", "0.05", "0.1", "null"]), indent=2))
