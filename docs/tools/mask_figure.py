"""Composes the docs picture of a benchmark pair of runs: training view | ground-truth mask |
predicted loss mask (red = excluded) | vanilla render | mask-only render, plus the same test
view rendered by both runs next to its ground truth.

python3 docs/tools/mask_figure.py runs/bench/proc_high_vanilla runs/bench/proc_high_mask docs/images/mask_proc_high.png
"""
import sys
from pathlib import Path
from PIL import Image

vanilla, masked, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
names = sorted(p.name for p in (masked / "train_views").glob("*.png"))[:2]
rows = []
for name in names:
    a = Image.open(vanilla / "train_views" / name)
    b = Image.open(masked / "train_views" / name)
    w, h = a.width // 4, a.height
    tile = lambda im, k: im.crop((k * w, 0, (k + 1) * w, h))
    rows.append([tile(b, 0), tile(b, 1), tile(b, 2), tile(a, 3), tile(b, 3)])
test = sorted(p.name for p in (masked / "compare").glob("*.png"))[0]
tv = Image.open(vanilla / "compare" / test)
tm = Image.open(masked / "compare" / test)
tw = tv.width // 2
rows.append([tv.crop((tw, 0, 2 * tw, tv.height)), Image.new("RGB", (tw, tv.height)),
             Image.new("RGB", (tw, tv.height)), tv.crop((0, 0, tw, tv.height)), tm.crop((0, 0, tw, tm.height))])
W, H = rows[0][0].width, rows[0][0].height
canvas = Image.new("RGB", (5 * W, len(rows) * H))
for r, row in enumerate(rows):
    for c, im in enumerate(row):
        canvas.paste(im.convert("RGB"), (c * W, r * H))
canvas.save(out)
print(f"wrote {out}")
