"""Every file the project writes is written here, atomically: a run never loses what it wrote.

Each writer puts the data into a temporary file beside the destination (same directory, so the
rename stays on one file system), flushes it to disk and renames it over the destination with
``os.replace``. A reader, or a run killed at any moment, sees the old file or the new one, never
half of one. The temporary name keeps the destination's suffix (``.last.pt.tmp-123.pt``)
because some writers pick the format from it (matplotlib, numpy, h5py, ONNX).
This module imports nothing of the project.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

__all__ = ["atomic_path", "atomic_dir", "write_text", "write_json", "save_torch", "save_yaml", "save_figure",
           "copy_file"]


@contextlib.contextmanager
def atomic_path(path: str | Path, durable: bool = True) -> Iterator[Path]:
    """A temporary path to write ``path``'s new contents to; renamed onto ``path`` when the block
    ends without an exception, removed when it raises. Creates the parent directory.

    ``durable``: flush the new contents to the disk before the rename (``fsync``), so that
    even a power cut leaves the old or the new file. Without it the rename is still atomic for
    every reader and against a killed process; a file rewritten on every collector batch
    (``metrics.csv``) skips it: an fsync cost 80 ms, 8% of an ANN run."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        if durable:
            _fsync(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """A temporary directory to fill; it replaces the directory ``path`` when the block ends.

    Between removing the old ``path`` and the rename there is no ``path``: keep a pointer to
    the directory (e.g. in a checkpoint written after this) rather than a fixed name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        yield tmp
        shutil.rmtree(path, ignore_errors=True)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_text(path: str | Path, text: str, durable: bool = True) -> Path:
    with atomic_path(path, durable) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | Path, obj) -> Path:
    """``obj`` as indented JSON; numpy scalars and arrays become numbers and lists."""
    return write_text(path, json.dumps(obj, indent=2, default=_json_default))


def save_torch(obj, path: str | Path) -> Path:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)
    return Path(path)


def save_yaml(cfg, path: str | Path) -> Path:
    """An OmegaConf config (or a plain dict) as YAML."""
    with atomic_path(path) as tmp:
        OmegaConf.save(cfg, tmp)
    return Path(path)


def save_figure(fig, path: str | Path, **kwargs) -> Path:
    """A matplotlib figure, in the format of ``path``'s suffix (``kwargs`` go to ``savefig``)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kwargs)
    return Path(path)


def copy_file(src: str | Path, dest: str | Path) -> Path:
    with atomic_path(dest) as tmp:
        shutil.copyfile(src, tmp)
    return Path(dest)


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")
