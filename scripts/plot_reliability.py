#!/usr/bin/env python3
"""Reliability diagram of `v2xpnp eval --calibration` files as one SVG (no dependencies).

    scripts/plot_reliability.py OUT.svg LABEL=CALIBRATION.json [LABEL=MORE.json ...]

One panel per file: for every method of its first mode, the share of detections that
are true positives at IoU 0.5 against their mean score, per score bin (a calibrated
detector lies on the diagonal); the grey bars are the detections per bin (log scale).
The expected calibration error (ECE) and duplicates per 100 objects are in the legend.
"""
import json
import math
import sys

COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b"]
W, H, PAD = 360, 320, 46


def panel(x0, title, data):
    out = []
    pw, ph = W - 2 * PAD, H - 2 * PAD - 40
    X = lambda v: x0 + PAD + v * pw
    Y = lambda v: PAD + (1 - v) * ph
    out.append(f'<text x="{x0 + W / 2}" y="18" text-anchor="middle" font-size="13">{title}</text>')
    out.append(f'<rect x="{X(0)}" y="{Y(1)}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>')
    out.append(f'<line x1="{X(0)}" y1="{Y(0)}" x2="{X(1)}" y2="{Y(1)}" stroke="#aaa" stroke-dasharray="4 3"/>')
    for t in range(0, 11, 2):
        v = t / 10
        out.append(f'<text x="{X(v)}" y="{Y(0) + 14}" text-anchor="middle" font-size="10">{v:.1f}</text>')
        out.append(f'<text x="{X(0) - 5}" y="{Y(v) + 3}" text-anchor="end" font-size="10">{v:.1f}</text>')
    out.append(f'<text x="{X(0.5)}" y="{Y(0) + 28}" text-anchor="middle" font-size="11">score</text>')
    out.append(f'<text x="{x0 + 12}" y="{Y(0.5)}" font-size="11" transform="rotate(-90 {x0 + 12} {Y(0.5)})" text-anchor="middle">true positives (IoU 0.5)</text>')
    mode = sorted(data)[0]
    methods = data[mode]
    first = next(iter(methods.values()))
    peak = max([b["detections"] for b in first["bins"]] + [1])
    for b in first["bins"]:
        if b["detections"]:
            hgt = 0.25 * math.log1p(b["detections"]) / math.log1p(peak)
            out.append(f'<rect x="{X(b["lo"]) + 1}" y="{Y(hgt)}" width="{(b["hi"] - b["lo"]) * pw - 2}" height="{hgt * ph}" fill="#ddd"/>')
    for i, (name, c) in enumerate(sorted(methods.items())):
        color = COLORS[i % len(COLORS)]
        pts = [(b["score_sum"] / b["detections"], b["true_positives"] / b["detections"])
               for b in c["bins"] if b["detections"]]
        if pts:
            path = " ".join(f"{X(s):.1f},{Y(p):.1f}" for s, p in pts)
            out.append(f'<polyline points="{path}" fill="none" stroke="{color}" stroke-width="2"/>')
            for s, p in pts:
                out.append(f'<circle cx="{X(s):.1f}" cy="{Y(p):.1f}" r="2.5" fill="{color}"/>')
        ece = "-" if c["ece"] is None else f'{c["ece"]:.3f}'
        dup = 100 * c["duplicates"] / max(c["ground_truth"], 1)
        ly = H - 36 + 13 * (i % 3)
        lx = x0 + PAD + (i // 3) * 150
        out.append(f'<text x="{lx}" y="{ly}" font-size="10" fill="{color}">{name}: ECE {ece}, dup {dup:.1f}/100</text>')
    return out


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    files = []
    for arg in sys.argv[2:]:
        label, _, path = arg.rpartition("=")
        try:
            with open(path) as f:
                files.append((label or path, json.load(f)))
        except (OSError, ValueError) as e:
            sys.exit(f"plot_reliability: {path}: {e}")
    body = []
    for i, (label, data) in enumerate(files):
        body += panel(i * W, label, data)
    svg = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{W * len(files)}" height="{H}" '
           f'font-family="sans-serif"><rect width="100%" height="100%" fill="white"/>'
           + "".join(body) + "</svg>\n")
    with open(sys.argv[1], "w") as f:
        f.write(svg)


if __name__ == "__main__":
    main()
