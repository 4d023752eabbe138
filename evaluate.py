"""Re-evaluate a saved run, possibly in another scenario or sequence mode, and print a table.

    python evaluate.py run=outputs/<run>                      # as it was trained
    python evaluate.py run=outputs/<run> seq=variable         # a fixed-mode model in variable mode
    python evaluate.py run=outputs/<run> env=close eval.starts=500
    python evaluate.py run=outputs/<run> env=varying        # the group file, scene.px_per_cm included
    python evaluate.py --help

Overrides take Hydra's syntax, as train.py does, and apply to the run's saved config: a group
(``env=``, ``seq=``) sets the keys of its ``conf/`` file, ``key=value`` one key (e.g.
``model.threshold=0.25``); see ``armnet_rl/overrides.py``.
Writes ``eval_<env>_<seq>.json`` into the run dir (``eval_<env>_<seq>_faults.json`` with
``eval.augment=faults``, ``..._revisits.json`` with ``eval.avoid_revisits=true``). Bad input exits with code 2.
"""
from __future__ import annotations

import sys

from armnet_rl.allocator import tune_malloc
from armnet_rl.cli import exit_on_user_error
from armnet_rl.overrides import help_text
from armnet_rl.reevaluate import reevaluate


def main(argv: list[str]) -> int:
    if any(a in ("-h", "--help") for a in argv):
        print(help_text("python evaluate.py", {"run": "PATH"}))
        return 0
    tune_malloc()
    result = reevaluate(argv)
    rows = [
        ("run", result["run"]), ("model / seq / env", f"{result['model']} / {result['seq']} / {result['env']}"),
        ("starts", result["n_starts"]), ("centred", f"{result['success_rate']:.2%}"),
        ("mean error (cm)", f"{result['mean_error_cm']:.3f}"), ("median error (cm)", f"{result['median_error_cm']:.3f}"),
        ("lattice limit (cm)", f"{result['lattice_limit_cm']:.3f}"), ("mean steps", f"{result['mean_steps']:.2f}"),
        ("synops / decision", f"{result['synops_per_decision']:.4g}"),
        ("ANN MACs / decision", f"{result['ann_macs_per_decision']:.4g}"), ("event rate", f"{result['event_rate']:.4f}"),
    ]
    width = max(len(k) for k, _ in rows)
    print("\n".join(f"| {k:<{width}} | {v} |" for k, v in rows))
    return 0


if __name__ == "__main__":
    with exit_on_user_error():
        sys.exit(main(sys.argv[1:]))
