"""Prints the vanilla-vs-mask markdown table from runs/bench/*/metrics.json.

python3 docs/tools/bench_table.py runs/bench
"""
import json
import sys
from pathlib import Path

root = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/bench")
print("| scene | occlusion | method | test PSNR | SSIM | LPIPS | mask IoU | precision | recall | Gaussians | wall time | s/step | peak memory |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
for scene in ["proc", "fox"]:
    for level in ["low", "medium", "high"]:
        for method in ["vanilla", "mask"]:
            f = root / f"{scene}_{level}_{method}" / "metrics.json"
            if not f.is_file():
                continue
            m = json.loads(f.read_text())
            mask = m.get("mask") or {}
            name = "procedural 160×120" if scene == "proc" else "fox 135×240"
            print(
                f"| {name} | {level} | {method} | {m['mean']['psnr']:.2f} | {m['mean']['ssim']:.4f} | "
                f"{m['mean']['lpips']:.4f} | {mask.get('iou', 0):.3f} | {mask.get('precision', 0):.3f} | "
                f"{mask.get('recall', 0):.3f} | {m['num_gaussians']} | {m['wall_time_s']:.0f} s | "
                f"{m['seconds_per_iteration']:.2f} | {m['peak_memory_bytes'] / 2**30:.2f} GiB |"
            )
