"""Prints the fixed-vs-auto sizing table (docs/results.md "Automatic sizing") from run folders,
and draws quality vs Gaussians and vs wall time per scene with the auto choice marked.

python3 docs/tools/sizing_table.py runs/sizing            # table
python3 docs/tools/sizing_table.py runs/sizing --plot docs/images   # + sizing_SCENE.svg
python3 docs/tools/sizing_table.py runs/sizing --points docs/tools/sizing_points.json --plot docs/images

`--points FILE`: rows of earlier runs whose folders are gone (runs/ does not outlive a session),
as recorded in docs/results.md: a JSON list of objects with the keys of a row below plus
"scene" and "date"; they are listed and drawn with the run folders' rows.

Run folders are named SCENE__PRESET (e.g. proc_clean__bench, proc_clean__auto); the preset
named "auto" is the automatic one, compared with the best fixed preset; other presets whose name
starts with "auto" (ablations of it, e.g. auto_sh1, auto_trim) are listed and drawn in orange but
not compared.
"""
import json
import sys
from pathlib import Path

root = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/sizing")
plot_dir = Path(sys.argv[sys.argv.index("--plot") + 1]) if "--plot" in sys.argv else None
rows = {}
for f in sorted(root.glob("*__*/metrics.json")):
    scene, preset = f.parent.name.split("__", 1)
    m = json.loads(f.read_text())
    s = m.get("sizing") or {}
    ply = f.parent / "scene.ply"
    rows.setdefault(scene, []).append(
        {
            "preset": preset,
            "psnr": m["mean"]["psnr"],
            "ssim": m["mean"]["ssim"],
            "lpips": m["mean"]["lpips"] or float("nan"),
            "gaussians": m["num_gaussians"],
            "sh": s.get("sh", {}).get("written", "?"),
            # Steps a rewind undid and spent again cost time too: "2000 (+200 rewound)".
            "steps": str(m["iterations"])
            + (
                f" (+{s['iterations']['rewound']} rewound)"
                if s.get("iterations", {}).get("rewound")
                else ""
            ),
            "wall": m["wall_time_s"],
            "peak": m["peak_memory_bytes"] / 2**30,
            "ply": ply.stat().st_size / 2**20 if ply.is_file() else float("nan"),
            "why": s.get("iterations", {}).get("reason", ""),
        }
    )
if "--points" in sys.argv:
    for r in json.loads(Path(sys.argv[sys.argv.index("--points") + 1]).read_text()):
        r = dict(r)
        scene = r.pop("scene")
        r["preset"] = f"{r['preset']} ({r.pop('date')})"
        r.setdefault("why", "")
        rows.setdefault(scene, []).append(r)
print("| scene | preset | PSNR | SSIM | LPIPS | Gaussians | SH | steps | wall time | peak memory | PLY |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for scene, runs in rows.items():
    for r in runs:
        print(
            f"| {scene} | {r['preset']} | {r['psnr']:.2f} | {r['ssim']:.4f} | {r['lpips']:.4f} | "
            f"{r['gaussians']} | {r['sh']} | {r['steps']} | {r['wall']:.0f} s | {r['peak']:.2f} GiB | "
            f"{r['ply']:.1f} MiB |"
        )
for scene, runs in rows.items():
    auto = [r for r in runs if r["preset"] == "auto"]
    fixed = [r for r in runs if not r["preset"].startswith("auto")]
    if auto and fixed:
        best = max(fixed, key=lambda r: r["psnr"])
        a = auto[0]
        print(
            f"\n{scene}: auto {a['psnr']:.2f} dB vs best fixed ({best['preset']}) {best['psnr']:.2f} dB "
            f"({a['psnr'] - best['psnr']:+.2f}); Gaussians {a['gaussians']} vs {best['gaussians']}, "
            f"time {a['wall']:.0f} s vs {best['wall']:.0f} s. Why it stopped: {a['why']}"
        )

if plot_dir:
    plot_dir.mkdir(parents=True, exist_ok=True)
    for scene, runs in rows.items():
        w, h, pad = 640, 260, 50
        panels = [("gaussians", "Gaussians"), ("wall", "wall time (s)")]
        psnrs = [r["psnr"] for r in runs]
        lo, hi = min(psnrs) - 0.3, max(psnrs) + 0.3
        svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="11">']
        for p, (key, label) in enumerate(panels):
            x0 = p * w / 2 + pad
            pw, ph = w / 2 - pad - 10, h - 2 * pad
            xs = [r[key] for r in runs]
            xl, xh = 0, max(xs) * 1.1
            svg.append(f'<rect x="{x0}" y="{pad}" width="{pw}" height="{ph}" fill="none" stroke="#888"/>')
            svg.append(f'<text x="{x0 + pw / 2}" y="{h - 12}" text-anchor="middle">{label}</text>')
            svg.append(f'<text x="{x0 - 38}" y="{pad - 8}">test PSNR (dB)</text>')
            for t in range(5):
                v = lo + (hi - lo) * t / 4
                y = pad + ph - ph * t / 4
                svg.append(f'<text x="{x0 - 5}" y="{y + 4}" text-anchor="end">{v:.1f}</text>')
            for t in range(5):
                v = xl + (xh - xl) * t / 4
                x = x0 + pw * t / 4
                svg.append(f'<text x="{x}" y="{pad + ph + 14}" text-anchor="middle">{v:.0f}</text>')
            for r in runs:
                x = x0 + pw * (r[key] - xl) / (xh - xl)
                y = pad + ph - ph * (r["psnr"] - lo) / (hi - lo)
                colour = (
                    "#d62728"
                    if r["preset"] == "auto"
                    else "#ff7f0e" if r["preset"].startswith("auto") else "#1f77b4"
                )
                svg.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="5" fill="{colour}"/>')
                svg.append(f'<text x="{x + 7:.1f}" y="{y - 6:.1f}" fill="{colour}">{r["preset"]}</text>')
        svg.append(f'<text x="{w / 2}" y="18" text-anchor="middle" font-size="13">{scene}: test PSNR vs size and time (red: auto, orange: its ablations, blue: fixed)</text>')
        svg.append("</svg>")
        (plot_dir / f"sizing_{scene}.svg").write_text("\n".join(svg))
