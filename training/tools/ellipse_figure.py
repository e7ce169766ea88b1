"""Draws predicted (red) and true (green) 1-σ ellipses over a few images of a data-set split.

    .venv/bin/python training/tools/ellipse_figure.py --data data/sim6k --split test \
        --truth data/sim6k/labels/test.json --pred runs/pred_test.json --out docs/figures/test_ellipses.png

Both JSON files are in the `gaussloc labels` format (`filename`, `ellipse`). Images are picked
deterministically (every k-th frame with both ellipses), tiled 4 × 2.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from PIL import Image, ImageDraw


def ellipse_points(e: dict, n: int = 180) -> list[tuple[float, float]]:
    (cx, cy), a, b, t = e["center"], e["semi_major"], e["semi_minor"], e["angle"]
    c, s = math.cos(t), math.sin(t)
    pts = []
    for k in range(n + 1):
        u = 2 * math.pi * k / n
        x, y = a * math.cos(u), b * math.sin(u)
        # Pixel centres are at integer coordinates; PIL draws with the same convention.
        pts.append((cx + c * x - s * y, cy + s * x + c * y))
    return pts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--truth", required=True)
    ap.add_argument("--pred", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--count", type=int, default=8)
    ap.add_argument("--columns", type=int, default=4)
    args = ap.parse_args()
    truth = {r["filename"]: r["ellipse"] for r in json.loads(Path(args.truth).read_text())}
    pred = {r["filename"]: r["ellipse"] for r in json.loads(Path(args.pred).read_text())}
    names = sorted(set(truth) & set(pred))
    if not names:
        raise SystemExit("no image has both a true and a predicted ellipse")
    step = max(1, len(names) // args.count)
    chosen = names[::step][: args.count]
    tiles = []
    for name in chosen:
        im = Image.open(Path(args.data) / "images" / name).convert("RGB")
        d = ImageDraw.Draw(im)
        d.line(ellipse_points(truth[name]), fill=(0, 255, 0), width=1)
        d.line(ellipse_points(pred[name]), fill=(255, 40, 40), width=1)
        tiles.append(im)
    w, h = tiles[0].size
    cols = min(args.columns, len(tiles))
    rows = math.ceil(len(tiles) / cols)
    sheet = Image.new("RGB", (cols * w, rows * h))
    for i, t in enumerate(tiles):
        sheet.paste(t, ((i % cols) * w, (i // cols) * h))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    sheet.save(args.out)
    print(f"{len(tiles)} images -> {args.out}")


if __name__ == "__main__":
    main()
