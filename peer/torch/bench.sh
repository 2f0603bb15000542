#!/usr/bin/env bash
# Side-by-side per-step bench of the tch runtime and the PyTorch peer on this CPU, with
# the same intra-op thread count (issue 15 item 4; peer/torch/README.md).
#
#   bash peer/torch/bench.sh [--threads N] [--iterations N] [--points N]
#
# Needs scripts/setup.sh --peer. Runs the tch side (models/examples/parity_dump --bench),
# then the peer (peer/torch/bench.py) on the same dumped inputs, then the tch side again
# (to bracket a change of load), and prints both JSON lines, the load average before and
# after, and the ratio peer / tch of the step time (agent step + 4-agent fusion + heads +
# decode and NMS; the map input build, which the peer takes from the dump, left out of
# both; the tch figure with it is printed too). Measure on a quiet machine.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
threads="$(nproc)" iterations=10 points=30000
while (($#)); do
  case "$1" in
    --threads) threads="$2"; shift 2 ;;
    --iterations) iterations="$2"; shift 2 ;;
    --points) points="$2"; shift 2 ;;
    *) printf 'bench.sh: unknown argument %s\n' "$1" >&2; exit 2 ;;
  esac
done
python="$root/.deps/peer-venv/bin/python"
[[ -x "$python" ]] || { echo "bench.sh: no .deps/peer-venv: run scripts/setup.sh --peer" >&2; exit 1; }
cargo build --quiet --release -p v2xpnp-models --example parity_dump
exe="$(cargo metadata --format-version 1 --no-deps | "$python" -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')/release/examples/parity_dump"
tmp="$(mktemp -d)"
trap 'rm -rf -- "$tmp"' EXIT
load_before="$(cut -d' ' -f1-3 /proc/loadavg)"
rust1="$("$exe" --out "$tmp/parity.safetensors" --threads "$threads" --points "$points" --bench "$iterations" 2>/dev/null)"
peer="$("$python" peer/torch/bench.py "$tmp/parity.safetensors" --threads "$threads" --iterations "$iterations" 2>/dev/null)"
rust2="$("$exe" --threads "$threads" --points "$points" --bench "$iterations" 2>/dev/null)"
load_after="$(cut -d' ' -f1-3 /proc/loadavg)"
echo "tch:  $rust1"
echo "peer: $peer"
echo "tch:  $rust2"
echo "load average before: $load_before, after: $load_after ($(nproc) CPUs)"
"$python" - "$rust1" "$peer" "$rust2" <<'PY'
import json, sys
r1, p, r2 = (json.loads(a) for a in sys.argv[1:])
def step(r):  # the same work as the peer's step_ms: without the map input build
    return r["agent_step_ms"] + r["fusion_heads_ms"] + r["decode_nms_ms"]
best, other = sorted((r1, r2), key=step)
rust, slow = step(best), step(other)
print(f"tch step {rust:.1f} ms (the faster tch run; the other {slow:.1f}; with the map input "
      f"build {best['step_ms']:.1f} ms), peer step {p['step_ms']:.1f} ms")
for k in ("agent_step_ms", "fusion_heads_ms", "decode_nms_ms"):
    print(f"  {k}: tch {best[k]:.1f}, peer {p[k]:.1f}, ratio {p[k] / best[k]:.2f}")
print(f"ratio peer / tch per step: {p['step_ms'] / rust:.2f} (goal >= 2; {p['step_ms'] / slow:.2f} "
      f"against the slower tch run)")
PY
