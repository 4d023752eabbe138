"""``metrics.csv``: one row per collector batch (and, optionally, TorchRL's TensorBoard logger)."""
from __future__ import annotations

import csv
import io
from pathlib import Path

from torchrl.record.loggers import get_logger

from .errors import ConfigError
from .files import write_text

__all__ = ["METRIC_FIELDS", "Metrics", "batch_metrics"]

METRIC_FIELDS = [
    # time_s: wall clock since the run (or its resume) started; train_s: the same without the
    # periodic evaluations (the clock a training-speed comparison uses).
    "frames", "updates", "time_s", "train_s", "loss", "mean_q", "epsilon", "beta", "episodes", "episode_return",
    "train_success_rate", "train_final_distance_cm", "success_rate", "mean_final_distance_cm", "event_rate", "lr",
    "train_synops_per_frame", "synops_per_decision",
]


class Metrics:
    """``metrics.csv`` (one row per collector batch) and, optionally, TorchRL's TensorBoard logger."""

    def __init__(self, cfg, run_dir: Path, resume_frames: int | None):
        self.path = run_dir / "metrics.csv"
        self.enabled = cfg.logger != "none"
        self.tb = None
        if cfg.logger == "tensorboard":
            try:
                self.tb = get_logger("tensorboard", logger_name=str(run_dir), experiment_name="tb")
            except ImportError:
                raise ConfigError("logger=tensorboard needs the tensorboard package: pip install tensorboard") from None
        if not self.enabled:
            return
        rows = []
        if resume_frames is not None and self.path.is_file():
            # Rows written after the checkpoint by the interrupted run are dropped: they are redone.
            with open(self.path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(float(r["frames"])) <= resume_frames]
        self.rows = rows
        self._write()

    def log(self, row: dict) -> None:
        if self.tb is not None:
            for k, v in row.items():
                if k != "frames" and v is not None and v == v:
                    self.tb.log_scalar(k, float(v), step=int(row["frames"]))
        if self.enabled:
            self.rows.append({k: _fmt(row.get(k)) for k in METRIC_FIELDS})
            self._write()

    def _write(self) -> None:
        # The whole file each time (a few hundred rows), so that a kill never leaves half a row.
        out = io.StringIO()
        w = csv.DictWriter(out, METRIC_FIELDS)
        w.writeheader()
        w.writerows(self.rows)
        # No fsync per row (see files.atomic_path): the checkpoint, which is durable, is what a
        # resume starts from, and it rewrites the rows after it.
        write_text(self.path, out.getvalue(), durable=False)


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def batch_metrics(data) -> dict:
    """Episode statistics of the episodes that ended in a collected batch, and the mean max-Q."""
    nxt = data["next"]
    done = nxt["done"].reshape(-1)
    row = {"episodes": int(done.sum())}
    if "action_value" in data.keys():
        row["mean_q"] = float(data["action_value"].max(-1).values.mean())
    if done.any():
        row["episode_return"] = float(nxt["episode_reward"].reshape(-1)[done].mean())
        row["train_success_rate"] = float(nxt["success"].reshape(-1)[done].float().mean())
        row["train_final_distance_cm"] = float(nxt["distance_cm"].reshape(-1)[done].mean())
    return row
