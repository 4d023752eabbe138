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
``PRESETS["light_band"]`` adds a shadow band fixed on the panel, as an object between the lamp
and the panel casts (the hard family's band is one); the camera moves across it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from .errors import ConfigError

__all__ = ["CameraFaults", "PRESETS", "apply", "band_field", "draw_gains", "motion_blur", "neutral_gains"]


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
        shadow: a shadow band, once per approach: a straight band fixed on the panel (it moves
            through the frame as the camera moves), darker at its middle by ``u`` drawn in
            ``[0, shadow]``, falling off as a Gaussian ``exp(-(d / width)^2)`` of the distance ``d``
            from its middle line; width 0.1-1.0 half-views (2-20 cm in the far view; the hard
            family's band is about 4 cm), in any direction, its middle line within 1.5
            half-views of the approach's start.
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
    shadow: float = 0.0
    noise: float = 0.0
    position_jitter_cm: float = 0.0
    share: float = 1.0

    def __post_init__(self):
        if isinstance(self.share, bool) or not isinstance(self.share, (int, float)) or not 0 < self.share <= 1:
            raise ConfigError(f"camera fault share must be a number in (0, 1], got {self.share!r}")
        for name, value in self.__dict__.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value) or value < 0:
                raise ConfigError(f"camera fault {name} must be a number >= 0, got {value!r}")
        for name in ("white_balance", "exposure", "contrast", "light", "shadow"):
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
    "light_band": CameraFaults(white_balance=0.1, exposure=0.4, contrast=0.6, light=0.5, shadow=0.4),
}

EXTRA = 8  # the gains' columns after the channel gains: contrast, light (2), shadow band (5)


def neutral_gains(n: int, channels: int) -> np.ndarray:
    """The gains of a perfect camera, ``[n, channels + EXTRA]`` (:func:`draw_gains`'s layout)."""
    return np.concatenate([np.ones((n, channels + 1)), np.zeros((n, EXTRA - 1))], axis=1)


def draw_gains(rng: np.random.Generator, n: int, channels: int, faults: CameraFaults,
               centres_px: np.ndarray | None = None, half_view_px: np.ndarray | float | None = None) -> np.ndarray:
    """Per-approach gains ``[n, channels + EXTRA]``: the channel gains, the contrast factor, the
    uneven light's fall-off (0: none) and its direction (rad), then the shadow band's depth (0:
    none), direction (rad), middle line (its offset along the direction, panel px) and width
    (panel px), and the view's half side (panel px).

    ``centres_px`` ``[n, 2]`` (the approaches' starts on the panel) and ``half_view_px`` (``[n]``
    or one number) place the band; needed only with ``faults.shadow > 0``. The light's and the
    band's numbers are drawn only when asked for, so that a preset without them draws the stream
    it always drew."""
    wb = rng.uniform(1 - faults.white_balance, 1 + faults.white_balance, (n, channels))
    ex = rng.uniform(1 - faults.exposure, 1 + faults.exposure, (n, 1))
    ct = rng.uniform(1 - faults.contrast, 1 + faults.contrast, (n, 1))
    light = np.zeros((n, 2))
    if faults.light > 0:
        light = np.stack([rng.uniform(0.0, faults.light, n), rng.uniform(0.0, 2 * np.pi, n)], axis=1)
    band = np.zeros((n, 5))
    if faults.shadow > 0:
        if centres_px is None or half_view_px is None:
            raise ValueError("a shadow band is placed on the panel: draw_gains needs centres_px and half_view_px")
        half = np.broadcast_to(np.asarray(half_view_px, dtype=np.float64), (n,))
        depth, angle = rng.uniform(0.0, faults.shadow, n), rng.uniform(0.0, np.pi, n)
        normal = np.stack([np.cos(angle), np.sin(angle)], axis=1)
        offset = np.sum(np.asarray(centres_px, dtype=np.float64) * normal, axis=1) + rng.uniform(-1.5, 1.5, n) * half
        band = np.stack([depth, angle, offset, rng.uniform(0.1, 1.0, n) * half, half], axis=1)
    return np.concatenate([wb * ex, ct, light, band], axis=1)


def light_field(fall_off: np.ndarray, angle: np.ndarray, h: int, w: int) -> np.ndarray:
    """Gains ``[N, 1, h, w]`` of light falling off linearly across a frame: 1 at the bright edge,
    ``1 - fall_off`` (``[N]``) at the dark one, the dark side towards ``angle`` (``[N]``, rad; 0: right)."""
    x = np.linspace(-1.0, 1.0, w, dtype=np.float32)[None, None, :]
    y = np.linspace(-1.0, 1.0, h, dtype=np.float32)[None, :, None]
    c, s = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    t = (c * x + s * y) / (np.abs(c) + np.abs(s))  # -1 .. 1 across the frame
    return (1.0 - fall_off[:, None, None] * (1.0 + t) / 2.0).astype(np.float32)[:, None]


def band_field(band: np.ndarray, positions_px: np.ndarray, h: int, w: int) -> np.ndarray:
    """Gains ``[N, 1, h, w]`` of a shadow band fixed on the panel, seen by frames centred at
    ``positions_px`` ``[N, 2]`` (panel px). ``band`` ``[N, 5]``: depth, direction (rad), middle
    line (px along the direction), width (px), the view's half side (px) (:func:`draw_gains`)."""
    depth, angle, offset, width, half = (band[:, k, None, None] for k in range(5))
    # Each frame pixel's place on the panel (px), its middle at the view's centre.
    u = (np.arange(w, dtype=np.float64) + 0.5) / w * 2.0 - 1.0
    v = (np.arange(h, dtype=np.float64) + 0.5) / h * 2.0 - 1.0
    px = positions_px[:, 0, None, None] + half * u[None, None, :]
    py = positions_px[:, 1, None, None] + half * v[None, :, None]
    d = px * np.cos(angle) + py * np.sin(angle) - offset
    return (1.0 - depth * np.exp(-(d / np.maximum(width, 1e-9)) ** 2)).astype(np.float32)[:, None]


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
          rng: np.random.Generator, positions_px: np.ndarray | None = None) -> np.ndarray:
    """Frames ``[N, C, H, W]`` uint8 as a faulty camera would give them.

    Args:
        gains: ``[N, C + EXTRA]`` from :func:`draw_gains` (per approach).
        moves: ``[N]`` the last move of each frame (-1 for none, e.g. at reset).
        positions_px: ``[N, 2]`` where each frame's centre is on the panel (px); needed only
            with ``faults.shadow > 0``.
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
    if faults.shadow > 0:
        if positions_px is None:
            raise ValueError("a shadow band is fixed on the panel: apply needs the frames' positions_px")
        x = x * band_field(gains[:, c + 3:c + 8], np.asarray(positions_px, dtype=np.float64), *x.shape[-2:])
    if faults.noise > 0:
        x = x + rng.normal(0.0, faults.noise, x.shape).astype(np.float32)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)
