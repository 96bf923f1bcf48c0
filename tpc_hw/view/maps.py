"""2-D pictures for the view's panels: the skin's taxel pressure map and the five touchpads.

Plain numpy rasters (RGB uint8) sent as images to the page: no plotting library is needed for
a few hundred coloured squares, and a raster is what the browser test compares.

Taxel map: the forearm skin unrolled, horizontal = along the forearm (m, forearm x), vertical
= angle round the forearm (rad); without a layout (a device that does not know its geometry)
the taxels are drawn in id order, 12 per triangle. Colour: compensated pressure 0..255 from
dark blue (none) to yellow (full scale); grey = invalid taxel.
"""

from __future__ import annotations

import numpy as np

TAXEL_W, TAXEL_H = 360, 150
PAD_W, PAD_H = 360, 80
_BG = np.array([24, 26, 32], dtype=np.uint8)


def _colormap(v: np.ndarray) -> np.ndarray:
    """0..1 -> RGB uint8 (dark blue -> magenta -> yellow), monotone in brightness."""
    v = np.clip(v, 0.0, 1.0)[..., None]
    lo = np.array([30, 40, 110], float)
    mid = np.array([200, 50, 120], float)
    hi = np.array([255, 230, 60], float)
    rgb = np.where(v < 0.5, lo + (mid - lo) * (v / 0.5), mid + (hi - mid) * ((v - 0.5) / 0.5))
    return rgb.astype(np.uint8)


def taxel_xy(n: int, layout: np.ndarray | None) -> np.ndarray:
    """Pixel centres (n, 2) of the taxels in the map."""
    if layout is not None and layout.shape == (n, 3):
        along = layout[:, 0]
        ang = np.arctan2(layout[:, 2], layout[:, 1])
        u = (along - along.min()) / max(float(np.ptp(along)), 1e-9)
        w = (ang - ang.min()) / max(float(np.ptp(ang)), 1e-9)
    else:
        i = np.arange(n)
        cols = max(1, int(np.ceil(np.sqrt(n * TAXEL_W / TAXEL_H))))
        u = (i % cols) / max(cols - 1, 1)
        w = (i // cols) / max((n - 1) // cols, 1)
    m = 8
    return np.column_stack([m + u * (TAXEL_W - 2 * m), m + w * (TAXEL_H - 2 * m)])


def taxel_image(pressure: np.ndarray, valid: np.ndarray, layout: np.ndarray | None) -> np.ndarray:
    """The taxel map (TAXEL_H, TAXEL_W, 3) uint8 of one skin frame."""
    p = np.nan_to_num(np.asarray(pressure, dtype=float))
    ok = np.asarray(valid, dtype=bool)
    img = np.empty((TAXEL_H, TAXEL_W, 3), dtype=np.uint8)
    img[:] = _BG
    xy = taxel_xy(p.size, layout).round().astype(int)
    colors = _colormap(p / 255.0 * 4.0)  # x4: light touches are visible
    colors[~ok] = (90, 90, 90)
    r = 3
    for (x, y), c in zip(xy, colors, strict=True):
        img[max(y - r, 0) : y + r + 1, max(x - r, 0) : x + r + 1] = c
    return img


def touchpad_image(contact: np.ndarray | None, motion: np.ndarray) -> np.ndarray:
    """Five pads T0..T4 side by side: filled when in contact, a line for recent motion (px)."""
    img = np.empty((PAD_H, PAD_W, 3), dtype=np.uint8)
    img[:] = _BG
    w = PAD_W // 5
    for k in range(5):
        x0, x1 = k * w + 6, (k + 1) * w - 6
        y0, y1 = 8, PAD_H - 8
        on = contact is not None and bool(np.asarray(contact)[k])
        img[y0:y1, x0:x1] = (60, 170, 90) if on else (55, 60, 70)
        cx, cy = (x0 + x1) // 2, (y0 + y1) // 2
        du, dv = np.asarray(motion[k], dtype=float)
        n = float(np.hypot(du, dv))
        if n > 0.5:
            s = min(n, 40.0) / n * 0.8
            for t in np.linspace(0.0, 1.0, 40):
                x = int(round(cx + t * du * s))
                y = int(round(cy + t * dv * s))
                img[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2] = (250, 240, 120)
        img[cy - 2 : cy + 3, cx - 2 : cx + 3] = (230, 230, 230)
    return img
