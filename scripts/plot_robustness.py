#!/usr/bin/env python3
"""Robustness curves of `v2xpnp eval` under a faulty link (issue 14 item 7), as SVG.

    scripts/plot_robustness.py point OUT.json AXIS VALUE EVAL.json LOG SECONDS -- ARGS...
    scripts/plot_robustness.py plot POINTS_DIR IMAGES_DIR > table.md

`point` writes one sweep point: the axis (`delay_ms`, `pose_noise`, `message_loss`,
`compression`, or `none` for the unperturbed baseline), its value, the eval options
it ran with, `v2xpnp eval`'s JSON (mode -> method -> metrics) and the bytes per peer
message it printed. `plot` reads every point of POINTS_DIR and draws
IMAGES_DIR/robustness_<axis>.svg (AP@0.5 and EPA of V2XPnP and late fusion against
the axis; the baseline is each axis' zero) and prints the Markdown table. No
dependencies.
"""
import hashlib
import json
import os
import re
import sys

AXES = [
    ("delay_ms", "communication delay (ms)"),
    ("pose_noise", "pose noise std (m on x and y / degrees on yaw)"),
    ("message_loss", "message loss (%)"),
    ("compression", "compression ratio (to the raw f32 backbone map)"),
]
METHODS = [("v2xpnp", "V2XPnP", "#d62728"), ("late", "Late Fusion", "#1f77b4")]
METRICS = [("ap50", "AP@0.5"), ("epa", "EPA")]
BASELINE_X = {"delay_ms": 0.0, "pose_noise": 0.0, "message_loss": 0.0}


def bytes_of(log):
    """Method -> bytes per peer per step from the eval's printed table."""
    out = {}
    for line in log.splitlines():
        m = re.match(r"\|\s*VC\s*\|\s*(\w+)\s*\|\s*([\d.]+)\s*\|\s*(\d+)\s*\|$", line.strip())
        if m:
            out[m.group(1)] = float(m.group(2))
    return out


def point(args):
    out, axis, value, eval_json, log, seconds = args[:6]
    extra = args[7:] if len(args) > 6 and args[6] == "--" else args[6:]
    with open(eval_json) as f:
        report = json.load(f)
    with open(log) as f:
        text = f.read()
    def sha256(flag):
        if flag in extra[:-1]:
            with open(extra[extra.index(flag) + 1], "rb") as f:
                return hashlib.sha256(f.read()).hexdigest()
        return None

    rec = {
        "weights_sha256": sha256("--weights"),
        "config_sha256": sha256("--config"),
        "axis": axis,
        "value": float(value),
        "eval_args": extra,
        "seconds": float(seconds),
        "report": report,
        "bytes_per_peer_message": bytes_of(text),
    }
    with open(out, "w") as f:
        json.dump(rec, f, indent=2)
        f.write("\n")


def load(points_dir):
    pts = []
    for name in sorted(os.listdir(points_dir)):
        if name.endswith(".json") and not name.endswith(".eval.json"):
            with open(os.path.join(points_dir, name)) as f:
                pts.append(json.load(f))
    return pts


def series(pts, axis):
    """Sorted [(x, point)] of an axis, the baseline as its zero where it has one."""
    rows = [(p["value"], p) for p in pts if p["axis"] == axis]
    if axis in BASELINE_X:
        rows += [(BASELINE_X[axis], p) for p in pts if p["axis"] == "none"]
    return sorted(rows, key=lambda r: r[0])


def metric(p, method, key):
    return p["report"].get("vc", {}).get(method, {}).get(key)


def xlabel(axis, x):
    if axis == "pose_noise":
        return f"{x:g}/{x:g}"
    if axis == "message_loss":
        return f"{100 * x:g}"
    if axis == "compression":
        return f"{x:g}x"
    return f"{x:g}"


def svg(axis, title, rows):
    W, H, PAD, GAP = 330, 240, 46, 20
    width = len(METRICS) * (W + GAP) + GAP
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{H + 80}" '
             f'font-family="sans-serif" font-size="11">',
             f'<rect width="100%" height="100%" fill="white"/>',
             f'<text x="{width / 2}" y="16" text-anchor="middle" font-size="13">{title}</text>']
    xs = [x for x, _ in rows]
    # Compression ratios are powers of two: an even log scale.
    pos = (lambda x: __import__("math").log2(x)) if axis == "compression" else (lambda x: x)
    lo, hi = (min(map(pos, xs)), max(map(pos, xs))) if xs else (0, 1)
    if hi == lo:
        hi = lo + 1
    for i, (key, label) in enumerate(METRICS):
        ox, oy = GAP + i * (W + GAP), 30
        top = 100.0
        px = lambda x: ox + PAD + (pos(x) - lo) / (hi - lo) * (W - PAD - 10)
        py = lambda v: oy + H - PAD - v / top * (H - PAD - 10)
        parts.append(f'<text x="{ox + W / 2}" y="{oy + 4}" text-anchor="middle">{label} (%)</text>')
        parts.append(f'<line x1="{ox + PAD}" y1="{py(0)}" x2="{ox + W - 10}" y2="{py(0)}" stroke="black"/>')
        parts.append(f'<line x1="{ox + PAD}" y1="{py(0)}" x2="{ox + PAD}" y2="{py(top)}" stroke="black"/>')
        for k in range(0, 6):
            v = top * k / 5
            parts.append(f'<line x1="{ox + PAD - 3}" y1="{py(v):.1f}" x2="{ox + W - 10}" y2="{py(v):.1f}" '
                         f'stroke="#ddd"/><text x="{ox + PAD - 5}" y="{py(v) + 4:.1f}" '
                         f'text-anchor="end">{v:g}</text>')
        for x in sorted(set(xs)):
            parts.append(f'<text x="{px(x):.1f}" y="{py(0) + 14:.1f}" text-anchor="middle">'
                         f'{xlabel(axis, x)}</text>')
        parts.append(f'<text x="{ox + W / 2}" y="{py(0) + 30:.1f}" text-anchor="middle">'
                     f'{dict(AXES)[axis]}</text>')
        for j, (m, name, color) in enumerate(METHODS):
            pts = [(px(x), py(v)) for x, p in rows if (v := metric(p, m, key)) is not None]
            if pts:
                d = " ".join(f"{a:.1f},{b:.1f}" for a, b in pts)
                dash = ' stroke-dasharray="5,3"' if m == "late" and axis == "compression" else ""
                parts.append(f'<polyline points="{d}" fill="none" stroke="{color}" stroke-width="2"{dash}/>')
                parts += [f'<circle cx="{a:.1f}" cy="{b:.1f}" r="3" fill="{color}"/>' for a, b in pts]
            ly = py(0) + 46 + 14 * j
            note = " (sends boxes: not compressed)" if m == "late" and axis == "compression" else ""
            parts.append(f'<line x1="{ox + PAD}" y1="{ly:.1f}" x2="{ox + PAD + 15}" y2="{ly:.1f}" '
                         f'stroke="{color}" stroke-width="2"/><text x="{ox + PAD + 19}" y="{ly + 4:.1f}">'
                         f'{name}{note}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def fmt(v):
    return "-" if v is None else f"{v:.1f}"


def plot(points_dir, images_dir):
    pts = load(points_dir)
    if not pts:
        sys.exit(f"{points_dir}: no points")
    os.makedirs(images_dir, exist_ok=True)
    print("| axis | value | V2XPnP AP@0.5 | Late AP@0.5 | V2XPnP EPA | Late EPA "
          "| V2XPnP bytes per peer message | eval options |")
    print("|---|---|---:|---:|---:|---:|---:|---|")
    for axis, label in AXES:
        rows = series(pts, axis)
        if not rows:
            continue
        with open(os.path.join(images_dir, f"robustness_{axis}.svg"), "w") as f:
            f.write(svg(axis, f"AP@0.5 and EPA against {label}", rows))
        for x, p in rows:
            late_ap = fmt(metric(p, "late", "ap50"))
            late_epa = fmt(metric(p, "late", "epa"))
            if axis == "compression":
                late_ap += " (n/a: boxes)"
                late_epa += " (n/a: boxes)"
            b = p["bytes_per_peer_message"].get("v2xpnp")
            args, shown = p["eval_args"], []
            i = 0
            while i < len(args):
                if args[i] in ("--weights", "--config"):
                    i += 2
                    continue
                shown.append(args[i])
                i += 1
            opts = " ".join(shown) or "(none)"
            print(f"| {axis} | {xlabel(axis, x)} | {fmt(metric(p, 'v2xpnp', 'ap50'))} | {late_ap} "
                  f"| {fmt(metric(p, 'v2xpnp', 'epa'))} | {late_epa} | "
                  f"{'-' if b is None else f'{b:.0f}'} | `{opts}` |")


def main():
    if len(sys.argv) < 2 or sys.argv[1] not in ("point", "plot"):
        sys.exit(__doc__)
    if sys.argv[1] == "point":
        if len(sys.argv) < 8:
            sys.exit(__doc__)
        point(sys.argv[2:])
    else:
        if len(sys.argv) != 4:
            sys.exit(__doc__)
        plot(sys.argv[2], sys.argv[3])


if __name__ == "__main__":
    main()
