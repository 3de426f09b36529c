"""A small plotter: panels of lines and markers with axes, ticks and legends, into a PNG (Pillow only)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
          (227, 119, 194), (127, 127, 127)]


def nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    if not np.isfinite(lo) or not np.isfinite(hi) or hi <= lo:
        lo, hi = (lo - 1, lo + 1) if np.isfinite(lo) else (0.0, 1.0)
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=10 * mag)
    return np.arange(math.ceil(lo / step) * step, hi + step * 1e-9, step)


@dataclass
class Series:
    label: str
    x: np.ndarray
    y: np.ndarray
    color: tuple[int, int, int]
    markers: bool = False
    line: bool = True


class Figure:
    """A grid of panels on a white canvas."""

    def __init__(self, cols: int, rows: int, title: str, panel_px: tuple[int, int] = (520, 330)):
        self.cols, self.rows, self.pw, self.ph = cols, rows, *panel_px
        self.img = Image.new("RGB", (cols * self.pw, rows * self.ph + 34), "white")
        self.draw = ImageDraw.Draw(self.img)
        self.font = ImageFont.load_default(size=13)
        self.big = ImageFont.load_default(size=17)
        self.draw.text((12, 8), title, fill="black", font=self.big)

    def panel(self, col: int, row: int, title: str, xlabel: str, ylabel: str, series: list[Series],
              equal: bool = False) -> None:
        d, f = self.draw, self.font
        x0, y0 = col * self.pw + 68, row * self.ph + 34 + 26
        w, h = self.pw - 68 - 16, self.ph - 26 - 48
        xs = np.concatenate([s.x for s in series]) if series else np.zeros(1)
        ys = np.concatenate([s.y for s in series]) if series else np.zeros(1)
        xlo, xhi = float(np.nanmin(xs)), float(np.nanmax(xs))
        ylo, yhi = float(np.nanmin(ys)), float(np.nanmax(ys))
        if yhi - ylo <= 1e-9 * max(abs(ylo), abs(yhi)):   # one value up to rounding: a flat line, not noise
            ylo = yhi
        pad = 0.06 * (yhi - ylo) if yhi > ylo else max(abs(yhi) * 0.1, 1e-3)
        ylo, yhi = ylo - pad, yhi + pad
        if xhi <= xlo:
            xlo, xhi = xlo - 0.5, xhi + 0.5
        if equal:      # same scale on both axes (paths)
            sx, sy = (xhi - xlo) / w, (yhi - ylo) / h
            scale = max(sx, sy)
            cx, cy = (xlo + xhi) / 2, (ylo + yhi) / 2
            xlo, xhi = cx - scale * w / 2, cx + scale * w / 2
            ylo, yhi = cy - scale * h / 2, cy + scale * h / 2
        X = lambda v: x0 + (v - xlo) / (xhi - xlo) * w          # noqa: E731
        Y = lambda v: y0 + h - (v - ylo) / (yhi - ylo) * h      # noqa: E731
        d.text((x0, y0 - 22), title, fill="black", font=f)
        xt = nice_ticks(xlo, xhi)
        for tx in xt:
            if abs(tx) < 1e-9 * (abs(xt).max() + 1e-300):
                tx = 0.0
            d.line([(X(tx), y0), (X(tx), y0 + h)], fill=(232, 232, 232))
            label = f"{tx:g}"
            d.text((X(tx) - f.getlength(label) / 2, y0 + h + 4), label, fill="black", font=f)
        yt = nice_ticks(ylo, yhi)
        for ty in yt:
            if abs(ty) < 1e-9 * (abs(yt).max() + 1e-300):
                ty = 0.0
            d.line([(x0, Y(ty)), (x0 + w, Y(ty))], fill=(232, 232, 232))
            label = f"{ty:.4g}"
            d.text((x0 - 6 - f.getlength(label), Y(ty) - 7), label, fill="black", font=f)
        d.rectangle([x0, y0, x0 + w, y0 + h], outline="black")
        d.text((x0 + w / 2 - f.getlength(xlabel) / 2, y0 + h + 20), xlabel, fill="black", font=f)
        d.text((col * self.pw + 4, y0 - 22), ylabel, fill=(80, 80, 80), font=f)
        for s in series:
            pts = [(X(a), Y(b)) for a, b in zip(s.x, s.y, strict=False) if np.isfinite(a) and np.isfinite(b)]
            if s.line and len(pts) > 1:
                d.line(pts, fill=s.color, width=2)
            if s.markers:
                for px, py in pts:
                    d.ellipse([px - 3.5, py - 3.5, px + 3.5, py + 3.5], outline=s.color, fill=s.color)
        labelled = [s for s in series if s.label]
        if not labelled:
            return
        # the legend goes in the corner that hides the fewest data points
        lw = max(f.getlength(s.label) for s in labelled) + 34
        lh = 16 * len(labelled) + 6
        # a lone marker (a series drawn without a line) counts as much as a whole line's worth of points
        weighted = np.array([(X(a), Y(b), 1.0 if s.line else 1000.0) for s in series
                             for a, b in zip(s.x, s.y, strict=False) if np.isfinite(a) and np.isfinite(b)])
        corners = [(x0 + w - lw, y0), (x0, y0), (x0 + w - lw, y0 + h - lh), (x0, y0 + h - lh)]

        def hidden(c: tuple[float, float]) -> float:
            if not len(weighted):
                return 0.0
            inside = ((weighted[:, 0] >= c[0]) & (weighted[:, 0] <= c[0] + lw)
                      & (weighted[:, 1] >= c[1]) & (weighted[:, 1] <= c[1] + lh))
            return float(weighted[inside, 2].sum())

        lx, ly = min(corners, key=hidden)
        d.rectangle([lx + 2, ly + 2, lx + lw - 2, ly + lh - 2], fill="white", outline=(200, 200, 200))
        for k, s in enumerate(labelled):
            yy = ly + 5 + 16 * k
            d.rectangle([lx + 8, yy + 5, lx + 24, yy + 8], fill=s.color)
            d.text((lx + 30, yy), s.label, fill="black", font=f)

    def save(self, path: Path) -> None:
        self.img.save(path)


