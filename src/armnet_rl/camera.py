"""The simulated gripper camera: square views of a :class:`~armnet_rl.scene.PanelScene`.

An observation is a square window of ``view_cm`` centred on a position of the panel, shrunk
to ``out_size x out_size`` px, channels first, uint8 (RGB, or grey with one channel), as a
camera gives it.

Its reference meaning (:meth:`Camera.reference`) is: slice the window from the full-resolution
padded image and ``cv2.resize(..., INTER_AREA)``. That costs O(window pixels), 15-40 ms for a
4000 px window. :meth:`Camera.observe` gives the same image at O(output pixels): the window
in px is a whole multiple ``block`` of ``out_size``, so INTER_AREA is the mean over
``block x block`` cells; we average the padded image over such cells at every offset once
(one ``cv2.boxFilter``), after which a view is ``out_size**2`` reads. Both round to the
nearest level, so they agree within 1/255.
"""
from __future__ import annotations

import weakref

import cv2
import numpy as np

from .errors import ConfigError
from .scene import PanelScene

__all__ = ["Camera"]

# The box-filtered phases of a padded scene per block size, shared by all cameras on it.
_PHASES: "weakref.WeakKeyDictionary[PanelScene, dict[int, np.ndarray]]" = weakref.WeakKeyDictionary()


class Camera:
    """Views of ``view_cm`` x ``view_cm`` of a scene, as ``[C, out_size, out_size]`` uint8.

    Args:
        scene: the panel.
        view_cm: side of the square view on the panel, in cm (> 0).
        out_size: side of the observation in px (> 0).
        grey: one grey channel instead of RGB.

    The window is ``view_px = out_size * round(view_cm * px_per_cm / out_size)`` px wide
    (rounded to a whole number of px per output px; at 100 px/cm the 40 cm and 20 cm views
    are exact). Views that reach past the padded image are clamped to its border.
    """

    def __init__(self, scene: PanelScene, view_cm: float, out_size: int = 40, grey: bool = False):
        if isinstance(view_cm, bool) or not isinstance(view_cm, (int, float)) or not view_cm > 0:
            raise ConfigError(f"view_cm must be a number > 0, got {view_cm!r}")
        if isinstance(out_size, bool) or not isinstance(out_size, int) or out_size < 1:
            raise ConfigError(f"out_size must be an integer >= 1, got {out_size!r}")
        self.scene = scene
        self.view_cm = float(view_cm)
        self.out_size = out_size
        self.grey = bool(grey)
        self.block = max(1, int(round(view_cm * scene.px_per_cm / out_size)))
        self.view_px = self.block * out_size
        ph, pw = scene.padded_shape
        if self.view_px > min(ph, pw) or self.view_px / 2 > scene.pad_px:
            raise ConfigError(
                f"view {view_cm:g} cm ({self.view_px} px) does not fit the padded scene "
                f"({pw} x {ph} px, padding {scene.pad_px} px): a view centred on the panel's edge "
                f"needs padding >= {self.view_px // 2} px"
            )
        self.channels = 1 if grey else 3

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(C, H, W)`` of one observation."""
        return (self.channels, self.out_size, self.out_size)

    def origins(self, centers_px: np.ndarray) -> np.ndarray:
        """Top-left corners ``[N, 2]`` (x, y) in padded px of the windows centred on ``centers_px``.

        ``centers_px`` is ``[N, 2]`` (x, y) in px of the unpadded image.
        """
        ph, pw = self.scene.padded_shape
        c = np.asarray(centers_px, dtype=np.float64).reshape(-1, 2)
        o = np.rint(c + self.scene.pad_px - self.view_px / 2).astype(np.int64)
        o[:, 0] = np.clip(o[:, 0], 0, pw - self.view_px)
        o[:, 1] = np.clip(o[:, 1], 0, ph - self.view_px)
        return o

    def reference(self, center_px) -> np.ndarray:
        """The meaning of an observation: slice + ``INTER_AREA``. Slow; for tests and benchmarks."""
        (x0, y0), = self.origins(np.asarray(center_px)[None])
        window = self.scene.padded[y0 : y0 + self.view_px, x0 : x0 + self.view_px]
        small = cv2.resize(window, (self.out_size, self.out_size), interpolation=cv2.INTER_AREA)
        return self._to_chw(small[None])[0]

    def observe(self, centers_px: np.ndarray) -> np.ndarray:
        """Observations ``[N, C, out, out]`` uint8 for centres ``[N, 2]`` (x, y) in px, in one gather."""
        phases = self._phases()  # [b, b, Hs, Ws, 3]
        b, n_out = self.block, self.out_size
        o = self.origins(centers_px)
        (rx, ix), (ry, iy) = np.divmod(o[:, 0], b)[::-1], np.divmod(o[:, 1], b)[::-1]
        if len(o) == 1:
            hwc = phases[ry[0], rx[0], iy[0] : iy[0] + n_out, ix[0] : ix[0] + n_out][None]
        else:
            hs, ws = phases.shape[2:4]
            base = ((ry * b + rx) * hs + iy) * ws + ix
            k = np.arange(n_out)
            index = base[:, None, None] + (k * ws)[None, :, None] + k[None, None, :]  # [N, out, out]
            hwc = np.take(phases.reshape(-1, 3), index, axis=0)
        return self._to_chw(hwc)

    def _to_chw(self, hwc: np.ndarray) -> np.ndarray:
        n = hwc.shape[0]
        if self.grey:
            # One cvtColor over the N views stacked vertically, as the reference converts one.
            g = cv2.cvtColor(hwc.reshape(n * self.out_size, self.out_size, 3), cv2.COLOR_RGB2GRAY)
            return g.reshape(n, 1, self.out_size, self.out_size)
        return np.ascontiguousarray(hwc.transpose(0, 3, 1, 2))

    def _phases(self) -> np.ndarray:
        """Cell means of the padded image at every offset, split by offset modulo ``block``.

        ``phases[ry, rx, i, j]`` is the mean of the ``block x block`` cell whose top-left
        corner is at padded px ``(y, x) = (ry + i * block, rx + j * block)``: the pixel that
        INTER_AREA gives there. A view is then a contiguous ``out x out`` slice of one phase,
        which keeps the reads of one view close together in memory.
        """
        per_scene = _PHASES.setdefault(self.scene, {})
        b = self.block
        if b not in per_scene:
            padded = self.scene.padded
            ph, pw = padded.shape[:2]
            hs, ws = -(-ph // b), -(-pw // b)
            cells = np.zeros((hs * b, ws * b, 3), np.uint8)
            # anchor (0, 0): cells[y, x] = mean(padded[y:y+b, x:x+b]).
            cv2.boxFilter(padded, -1, (b, b), dst=cells[:ph, :pw], anchor=(0, 0), normalize=True,
                          borderType=cv2.BORDER_REPLICATE)
            per_scene[b] = np.ascontiguousarray(cells.reshape(hs, b, ws, b, 3).transpose(1, 3, 0, 2, 4))
        return per_scene[b]
