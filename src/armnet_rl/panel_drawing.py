"""The built-in procedural panel: an electrical cabinet drawn with OpenCV, the thermostat its target.

:func:`draw_panel` draws it for a seed at any size and scale (px/cm), and :func:`target_of` gives
the thermostat's centre (px) without drawing. :func:`armnet_rl.scene.builtin_panel` caches the
drawing on disk under a name that holds this file's digest, so that a change here draws anew.

Four families (``style``), each a panel per seed:

- ``"plain"`` (the default, the paper's setting): the thermostat at the top centre, the only one
  of its kind, under soft, nearly even light.
- ``"hard"``: what real panel photos bring and the plain family lacks. The target sits in the top
  right corner, 12-16 cm from the right edge; three look-alike thermostats (the same box and
  dial, a grey needle, no LED) are mounted elsewhere, one of them in the top zone, 26-32 cm left
  of the target; the contrast is halved towards the mean grey; the light falls off by up to 45%
  across the panel, with a shadow band and a glare spot. A policy trained on plain panels meets
  these scenes for the first time when it is evaluated on them (README, The panel world).
- ``"decoys"`` (beyond the paper, a training family): the plain panel's parts, contrast and light,
  with the thermostat (and the parts laid out around it) anywhere along the top zone, 14 cm or
  more from either edge, and three look-alike thermostats: one in the top zone 18-30 cm left or
  right of the target, two on the device rows. Neither the place nor the surroundings tell the
  target then, only what it alone has (the red needle, the LED, its label), so that a policy
  trained on it has to look at the thermostat itself; the hard family's contrast and light it
  does not have (README, Panels it has not seen).
- ``"decoys_wide"``: the decoys family with the target anywhere 12 cm or more from either edge
  (the decoys family keeps 14 cm), as close to an edge as the hard family's; a seed makes the
  decoys panel's random draws, with the target (and the layout around it) where the wider range
  puts it. For a policy that must search across most of the panel's width before the target comes
  into view.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["STYLES", "EDITS", "HARD_EDITS", "draw_panel", "target_of"]

STYLES = ("plain", "hard", "decoys", "decoys_wide")
# The hard family's edits of a drawn panel, each of which ``draw_panel(..., without=...)`` can leave
# out (to tell which of them fails a policy: ``armnet_rl.lab.ablate``). Its place of the target is
# not one: the layout is drawn around it.
HARD_EDITS = ("look_alikes", "contrast", "falloff", "band", "glare")
# Each family's edits of the plain layout that can be left out; the decoys family's look-alikes
# alone (its target's place is the layout's, not an edit).
EDITS = {"plain": (), "hard": HARD_EDITS, "decoys": ("look_alikes",), "decoys_wide": ("look_alikes",)}
# How close to either edge (cm) each decoys family puts its target.
_EDGE_CM = {"decoys": 14.0, "decoys_wide": 12.0}


def target_of(w: int, h: int, ppc: float, seed: int, style: str = "plain") -> tuple[float, float]:
    """Centre of the thermostat dial (px): top centre, shifted a little with the seed; in the hard
    family near the top right corner, 12-16 cm from the right edge; in the decoys family anywhere
    along the top, 14 cm or more from either edge (``decoys_wide``: 12 cm)."""
    _check_style(style)
    rng = np.random.default_rng([seed, 7])
    dx = rng.uniform(-3.0, 3.0) * ppc
    y = round(min(11.0 * ppc, h * 0.25))
    if style == "hard":
        return (round(w - (14.0 * ppc + dx * 2 / 3)), y)
    if style in _EDGE_CM:
        edge = _EDGE_CM[style] * ppc
        return (round(edge + rng.uniform(0.0, 1.0) * (w - 2 * edge)), y)
    return (round(w / 2 + dx), y)


def _check_style(style: str) -> None:
    if style not in STYLES:
        raise ValueError(f"style={style!r} is not a panel family: expected one of {', '.join(STYLES)}")


# Colours (RGB) of the parts. Values are picked from photos of real cabinets.
_PLATE = (196, 178, 132)  # galvanised mounting plate
_FRAME = (205, 206, 200)  # RAL 7035 enclosure
_DUCT = (150, 153, 150)
_RAIL = (185, 188, 192)
_WIRE_COLORS = [(30, 60, 160), (120, 70, 30), (25, 25, 25), (200, 190, 30), (90, 90, 90), (180, 30, 30)]


def draw_panel(seed: int, w: int, h: int, ppc: float, style: str = "plain",
               without: tuple[str, ...] = ()) -> tuple[np.ndarray, tuple[float, float]]:
    """Draw the panel ``[h, w, 3]`` uint8 RGB at ``ppc`` px/cm, and its target (px). Parts are laid
    out in cm, so their look is scale-free.

    The layout gives every region a look of its own (rows differ in device type and colour;
    the left and right halves differ in content), so that a 20 cm or 40 cm view tells the
    policy where it is, as a real panel does. ``style="hard"``: see the module's docstring.
    ``without``: the family's edits (:data:`EDITS`) to leave out, the rest of the panel drawn
    bit for bit as with them (where the falloff goes, the plain family's soft light stays).
    """
    _check_style(style)
    if any(e not in EDITS[style] for e in without):
        raise ValueError(f"without={list(without)!r} is not a set of the {style} family's edits: expected a subset of "
                         f"{', '.join(EDITS[style]) or 'nothing (it has none)'}")
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = _PLATE

    def P(v: float) -> int:  # cm -> px
        return int(round(v * ppc))

    W, H = w / ppc, h / ppc  # panel size in cm
    target = target_of(w, h, ppc, seed, style)
    tx, ty = target[0] / ppc, target[1] / ppc

    # Mounting plate: brushed texture in vertical strokes (cheap: one row of noise stretched).
    strokes = rng.normal(0, 7, (1, w)).astype(np.float32)
    strokes = cv2.GaussianBlur(strokes, (0, 0), sigmaX=max(ppc * 0.05, 0.5))
    img[:] = np.clip(np.array(_PLATE, np.float32) + strokes[..., None], 0, 255).astype(np.uint8)

    # Enclosure frame with screws, and the door edge on the left.
    frame = 3.0
    for (x0, y0, x1, y1) in [(0, 0, W, frame), (0, H - frame, W, H), (0, 0, frame, H), (W - frame, 0, W, H)]:
        cv2.rectangle(img, (P(x0), P(y0)), (P(x1), P(y1)), _FRAME, -1)
    cv2.rectangle(img, (P(frame), P(frame)), (P(W - frame), P(H - frame)), (120, 120, 115), max(P(0.15), 1))
    for sx in (1.5, W - 1.5):
        for sy in (1.5, H / 3, 2 * H / 3, H - 1.5):
            _screw(img, P(sx), P(sy), P(0.45), rng)
    door = 4.0
    cv2.rectangle(img, (0, 0), (P(door), h), (95, 98, 100), -1)
    cv2.rectangle(img, (P(door - 0.8), 0), (P(door), h), (20, 20, 20), -1)  # rubber gasket
    for hy in (H * 0.18, H * 0.82):  # hinges
        cv2.rectangle(img, (P(0.6), P(hy - 3)), (P(door - 1.2), P(hy + 3)), (60, 62, 64), -1)
        _screw(img, P(door / 2 - 0.3), P(hy - 1.5), P(0.35), rng)
        _screw(img, P(door / 2 - 0.3), P(hy + 1.5), P(0.35), rng)

    inner_x0, inner_x1 = door + 1.5, W - frame - 1.5

    # Top zone: cable duct, thermostat (the target), a fan grille left and terminals right.
    duct_y = ty + 7.0
    _duct(img, P(inner_x0), P(duct_y), P(inner_x1), P(duct_y + 4.0), P, horizontal=True)
    _thermostat(img, tx, ty, P, rng)
    # The fan grille at the left gives way to a thermostat near the left edge (the decoys family
    # puts one there): it ends 1.5 cm before the box, and is left out when less than 3 cm is left.
    grille_x1 = min(inner_x0 + 15, tx - 6.5)
    if grille_x1 - (inner_x0 + 3) >= 3.0:
        _grille(img, P(inner_x0 + 3), P(ty - 5.5), P(grille_x1), P(ty + 5.5), P)
    _terminals(img, tx + 9.0, ty - 2.0, inner_x1 - 2.0, 6.0, P, rng, palette=[(60, 90, 200), (120, 120, 120)])
    _label(img, tx - 5.0, ty - 7.5, "THERMOSTAT TH1", P, scale_cm=0.9)
    _warning(img, tx - 14.0, ty - 3.0, 5.0, P)

    # Rows of DIN rails, each with its own device type and colour, wiring up into ducts.
    row_top = duct_y + 5.5
    n_rows = max(1, int((H - frame - 2.0 - row_top) // 12.5))
    row_h = (H - frame - 2.0 - row_top) / n_rows
    styles = [
        dict(body=(236, 236, 232), handle=(30, 30, 30), width=1.8),   # white MCBs
        dict(body=(60, 62, 66), handle=(210, 40, 40), width=2.7),     # dark RCDs
        dict(body=(228, 226, 210), handle=(40, 80, 190), width=3.6),  # contactors
        dict(body=(40, 110, 190), handle=(235, 235, 235), width=1.2), # blue terminals
        dict(body=(200, 200, 200), handle=(40, 150, 60), width=4.5),  # relays
    ]
    for r in range(n_rows):
        y0 = row_top + r * row_h
        kind = styles[r % len(styles)]
        rail_y = y0 + row_h * 0.42
        cv2.rectangle(img, (P(inner_x0), P(rail_y - 1.75)), (P(inner_x1), P(rail_y + 1.75)), _RAIL, -1)
        for hx in np.arange(inner_x0 + 1.0, inner_x1, 2.5):  # rail slots
            cv2.rectangle(img, (P(hx), P(rail_y - 0.3)), (P(hx + 1.2), P(rail_y + 0.3)), (110, 112, 115), -1)
        # Left half: a few large devices; right half: narrow devices. The split shifts per row.
        split = tx + rng.uniform(-6, 6)
        x = inner_x0 + 1.0
        col = 0
        while x < inner_x1 - 1.0:
            big = x < split and rng.random() < 0.35
            dw = kind["width"] * (2.5 if big else 1.0) * rng.choice([1.0, 1.0, 2.0])
            if x + dw > inner_x1 - 1.0:
                break
            if rng.random() < 0.08:  # a gap on the rail
                x += dw
                continue
            _device(img, x, y0 + row_h * 0.12, dw, row_h * 0.62, kind, P, rng, f"{r + 1}Q{col + 1}")
            for k in range(int(max(1, dw // 1.8))):
                wx = x + (k + 0.5) * dw / max(1, int(dw // 1.8))
                color = _WIRE_COLORS[int(rng.integers(len(_WIRE_COLORS)))]
                _wire(img, wx, y0 + row_h * 0.12, y0 - 1.0, P, color, rng)
            x += dw + 0.05
            col += 1
        # Duct between this row and the next.
        dy = y0 + row_h * 0.80
        _duct(img, P(inner_x0), P(dy), P(inner_x1), P(dy + row_h * 0.16), P, horizontal=True)
        _label(img, inner_x0 + 0.5, y0 + row_h * 0.03, f"ROW {r + 1}  X{r + 1}", P, scale_cm=0.8)

    # Cable glands along the bottom.
    for gx in np.arange(inner_x0 + 3, inner_x1 - 2, 5.5):
        cv2.circle(img, (P(gx), P(H - frame - 1.2)), P(1.1), (35, 35, 35), -1)
        cv2.circle(img, (P(gx), P(H - frame - 1.2)), P(0.5), (70, 70, 70), -1)

    # Lighting: a soft gradient and vignette, then sensor noise, as a photo has.
    yy = np.linspace(-1, 1, h, dtype=np.float32)[:, None]
    xx = np.linspace(-1, 1, w, dtype=np.float32)[None, :]
    light = 1.0 - 0.10 * (xx * xx + yy * yy) + 0.05 * xx - 0.04 * yy
    # Each family's edits draw from a random stream of their own, so that the plain family's numbers
    # are drawn as they always were.
    if style == "hard":
        light = _make_hard(img, tx, ty, row_top, inner_x0, inner_x1, H, P, xx, yy, np.random.default_rng([seed, 11]),
                           light, without)
    elif style in _EDGE_CM:
        rng = np.random.default_rng([seed, 13])
        d = rng.uniform(18.0, 30.0)
        sides = [x for x in (tx - d, tx + d) if inner_x0 + 5.0 <= x <= inner_x1 - 5.0]
        top_x = sides[int(rng.integers(len(sides)))] if sides else float(np.clip(tx - d, inner_x0 + 5.0, inner_x1 - 5.0))
        if "look_alikes" not in without:  # (the last numbers of the family's own stream)
            _look_alikes(img, [(top_x, ty)], row_top, inner_x0, inner_x1, H, P, rng)
    # Row blocks bound the float32 working memory to a few hundred MB.
    noise_rng = np.random.default_rng([seed, 1])
    block = 512
    for r0 in range(0, h, block):
        r1 = min(h, r0 + block)
        part = img[r0:r1].astype(np.float32) * light[r0:r1, :, None]
        part += noise_rng.normal(0.0, 3.0, part.shape).astype(np.float32)
        img[r0:r1] = np.clip(part, 0, 255).astype(np.uint8)
    return img, target


def _make_hard(img, tx, ty, row_top, inner_x0, inner_x1, H, P, xx, yy, rng, soft_light, without=()) -> np.ndarray:
    """The hard family's edits of a drawn panel (in place): look-alike thermostats and halved
    contrast. Returns its light field ``[h, w]``: a steep fall-off, a shadow band and a glare spot.
    ``without``: edits to leave out (:data:`HARD_EDITS`); the random numbers are drawn all the same,
    so that the others stay as they are. ``soft_light``: the plain family's, kept without the falloff."""
    # Look-alikes: one in the top zone, 26-32 cm left of the target (its context, the duct below,
    # is the target's), two on the device rows.
    before = img.copy() if "look_alikes" in without else None
    _look_alikes(img, [(tx - rng.uniform(26.0, 32.0), ty)], row_top, inner_x0, inner_x1, H, P, rng)
    # Contrast halved towards the mean grey, as a dim or hazy photo has (the mean with the
    # look-alikes, so that leaving them out changes their pixels alone).
    mean = img.reshape(-1, 3).mean(axis=0).astype(np.float32)
    if before is not None:
        img[:] = before
    if "contrast" not in without:
        for r0 in range(0, img.shape[0], 512):
            part = img[r0:r0 + 512].astype(np.float32)
            img[r0:r0 + 512] = np.clip(mean + 0.5 * (part - mean), 0, 255).astype(np.uint8)
    # Uneven light: 45% darker at the dark side (left or right, per seed), a shadow band across.
    side = 1.0 if rng.random() < 0.5 else -1.0
    light = 0.775 + 0.225 * side * xx - 0.05 * yy if "falloff" not in without else soft_light
    a = rng.uniform(-0.6, 0.6)
    band = np.abs(yy * np.cos(a) - xx * np.sin(a) - rng.uniform(-0.5, 0.5))
    if "band" not in without:
        light = light - 0.18 * np.exp(-(band / 0.12) ** 2)
    gx, gy = rng.uniform(-0.8, 0.8, 2)
    if "glare" not in without:
        light = light + 0.35 * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / 0.02)
    return light.astype(np.float32)


def _look_alikes(img, spots, row_top, inner_x0, inner_x1, H, P, rng) -> None:
    """Look-alike thermostats (cm) at ``spots`` and two more at random on the device rows."""
    spots = list(spots)
    for _ in range(2):
        spots.append((rng.uniform(inner_x0 + 6.0, inner_x1 - 6.0), rng.uniform(row_top + 6.0, H - 10.0)))
    for x, y in spots:
        _thermostat(img, x, y, P, rng, decoy=True)


def _screw(img, x, y, r, rng):
    r = max(r, 1)
    cv2.circle(img, (x, y), r, (150, 150, 150), -1)
    cv2.circle(img, (x, y), r, (90, 90, 90), max(1, r // 6))
    a = rng.uniform(0, np.pi)
    dx, dy = int(r * 0.8 * np.cos(a)), int(r * 0.8 * np.sin(a))
    cv2.line(img, (x - dx, y - dy), (x + dx, y + dy), (60, 60, 60), max(1, r // 4))


def _duct(img, x0, y0, x1, y1, P, horizontal=True):
    cv2.rectangle(img, (x0, y0), (x1, y1), _DUCT, -1)
    cv2.rectangle(img, (x0, y0), (x1, y1), (105, 108, 105), max(1, P(0.1)))
    step = max(P(1.4), 2)
    for x in range(x0 + step // 2, x1, step):  # the slots of the duct's comb
        cv2.rectangle(img, (x, y0), (x + max(1, step // 3), y0 + (y1 - y0) // 3), (90, 92, 90), -1)
        cv2.rectangle(img, (x, y1 - (y1 - y0) // 3), (x + max(1, step // 3), y1), (90, 92, 90), -1)


def _thermostat(img, tx, ty, P, rng, decoy: bool = False):
    """The target: a white box with a round dial centred on the keypoint. ``decoy``: a look-alike,
    the same box and dial with a grey needle at another angle and no LED."""
    cv2.rectangle(img, (P(tx - 5), P(ty - 5)), (P(tx + 5), P(ty + 5)), (242, 242, 238), -1)
    cv2.rectangle(img, (P(tx - 5), P(ty - 5)), (P(tx + 5), P(ty + 5)), (150, 150, 150), max(1, P(0.15)))
    cv2.circle(img, (P(tx), P(ty)), P(3.6), (45, 45, 50), -1)
    cv2.circle(img, (P(tx), P(ty)), P(2.8), (225, 225, 225), -1)
    for k in range(12):  # scale marks around the dial
        a = np.pi * (0.75 + 1.5 * k / 11)
        x0, y0 = tx + 3.0 * np.cos(a), ty + 3.0 * np.sin(a)
        x1, y1 = tx + 3.5 * np.cos(a), ty + 3.5 * np.sin(a)
        cv2.line(img, (P(x0), P(y0)), (P(x1), P(y1)), (240, 240, 240), max(1, P(0.12)))
    if decoy:
        a = rng.uniform(0, 2 * np.pi)
        cv2.line(img, (P(tx), P(ty)), (P(tx + 2.5 * np.cos(a)), P(ty + 2.5 * np.sin(a))), (90, 90, 95), max(1, P(0.35)))
        cv2.circle(img, (P(tx), P(ty)), P(0.6), (90, 90, 95), -1)
        return
    cv2.line(img, (P(tx), P(ty)), (P(tx + 2.0), P(ty - 1.6)), (200, 30, 30), max(1, P(0.35)))
    cv2.circle(img, (P(tx), P(ty)), P(0.6), (200, 30, 30), -1)
    cv2.circle(img, (P(tx + 3.8), P(ty + 4.0)), P(0.4), (40, 200, 60), -1)  # power LED


def _grille(img, x0, y0, x1, y1, P):
    cv2.rectangle(img, (x0, y0), (x1, y1), (70, 72, 75), -1)
    step = max(P(0.7), 2)
    for y in range(y0 + step, y1 - step // 2, step):
        cv2.line(img, (x0 + step, y), (x1 - step, y), (30, 30, 32), max(1, step // 3))


def _terminals(img, x0, y0, x1, hcm, P, rng, palette):
    x = x0
    while x < x1:
        wcm = 0.6
        color = palette[int(rng.integers(len(palette)))]
        cv2.rectangle(img, (P(x), P(y0)), (P(x + wcm), P(y0 + hcm)), color, -1)
        cv2.rectangle(img, (P(x), P(y0)), (P(x + wcm), P(y0 + hcm)), (30, 30, 30), max(1, P(0.04)))
        cv2.circle(img, (P(x + wcm / 2), P(y0 + 1.0)), max(1, P(0.18)), (160, 160, 160), -1)
        x += wcm


def _device(img, x, y, wcm, hcm, style, P, rng, text):
    body = tuple(int(np.clip(c + rng.integers(-8, 9), 0, 255)) for c in style["body"])
    cv2.rectangle(img, (P(x), P(y)), (P(x + wcm), P(y + hcm)), body, -1)
    cv2.rectangle(img, (P(x), P(y)), (P(x + wcm), P(y + hcm)), (50, 50, 50), max(1, P(0.05)))
    # Terminal screws at top and bottom, handle in the middle, label below.
    n = max(1, int(round(wcm / 1.8)))
    for k in range(n):
        cx = x + (k + 0.5) * wcm / n
        for cy in (y + 0.8, y + hcm - 0.8):
            cv2.circle(img, (P(cx), P(cy)), max(1, P(0.3)), (120, 120, 120), -1)
            cv2.line(img, (P(cx - 0.2), P(cy)), (P(cx + 0.2), P(cy)), (50, 50, 50), max(1, P(0.06)))
    hw = min(wcm * 0.5, 1.2)
    on = rng.random() < 0.7
    hy0 = y + hcm * (0.30 if on else 0.45)
    cv2.rectangle(img, (P(x + wcm / 2 - hw / 2), P(hy0)), (P(x + wcm / 2 + hw / 2), P(hy0 + hcm * 0.22)), style["handle"], -1)
    cv2.rectangle(img, (P(x + 0.15), P(y + hcm * 0.72)), (P(x + wcm - 0.15), P(y + hcm * 0.86)), (250, 250, 250), -1)
    _text(img, text, x + 0.2, y + hcm * 0.84, P, min(0.5, wcm / max(len(text), 1) * 1.6))


def _wire(img, x, y_from, y_to, P, color, rng):
    pts = []
    for t in np.linspace(0, 1, 6):
        pts.append((P(x + rng.normal(0, 0.15) * np.sin(np.pi * t)), P(y_from + (y_to - y_from) * t)))
    cv2.polylines(img, [np.array(pts, np.int32)], False, color, max(1, P(0.28)), cv2.LINE_AA)


def _label(img, x, y, text, P, scale_cm=0.8):
    n = len(text)
    cv2.rectangle(img, (P(x), P(y)), (P(x + n * scale_cm * 0.78 + 0.4), P(y + scale_cm * 1.3)), (250, 250, 245), -1)
    _text(img, text, x + 0.2, y + scale_cm * 1.05, P, scale_cm)


def _text(img, text, x, y, P, height_cm):
    # Hershey fonts are about 22 px tall at scale 1.
    scale = max(P(height_cm) / 22.0, 0.05)
    cv2.putText(img, text, (P(x), P(y)), cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), max(1, int(scale * 1.6)), cv2.LINE_AA)


def _warning(img, x, y, size, P):
    pts = np.array([(P(x + size / 2), P(y)), (P(x), P(y + size * 0.87)), (P(x + size), P(y + size * 0.87))], np.int32)
    cv2.fillPoly(img, [pts], (245, 200, 20))
    cv2.polylines(img, [pts], True, (20, 20, 20), max(1, P(0.25)))
    cv2.line(img, (P(x + size / 2), P(y + size * 0.3)), (P(x + size / 2), P(y + size * 0.62)), (20, 20, 20), max(1, P(0.35)))
    cv2.circle(img, (P(x + size / 2), P(y + size * 0.74)), max(1, P(0.2)), (20, 20, 20), -1)
