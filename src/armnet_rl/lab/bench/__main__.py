"""Benchmarks: ``python -m armnet_rl.lab.bench {env,model,train,deploy,peer,checkpoint,replay,eval}`` prints one JSON object.

Each sub-command lives in its own module of this package and exposes ``main(argv) -> dict``; the
JSON adds ``machine``: the CPU, its cores and its one-thread matmul rate (``armnet_rl.lab.machine``).
"""
from __future__ import annotations

import importlib
import json
import os
import sys

from ...allocator import tune_malloc
from ...cli import exit_on_user_error
from ..machine import describe

COMMANDS = ("env", "model", "train", "deploy", "peer", "checkpoint", "replay", "eval")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["-h"], ["--help"]):
        print(usage())
        return 0
    if not argv or argv[0] not in COMMANDS:
        got = argv[0] if argv else "nothing"
        print(f"error: bench command must be one of {', '.join(COMMANDS)}, got {got!r} (--help)", file=sys.stderr)
        return 2
    # TorchRL logs its storages' sizes on stdout, where the JSON goes; it reads the level when imported.
    os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
    module = importlib.import_module(f"armnet_rl.lab.bench.{argv[0]}_bench")
    with exit_on_user_error():  # a bad option value or a missing weights file: one line, exit 2
        tune_malloc()  # as train.py and evaluate.py do, so that the figures are theirs
        result = module.main(argv[1:])
    # After the bench, so that it does not load the machine the bench measures; not in bench peer's
    # side processes, whose parent describes the machine once both have finished.
    if not any(a.startswith("side=") for a in argv[1:]):
        result["machine"] = describe()
    print(json.dumps(result, indent=2))
    return 0


def usage() -> str:
    """Each benchmark with the first line of its module's docstring (``bench CMD --help``: its options)."""
    lines = [f"usage: python -m armnet_rl.lab.bench {{{','.join(COMMANDS)}}} [key=value ...]", ""]
    for name in COMMANDS:
        doc = (importlib.import_module(f"armnet_rl.lab.bench.{name}_bench").__doc__ or "").strip().splitlines()
        lines.append(f"  {name:<11} {doc[0].split(': ', 1)[-1] if doc else ''}")
    lines.append("\nEach prints one JSON object; python -m armnet_rl.lab.bench CMD --help lists CMD's options.")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
