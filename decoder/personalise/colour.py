"""Colour conversions on arrays: sRGB <-> linear RGB, RGB <-> HLS (vectorised).

All values are floats in [0, 1]; hue is in [0, 1) (a full turn)."""
from __future__ import annotations

import numpy as np

__all__ = ["srgb_to_linear", "linear_to_srgb", "rgb_to_hls", "hls_to_rgb", "srgb_to_lab"]


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def rgb_to_hls(rgb: np.ndarray) -> np.ndarray:
    """``(..., 3)`` RGB -> ``(..., 3)`` (hue, lightness, saturation), as :mod:`colorsys`."""
    rgb = np.asarray(rgb, np.float64)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    mx, mn = rgb.max(-1), rgb.min(-1)
    l = (mx + mn) / 2
    d = mx - mn
    grey = d <= 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(l <= 0.5, d / (mx + mn), d / (2.0 - mx - mn))
        rc, gc, bc = (mx - r) / d, (mx - g) / d, (mx - b) / d
    h = np.where(r == mx, bc - gc, np.where(g == mx, 2.0 + rc - bc, 4.0 + gc - rc))
    h = (h / 6.0) % 1.0
    s = np.where(grey, 0.0, s)
    h = np.where(grey, 0.0, h)
    return np.stack([h, l, s], axis=-1)


def hls_to_rgb(hls: np.ndarray) -> np.ndarray:
    hls = np.asarray(hls, np.float64)
    h, l, s = hls[..., 0] % 1.0, hls[..., 1], hls[..., 2]
    m2 = np.where(l <= 0.5, l * (1.0 + s), l + s - l * s)
    m1 = 2.0 * l - m2

    def v(hue):
        hue = hue % 1.0
        return np.where(hue < 1 / 6, m1 + (m2 - m1) * hue * 6.0,
                        np.where(hue < 0.5, m2, np.where(hue < 2 / 3, m1 + (m2 - m1) * (2 / 3 - hue) * 6.0, m1)))

    out = np.stack([v(h + 1 / 3), v(h), v(h - 1 / 3)], axis=-1)
    grey = s <= 0.0
    return np.where(grey[..., None], l[..., None], out)


def srgb_to_lab(srgb: np.ndarray) -> np.ndarray:
    """sRGB in [0, 1] (..., 3) -> CIELAB (D65)."""
    lin = srgb_to_linear(srgb)
    M = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = lin @ M.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(np.maximum(xyz, 0)), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)
