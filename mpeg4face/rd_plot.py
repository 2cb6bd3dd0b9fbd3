"""Rate-distortion curves of the FBA encoder as a PNG (Pillow only): kbit/s against the
worst and the mean feature-point error, one curve per stream, errors on a log axis."""
from __future__ import annotations

import math

import numpy as np

__all__ = ["BUDGETS", "draw_rd_curves", "rd_curve"]

#: the budgets (% of the head's height) a curve is measured at
BUDGETS = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
            (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207), (0, 0, 0), (174, 199, 232),
            (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213))


def rd_curve(seq, budgets=BUDGETS) -> list[tuple[float, float, float, float]]:
    """``[(budget, kbit/s at the stream's rate, worst %, mean %)]`` for ``seq``."""
    from .decoder.stream.bitstream import decode_fba
    from .decoder.stream.rate import encode_rd, stream_error

    out = []
    for e in budgets:
        res = encode_rd(seq, e)
        dec, _ = decode_fba(res.data)
        err = stream_error(seq, dec)
        out.append((e, res.bits / max(seq.duration, 1e-9) / 1000, float(err.max()), float(err.mean())))
    return out


def draw_rd_curves(curves: dict[str, list[tuple[float, float, float, float]]], path: str,
                   size: tuple[int, int] = (1400, 620)) -> None:
    """Two panels (worst, mean error) of ``curves`` (name -> :func:`rd_curve`) into
    ``path`` (written atomically)."""
    from PIL import Image, ImageDraw, ImageFont

    from .decoder.atomic import atomic_output

    w, h = size
    img = Image.new("RGB", size, (255, 255, 255))
    d = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    legend_w = 330
    panel_w = (w - legend_w) // 2
    rates = [p[1] for c in curves.values() for p in c] or [1.0]
    errors = [p[k] for c in curves.values() for p in c for k in (2, 3) if p[k] > 0] or [0.01, 1.0]
    x_lo, x_hi = math.log10(min(errors) * 0.8), math.log10(max(errors) * 1.25)
    y_hi = max(rates) * 1.1
    for panel, (title, col) in enumerate((("worst feature-point error", 2), ("mean feature-point error", 3))):
        left, top = 70 + panel * panel_w, 40
        right, bottom = left + panel_w - 100, h - 60

        def to_px(err, rate, left=left, right=right, top=top, bottom=bottom):
            x = left + (math.log10(max(err, 1e-6)) - x_lo) / (x_hi - x_lo) * (right - left)
            y = bottom - rate / y_hi * (bottom - top)
            return x, y

        d.rectangle([left, top, right, bottom], outline=(0, 0, 0))
        d.text((left, 12), title + " (% of the head's height, log) vs kbit/s", fill=(0, 0, 0), font=font)
        for exp in range(math.floor(x_lo), math.ceil(x_hi) + 1):
            for m in (1, 2, 5):
                v = m * 10.0 ** exp
                if x_lo <= math.log10(v) <= x_hi:
                    x, _ = to_px(v, 0)
                    d.line([x, top, x, bottom], fill=(225, 225, 225))
                    d.text((x - 10, bottom + 6), f"{v:g}", fill=(0, 0, 0), font=font)
        step = 10 ** math.floor(math.log10(y_hi / 4)) if y_hi > 0 else 1
        step *= 2 if y_hi / step > 8 else 1
        for v in np.arange(0, y_hi, step):
            _, y = to_px(10 ** x_lo, v)
            d.line([left, y, right, y], fill=(225, 225, 225))
            d.text((left - 40, y - 6), f"{v:g}", fill=(0, 0, 0), font=font)
        _, y2 = to_px(1, 2.0)
        d.line([left, y2, right, y2], fill=(120, 120, 120), width=1)
        d.text((right - 110, y2 - 14), "2 kbit/s", fill=(80, 80, 80), font=font)
        for i, (name, pts) in enumerate(curves.items()):
            c = _COLOURS[i % len(_COLOURS)]
            xy = [to_px(p[col], p[1]) for p in pts if p[col] > 0]
            if len(xy) > 1:
                d.line(xy, fill=c, width=2)
            for x, y in xy:
                d.ellipse([x - 3, y - 3, x + 3, y + 3], fill=c)
    for i, name in enumerate(curves):
        c = _COLOURS[i % len(_COLOURS)]
        y = 50 + i * 18
        d.rectangle([w - legend_w + 10, y, w - legend_w + 24, y + 10], fill=c)
        d.text((w - legend_w + 30, y - 1), name[:48], fill=(0, 0, 0), font=font)
    d.text((w - legend_w + 10, 50 + len(curves) * 18 + 10), "budgets: " + ", ".join(f"{b:g}" for b in BUDGETS)
           + " %", fill=(0, 0, 0), font=font)
    with atomic_output(path, "wb") as fh:
        img.save(fh, format="PNG")
