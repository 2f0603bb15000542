#!/usr/bin/env python3
"""Loss curves of `v2xpnp train` runs as one SVG (no dependencies).

    scripts/plot_metrics.py OUT.svg RUN_DIR/metrics.jsonl [MORE.jsonl ...]

One panel per loss term (total, cls, reg, pred); the runs' stages follow each other
on the x axis (iterations); curves are moving averages over 50 iterations. Stage-3
scenes trained in multi-step communication (`"multi_step": true`) get their own
curve over the same iterations.
"""
import json
import sys

COLORS = {"detect": "#1f77b4", "fuse": "#d62728", "fuse (multi-step)": "#ff7f0e",
          "fcooper": "#2ca02c"}
TERMS = ["loss", "cls", "reg", "pred"]
W, H, PAD = 420, 260, 40


def smooth(values, k=50):
    out, acc = [], []
    for v in values:
        acc.append(v)
        if len(acc) > k:
            acc.pop(0)
        out.append(sum(acc) / len(acc))
    return out


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    out_path, files = sys.argv[1], sys.argv[2:]
    segments = []  # (label, stage, [records])
    for path in files:
        try:
            lines = [json.loads(l) for l in open(path) if l.strip()]
        except (OSError, ValueError) as e:
            sys.exit(f"{path}: {e}")
        current = None
        for rec in lines:
            if current is None or current[1] != rec["stage"]:
                current = (path, rec["stage"], [])
                segments.append(current)
            current[2].append(rec)
    total = sum(len(s[2]) for s in segments)
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{2 * W}" height="{2 * H + 30}" '
           'font-family="sans-serif" font-size="11">',
           f'<rect width="{2 * W}" height="{2 * H + 30}" fill="white"/>']
    for i, term in enumerate(TERMS):
        ox, oy = (i % 2) * W, (i // 2) * H
        vals = [v for s in segments for v in smooth([r[term] for r in s[2]
                                                     if not r.get("multi_step")])]
        if not vals:
            continue
        hi = sorted(vals)[int(0.98 * (len(vals) - 1))] or 1.0
        svg.append(f'<text x="{ox + PAD}" y="{oy + 15}" font-weight="bold">{term} '
                   f'(moving average of 50)</text>')
        svg.append(f'<rect x="{ox + PAD}" y="{oy + 20}" width="{W - 2 * PAD}" '
                   f'height="{H - PAD - 20}" fill="none" stroke="#999"/>')
        for frac in (0.0, 0.5, 1.0):
            y = oy + 20 + (1 - frac) * (H - PAD - 20)
            svg.append(f'<text x="{ox + 2}" y="{y + 4:.1f}">{frac * hi:.2f}</text>')
        start = 0
        for label, stage, recs in segments:
            for multi in (False, True):
                idx = [j for j, r in enumerate(recs) if bool(r.get("multi_step")) == multi]
                if not idx:
                    continue
                ys = smooth([recs[j][term] for j in idx])
                pts, last_x = [], None
                for j, v in zip(idx, ys):
                    x = ox + PAD + (start + j) / max(total - 1, 1) * (W - 2 * PAD)
                    if last_x is not None and x - last_x < 0.5:
                        continue  # at most two points per pixel column
                    last_x = x
                    y = oy + 20 + (1 - min(v, hi) / hi) * (H - PAD - 20)
                    pts.append(f"{x:.1f},{y:.1f}")
                key = f"{stage} (multi-step)" if multi else stage
                svg.append(f'<polyline fill="none" stroke="{COLORS.get(key, "#555")}" '
                           f'stroke-width="1.2" points="{" ".join(pts)}"/>')
            start += len(recs)
        svg.append(f'<text x="{ox + PAD}" y="{oy + H - PAD + 15}">iterations 0 .. {total}</text>')
    x = 10
    for stage, color in COLORS.items():
        svg.append(f'<rect x="{x}" y="{2 * H + 10}" width="12" height="12" fill="{color}"/>'
                   f'<text x="{x + 16}" y="{2 * H + 20}">{stage}</text>')
        x += 130
    svg.append("</svg>")
    with open(out_path, "w") as f:
        f.write("\n".join(svg))
    print(f"wrote {out_path} ({total} iterations)")


if __name__ == "__main__":
    main()
