"""Gather the ``eval.json`` of a multirun into one table: ``python -m armnet_rl.lab.summary dir=PATH``.

Every job directory under DIR (one with Hydra's ``.hydra/``) is a row; a job without an
``eval.json`` is marked ``failed: <reason>`` (it wrote ``FAILED``) or ``incomplete`` (killed
or still running), so a grid never hides a lost job.
Writes ``summary.csv`` and ``summary.md`` into DIR and prints the Markdown table.
"""
from __future__ import annotations

import csv
import io
import json
import sys
from pathlib import Path

import yaml

from ..cli import exit_on_user_error
from ..errors import ConfigError, MissingFileError
from ..files import write_text
from .options import Option, parse

COLUMNS = ["job", "status", "model", "seq", "env", "seed", "frames", "n_starts", "success_rate", "mean_error_cm",
           "lattice_limit_cm", "median_error_cm", "mean_steps", "synops_per_decision", "ann_macs_per_decision",
           "event_rate", "train_time_s"]


def _job_row(job: Path, root: Path) -> dict:
    row = {"job": str(job.relative_to(root)) or "."}
    overrides = job / ".hydra" / "config.yaml"
    if overrides.is_file():
        cfg = yaml.safe_load(overrides.read_text()) or {}
        row.update(model=cfg.get("model", {}).get("kind"), seq=cfg.get("seq", {}).get("mode"),
                   env=cfg.get("env", {}).get("scenario"), seed=cfg.get("seed"))
    ev = job / "eval.json"
    if ev.is_file():
        data = json.loads(ev.read_text())
        row.update({k: data.get(k) for k in COLUMNS if k in data})
        row["status"] = "ok"
    elif (job / "FAILED").is_file():
        row["status"] = "failed: " + (job / "FAILED").read_text().strip()
    else:
        # No result and no recorded error: killed, or still going.
        row["status"] = "incomplete"
    return row


def collect(root: Path) -> list[dict]:
    """One row per job directory under ``root``, sorted by path."""
    jobs = sorted({p.parent.parent for p in root.rglob(".hydra/config.yaml")} | {p.parent for p in root.rglob("eval.json")})
    return [_job_row(j, root) for j in jobs]


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) >= 1000 else f"{v:.4f}".rstrip("0").rstrip(".")
    return str(v)


def to_markdown(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_fmt(r.get(c)) for c in COLUMNS) + " |" for r in rows]
    return "\n".join(lines) + "\n"


PROG = "python -m armnet_rl.lab.summary"
OPTIONS = {"dir": Option(None, "a multirun or run directory", kind=Path)}
USAGE = """usage: python -m armnet_rl.lab.summary dir=PATH

PATH: a multirun directory (outputs/multirun/<date>/<time>) or a run's. Every job directory below it
(one with Hydra's .hydra/) is a row: ok, failed: <reason> (it wrote FAILED) or incomplete. Writes
summary.csv and summary.md into PATH and prints the Markdown table."""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(USAGE)
        return 0
    with exit_on_user_error():
        root = _root(argv)
        rows = collect(root)
        if not rows:
            raise ConfigError(f"dir={str(root)!r} holds no runs (no .hydra/config.yaml or eval.json below it)")
    out = io.StringIO()
    w = csv.DictWriter(out, COLUMNS, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    write_text(root / "summary.csv", out.getvalue())
    md = to_markdown(rows)
    write_text(root / "summary.md", md)
    print(md, end="")
    failed = sum(r["status"] != "ok" for r in rows)
    if failed:
        print(f"{failed} of {len(rows)} jobs have no result", file=sys.stderr)
    return 0


def _root(argv: list[str]) -> Path:
    """The directory named by ``dir=PATH``, the tool's one argument (key=value, as the other tools)."""
    args = parse(PROG, argv, OPTIONS)
    if args.dir is None:
        raise ConfigError("dir=PATH is missing: expected a multirun or run directory (--help)")
    root = args.dir
    if not root.is_dir():
        raise MissingFileError(f"dir={str(root)!r} is not a directory")
    return root


if __name__ == "__main__":
    sys.exit(main())
