"""The panel scene: a high-resolution photo of an electrical panel and its target keypoint.

A :class:`PanelScene` is what the simulated camera looks at. It is either the built-in,
procedurally drawn panel (:func:`builtin_panel`, the default scene, shaped like the paper's
stitched 6798 x 5399 px photo at 100 px/cm) or the user's own photo with a YAML annotation
(:meth:`PanelScene.from_file`).

Coordinates are image pixels ``(x, y)`` of the *unpadded* image, x to the right and y down;
the padding (2000 px of constant colour on every side by default) lets a view centred on the
panel's edge stay inside the image.
"""
from __future__ import annotations

import functools
import hashlib
import importlib.resources
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import platformdirs
import yaml

from .errors import ConfigError, MissingFileError
from .files import atomic_path
from . import panel_drawing as _drawing
from .panel_drawing import STYLES, draw_panel, target_of

__all__ = ["PanelScene", "builtin_name", "builtin_panel", "default_cache_dir", "read_image"]

#: The drawing code's digest names every cached panel: any change to ``panel_drawing.py`` draws
#: the panels anew instead of serving stale ones. (A version number bumped by hand was once
#: forgotten when the decoys family changed, and ten of its panels came from the old drawing.)
DRAWING_DIGEST = hashlib.sha1(Path(_drawing.__file__).read_bytes()).hexdigest()[:10]
DEFAULT_PAD_PX = 2000
DEFAULT_PAD_COLOR = (40, 40, 40)


@dataclass(eq=False)
class PanelScene:
    """An RGB panel image with its scale, target and padding.

    Attributes:
        image: ``[H, W, 3]`` uint8 RGB, unpadded.
        px_per_cm: image scale in px per cm (> 0).
        target_px: the target keypoint ``(x, y)`` in px of the unpadded image.
        pad_px: constant padding added on every side, in px.
        pad_color: RGB colour of the padding.
        name: a short label for logs and figures.
    """

    image: np.ndarray
    px_per_cm: float
    target_px: tuple[float, float]
    pad_px: int = DEFAULT_PAD_PX
    pad_color: tuple[int, int, int] = DEFAULT_PAD_COLOR
    name: str = "panel"
    _padded: np.ndarray | None = field(default=None, repr=False)
    _rescaled: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            shape = getattr(img, "shape", None)
            dtype = getattr(img, "dtype", type(img).__name__)
            raise ConfigError(f"scene image must be an [H, W, 3] uint8 RGB array, got shape {shape} dtype {dtype}")
        if min(img.shape[:2]) < 1:
            raise ConfigError(f"scene image is empty: shape {img.shape}")
        self.px_per_cm = _positive_number(self.px_per_cm, "px_per_cm")
        try:
            tx, ty = (float(v) for v in self.target_px)
        except (TypeError, ValueError):
            raise ConfigError(f"target_px must be two numbers (x, y) in px, got {self.target_px!r}") from None
        h, w = img.shape[:2]
        if not (np.isfinite(tx) and np.isfinite(ty) and 0 <= tx < w and 0 <= ty < h):
            raise ConfigError(f"target_px {self.target_px!r} is outside the image (x in [0, {w}), y in [0, {h}))")
        self.target_px = (tx, ty)
        if isinstance(self.pad_px, bool) or not isinstance(self.pad_px, (int, np.integer)) or self.pad_px < 0:
            raise ConfigError(f"pad_px must be an integer >= 0, got {self.pad_px!r}")
        self.pad_px = int(self.pad_px)
        color = tuple(self.pad_color)
        if len(color) != 3 or not all(isinstance(c, (int, np.integer)) and 0 <= c <= 255 for c in color):
            raise ConfigError(f"pad_color must be three integers in [0, 255], got {self.pad_color!r}")
        self.pad_color = tuple(int(c) for c in color)

    # ------------------------------------------------------------------ geometry
    @property
    def size_px(self) -> tuple[int, int]:
        """``(width, height)`` of the unpadded image in px."""
        return self.image.shape[1], self.image.shape[0]

    @property
    def size_cm(self) -> tuple[float, float]:
        """``(width, height)`` of the unpadded image in cm."""
        w, h = self.size_px
        return w / self.px_per_cm, h / self.px_per_cm

    @property
    def padded_shape(self) -> tuple[int, int]:
        """``(height, width)`` of the padded image in px."""
        h, w = self.image.shape[:2]
        return h + 2 * self.pad_px, w + 2 * self.pad_px

    @property
    def padded(self) -> np.ndarray:
        """The padded image ``[H + 2 pad, W + 2 pad, 3]`` uint8, built once on first use."""
        if self._padded is None:
            p = self.pad_px
            self._padded = cv2.copyMakeBorder(self.image, p, p, p, p, cv2.BORDER_CONSTANT, value=self.pad_color)
        return self._padded

    def cm_to_px(self, cm: float) -> float:
        return float(cm) * self.px_per_cm

    def rescaled(self, px_per_cm: float) -> "PanelScene":
        """The same panel resampled to ``px_per_cm`` (INTER_AREA down, INTER_LINEAR up), target
        and padding scaled.

        Made once per scale and kept on this scene, so that cameras on it share their tables.
        """
        ppc = _positive_number(px_per_cm, "px_per_cm")
        if ppc == self.px_per_cm:
            return self
        if ppc not in self._rescaled:
            k = ppc / self.px_per_cm
            w, h = self.size_px
            size = (max(1, round(w * k)), max(1, round(h * k)))
            image = cv2.resize(self.image, size, interpolation=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR)
            kx, ky = size[0] / w, size[1] / h
            tx, ty = self.target_px
            target = (min((tx + 0.5) * kx - 0.5, size[0] - 1), min((ty + 0.5) * ky - 0.5, size[1] - 1))
            self._rescaled[ppc] = PanelScene(image, ppc, (max(0.0, target[0]), max(0.0, target[1])),
                                             pad_px=round(self.pad_px * k), pad_color=self.pad_color,
                                             name=f"{self.name}@{ppc:g}px/cm")
        return self._rescaled[ppc]

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_file(cls, image: str | os.PathLike, annotation: str | os.PathLike, **overrides) -> "PanelScene":
        """Load a user's panel photo and its annotation.

        Args:
            image: PNG, JPEG or TIFF file. EXIF orientation is applied as ``cv2.imread`` does.
            annotation: YAML file with ``target_px: [x, y]`` (px of the image as displayed
                after EXIF rotation) and ``px_per_cm: <float>``; optional ``pad_px``,
                ``pad_color: [r, g, b]`` and ``name``.
            overrides: fields that replace the annotation's (e.g. ``pad_px=3000``).

        Raises:
            FileNotFoundError: a file does not exist.
            ValueError: the image cannot be decoded, or the annotation is malformed.
        """
        fields = load_annotation(annotation)
        fields.update(overrides)
        fields.setdefault("name", resolve_path(image).stem)
        return cls(image=read_image(image), **fields)


def _positive_number(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name} must be a number > 0, got {value!r}")
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ConfigError(f"{name} must be a number > 0, got {value!r}")
    return value


def resolve_path(path: str | os.PathLike) -> Path:
    """A file path, or ``pkg://<package>/<path>``: a file shipped inside an installed Python
    package (e.g. ``pkg://matplotlib/mpl-data/sample_data/grace_hopper.jpg``), so that a config
    can name it on any machine."""
    text = str(path)
    if not text.startswith("pkg://"):
        return Path(path)
    package, _, rest = text[len("pkg://"):].partition("/")
    try:
        root = importlib.resources.files(package)
    except (ImportError, TypeError, ValueError):  # no such package, or a plain module
        raise MissingFileError(f"{text!r}: no installed package {package!r} to find {rest!r} in") from None
    return Path(str(root.joinpath(rest)))


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file (or ``pkg://`` path, see :func:`resolve_path`) as ``[H, W, 3]``
    uint8 RGB, refusing truncated or corrupt files."""
    path = resolve_path(path)
    if not path.is_file():
        raise MissingFileError(f"panel image not found: {str(path)!r}")
    data = path.read_bytes()
    if data[:3] == b"\xff\xd8\xff" and data.rstrip(b"\x00")[-2:] != b"\xff\xd9":
        # libjpeg decodes a truncated JPEG with a warning and grey fill: refuse it instead.
        raise ConfigError(f"panel image {str(path)!r} is a truncated JPEG (no end-of-image marker)")
    # IMREAD_COLOR honours the EXIF orientation tag, as documented for cv2.imread.
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ConfigError(f"panel image {str(path)!r} could not be decoded: expected a PNG, JPEG or TIFF file")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def load_annotation(path: str | os.PathLike) -> dict:
    """Read and check an annotation YAML; returns keyword arguments for :class:`PanelScene`."""
    path = resolve_path(path)
    if not path.is_file():
        raise MissingFileError(f"annotation file not found: {str(path)!r}")
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"annotation {str(path)!r} is not valid YAML: {first}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"annotation {str(path)!r} must be a mapping with target_px and px_per_cm, got {type(data).__name__}")
    known = {"target_px", "px_per_cm", "pad_px", "pad_color", "name"}
    unknown = sorted(set(map(str, data)) - known)
    if unknown:
        raise ConfigError(f"annotation {str(path)!r} has unknown keys {unknown}; expected some of {sorted(known)}")
    for key in ("target_px", "px_per_cm"):
        if key not in data:
            raise ConfigError(f"annotation {str(path)!r} is missing {key!r} (expected target_px: [x, y] and px_per_cm: <number>)")
    target = data["target_px"]
    if (
        not isinstance(target, (list, tuple))
        or len(target) != 2
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in target)
    ):
        raise ConfigError(f"annotation {str(path)!r}: target_px must be [x, y] in px, got {target!r}")
    if "pad_color" in data and isinstance(data["pad_color"], list):
        data["pad_color"] = tuple(data["pad_color"])
    if "name" in data:
        data["name"] = str(data["name"])
    return dict(data)


# ---------------------------------------------------------------------- built-in panel
def default_cache_dir() -> Path:
    """Where generated panels are cached: ``$ARMNET_RL_CACHE`` or the user's cache dir."""
    env = os.environ.get("ARMNET_RL_CACHE")
    if env:
        return Path(env)
    return Path(platformdirs.user_cache_dir("armnet_rl"))


def builtin_name(seed: int, style: str = "plain") -> str:
    """The built-in panel's label: ``builtin-3`` (plain family), ``builtin-hard-3``, ``builtin-decoys-3``."""
    return f"builtin-{seed}" if style == "plain" else f"builtin-{style}-{seed}"


def builtin_panel(
    seed: int = 0,
    width_px: int = 6798,
    height_px: int = 5399,
    px_per_cm: float = 100.0,
    pad_px: int = DEFAULT_PAD_PX,
    pad_color: tuple[int, int, int] = DEFAULT_PAD_COLOR,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
    style: str = "plain",
    without: tuple[str, ...] = (),
) -> PanelScene:
    """The built-in electrical panel, drawn procedurally and cached on disk.

    The same arguments always give the same image (bit for bit). The first call draws it
    (a few seconds at the default size) and stores it as ``.npy`` under
    :func:`default_cache_dir`; later calls memory-map the cached file. The last few images are
    kept in memory too (``builtin_panel.cache_clear()`` forgets them), but each call makes a new
    scene: what a scene builds on first use (its padded image and the cameras' tables, about
    0.6 GB at 100 px/cm) goes when the caller lets the scene go.

    Args:
        seed: random seed of the layout and texture.
        width_px, height_px: image size; the default is the paper's stitched photo.
        px_per_cm: scale; all parts are drawn in cm, so a smaller scale gives a smaller
            image of the same panel when width/height are scaled alike.
        style: the family, ``"plain"`` (the paper's setting), ``"hard"`` (look-alike parts,
            low contrast, uneven light, the target near the edge), ``"decoys"`` (plain with
            look-alike parts) or ``"decoys_wide"`` (the same, the target nearer the edges);
            :mod:`armnet_rl.panel_drawing`.
        without: the family's edits to leave out (``panel_drawing.EDITS``: the hard family's five,
            the decoys family's look-alikes; an ablation, ``armnet_rl.lab.ablate``), named
            ``builtin-hard-9-without-band-glare``.
    """
    if style not in STYLES:
        raise ConfigError(f"style={style!r} is not a panel family: expected one of {', '.join(STYLES)}")
    for name, v in (("width_px", width_px), ("height_px", height_px)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 200:
            raise ConfigError(f"{name} must be an integer >= 200, got {v!r}")
    px_per_cm = _positive_number(px_per_cm, "px_per_cm")
    without = tuple(without)
    try:
        image = _panel_image(seed, width_px, height_px, px_per_cm, cache, None if cache_dir is None else str(cache_dir),
                             style, without)
    except ValueError as e:  # an edit the family does not have
        raise ConfigError(str(e)) from None
    target = target_of(width_px, height_px, px_per_cm, seed, style)
    name = builtin_name(seed, style) + _without_suffix(without)
    return PanelScene(image, px_per_cm, target, pad_px, pad_color, name=name)


@functools.lru_cache(maxsize=4)
def _panel_image(seed: int, width_px: int, height_px: int, px_per_cm: float, cache: bool, cache_dir: str | None,
                 style: str, without: tuple[str, ...] = ()) -> np.ndarray:
    """The built-in panel's pixels ``[H, W, 3]`` uint8: the cached file memory-mapped, or drawn (and cached)."""
    family = "" if style == "plain" else f"{style}-"
    key = f"{DRAWING_DIGEST}-{family}s{seed}-{width_px}x{height_px}-{px_per_cm:g}{_without_suffix(without)}"
    path = None
    if cache:
        digest = hashlib.sha1(key.encode()).hexdigest()[:10]
        path = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        path = path / f"panel-{key}-{digest}.npy"
        if path.is_file():
            try:
                image = np.load(path, mmap_mode="r")
                if image.shape == (height_px, width_px, 3) and image.dtype == np.uint8:
                    return np.ascontiguousarray(image)
            except (OSError, ValueError):
                pass
    image, _ = draw_panel(seed, width_px, height_px, px_per_cm, style, without)
    if path is not None:
        _save_atomic(path, image)
    return np.ascontiguousarray(image)


builtin_panel.cache_clear = _panel_image.cache_clear


def _without_suffix(without: tuple[str, ...]) -> str:
    """``("band", "glare")`` -> ``"-without-band-glare"``; ``()`` -> ``""`` (the panel's name and cache key)."""
    return "-without-" + "-".join(without) if without else ""


def _save_atomic(path: Path, image: np.ndarray) -> None:
    try:
        with atomic_path(path) as tmp:
            np.save(tmp, image)
    except OSError:
        pass  # a read-only cache only costs the next run the drawing time
