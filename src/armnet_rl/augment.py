"""Camera faults as image operations on batches: for training augmentation and the simulated camera.

A real gripper camera blurs along the arm's last move, shifts its white balance, exposure
and contrast between approaches, sees the panel lit unevenly, adds noise to every frame, and
is never exactly where the arm was told to go. :class:`CameraFaults` holds the size of each fault; :func:`apply` applies
them to a batch of frames ``[N, C, H, W]`` uint8 in whole-array operations.

``PRESETS["faults"]`` is what ``env.augment=faults`` trains with and what the simulated robot
protocol (``armnet_rl.deploy``) tests against. ``PRESETS["light"]`` (``env.augment=light``, beyond
the paper) is photometric alone, and wider: contrast from 0.4x to 1.6x, exposure from 0.6x to
1.4x and light falling off across the view by up to half, the range of a dim, hazy or unevenly
lit panel photo (the hard family's halved contrast and 45% fall-off lie inside it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from .errors import ConfigError

__all__ = ["CameraFaults", "PRESETS", "apply", "draw_gains", "motion_blur", "neutral_gains"]


@dataclass(frozen=True)
class CameraFaults:
    """Sizes of the camera faults (all 0: a perfect camera).

    Attributes:
        blur_px: motion blur along the last move, half-length in px of a 40 px frame (scaled
            with the frame size).
        white_balance: per-channel gains drawn in ``[1 - wb, 1 + wb]`` once per approach.
        exposure: a brightness gain in ``[1 - e, 1 + e]`` once per approach.
        contrast: a contrast factor in ``[1 - c, 1 + c]`` (around the frame mean) once per approach.
        light: uneven light, once per approach: the frame's brightness falls off linearly across
            it, in a random direction, to ``1 - u`` at the dark edge, ``u`` drawn in ``[0, light]``.
        noise: Gaussian noise std in grey levels, every frame.
        position_jitter_cm: std of the view centre's error (cm), every frame.
        share: the share of approaches (episodes) that have these faults, drawn at each
            approach's start; the others see a perfect camera. 1: every approach.
    """

    blur_px: float = 0.0
    white_balance: float = 0.0
    exposure: float = 0.0
    contrast: float = 0.0
    light: float = 0.0
    noise: float = 0.0
    position_jitter_cm: float = 0.0
    share: float = 1.0

    def __post_init__(self):
        if isinstance(self.share, bool) or not isinstance(self.share, (int, float)) or not 0 < self.share <= 1:
            raise ConfigError(f"camera fault share must be a number in (0, 1], got {self.share!r}")
        for name, value in self.__dict__.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value) or value < 0:
                raise ConfigError(f"camera fault {name} must be a number >= 0, got {value!r}")
        for name in ("white_balance", "exposure", "contrast", "light"):
            if getattr(self, name) >= 1:
                raise ConfigError(f"camera fault {name} must be < 1 (a gain spread), got {getattr(self, name)!r}")

    @property
    def any(self) -> bool:
        return any(v > 0 for k, v in self.__dict__.items() if k != "share")


PRESETS = {
    "none": CameraFaults(),
    "faults": CameraFaults(blur_px=1.0, white_balance=0.15, exposure=0.25, contrast=0.2, noise=5.0,
                           position_jitter_cm=0.5),
    "light": CameraFaults(white_balance=0.1, exposure=0.4, contrast=0.6, light=0.5),
}


def neutral_gains(n: int, channels: int) -> np.ndarray:
    """The gains of a perfect camera, ``[n, channels + 3]`` (:func:`draw_gains`'s layout)."""
    return np.concatenate([np.ones((n, channels + 1)), np.zeros((n, 2))], axis=1)


def draw_gains(rng: np.random.Generator, n: int, channels: int, faults: CameraFaults) -> np.ndarray:
    """Per-approach colour gains ``[n, channels + 3]``: channel gains, the contrast factor, then the
    uneven light's fall-off (0: none) and its direction (rad). The light's numbers are drawn only
    when ``faults.light > 0``, so that a preset without it draws the stream it always drew."""
    wb = rng.uniform(1 - faults.white_balance, 1 + faults.white_balance, (n, channels))
    ex = rng.uniform(1 - faults.exposure, 1 + faults.exposure, (n, 1))
    ct = rng.uniform(1 - faults.contrast, 1 + faults.contrast, (n, 1))
    light = np.zeros((n, 2))
    if faults.light > 0:
        light = np.stack([rng.uniform(0.0, faults.light, n), rng.uniform(0.0, 2 * np.pi, n)], axis=1)
    return np.concatenate([wb * ex, ct, light], axis=1)


def light_field(fall_off: np.ndarray, angle: np.ndarray, h: int, w: int) -> np.ndarray:
    """Gains ``[N, 1, h, w]`` of light falling off linearly across a frame: 1 at the bright edge,
    ``1 - fall_off`` (``[N]``) at the dark one, the dark side towards ``angle`` (``[N]``, rad; 0: right)."""
    x = np.linspace(-1.0, 1.0, w, dtype=np.float32)[None, None, :]
    y = np.linspace(-1.0, 1.0, h, dtype=np.float32)[None, :, None]
    c, s = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    t = (c * x + s * y) / (np.abs(c) + np.abs(s))  # -1 .. 1 across the frame
    return (1.0 - fall_off[:, None, None] * (1.0 + t) / 2.0).astype(np.float32)[:, None]


def motion_blur(frames: np.ndarray, moves: np.ndarray, half_length: int) -> np.ndarray:
    """Box blur of ``frames`` ``[N, C, H, W]`` float along each frame's move (0/1 vertical, 2/3
    horizontal, -1 none), ``2 * half_length + 1`` px long, edges repeated."""
    if half_length < 1:
        return frames
    out = frames.copy()
    k = half_length
    for axis, sel in ((2, (moves == 0) | (moves == 1)), (3, (moves == 2) | (moves == 3))):
        if not sel.any():
            continue
        x = frames[sel]
        pad = [(0, 0)] * 4
        pad[axis] = (k, k)
        xp = np.pad(x, pad, mode="edge")
        c = np.cumsum(xp, axis=axis, dtype=np.float64)
        c = np.concatenate([np.zeros_like(np.take(c, [0], axis=axis)), c], axis=axis)
        n = x.shape[axis]
        hi = np.take(c, np.arange(2 * k + 1, 2 * k + 1 + n), axis=axis)
        lo = np.take(c, np.arange(0, n), axis=axis)
        out[sel] = (hi - lo) / (2 * k + 1)
    return out


def apply(frames: np.ndarray, faults: CameraFaults, gains: np.ndarray, moves: np.ndarray,
          rng: np.random.Generator) -> np.ndarray:
    """Frames ``[N, C, H, W]`` uint8 as a faulty camera would give them.

    Args:
        gains: ``[N, C + 3]`` from :func:`draw_gains` (per approach).
        moves: ``[N]`` the last move of each frame (-1 for none, e.g. at reset).
    """
    if not faults.any:
        return frames
    x = frames.astype(np.float32)
    scale = frames.shape[-1] / 40.0
    x = motion_blur(x, np.asarray(moves), int(round(faults.blur_px * scale)))
    c = frames.shape[1]
    mean = x.mean(axis=(1, 2, 3), keepdims=True)
    x = (x - mean) * gains[:, c, None, None, None] + mean
    x = x * gains[:, :c, None, None]
    if faults.light > 0:
        x = x * light_field(gains[:, c + 1], gains[:, c + 2], *x.shape[-2:])
    if faults.noise > 0:
        x = x + rng.normal(0.0, faults.noise, x.shape).astype(np.float32)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)
