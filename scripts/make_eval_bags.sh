#!/usr/bin/env bash
# Simulates the evaluation bags of models/RESULTS.md (the protocol in
# pipeline/src/protocol.rs): vc scenes of the validation seeds (every choice is made
# on them) or of the test seeds (evaluated once per shipped model), at every LiDAR
# density of the per-density table. Deterministic: the same bytes on every machine.
#
#   bash scripts/make_eval_bags.sh val          # seeds 100, 101 -> bags/generated/val
#   bash scripts/make_eval_bags.sh test 32 128  # seeds 9000, 9001, those densities only
#
# Durations: 20 s at 16 and 32 beams; at 64 and 128 beams 10 s for validation (a
# 128-beam bag holds about 200 MB per second) and 20 s for test. Existing bags are
# kept. Needs the release build of `v2xpnp` (cargo build --release -p v2xpnp-cli).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="$root/target/release/v2xpnp"
split="${1:-}"
shift || true
densities=("$@")
((${#densities[@]})) || densities=(16 32 64 128)
case "$split" in
  val) seeds=(100 101); dense_secs=10 ;;
  test) seeds=(9000 9001); dense_secs=20 ;;
  *) echo "usage: $0 val|test" >&2; exit 2 ;;
esac
[[ -x "$bin" ]] || { echo "make_eval_bags: $bin missing: cargo build --release -p v2xpnp-cli" >&2; exit 1; }
out="$root/bags/generated/$split"
mkdir -p "$out"
for s in "${seeds[@]}"; do
  for d in "${densities[@]}"; do
    f="$out/vc_${s}_b$d.mcap"
    [[ -e "$f" ]] && continue
    case "$d" in
      16) args=(--beams 16 --azimuth-resolution-deg 1.2 --duration-secs 20) ;;
      32) args=(--beams 32 --duration-secs 20) ;;
      64|128) args=(--beams "$d" --duration-secs "$dense_secs") ;;
      *) echo "make_eval_bags: density $d: expected 16, 32, 64 or 128" >&2; exit 2 ;;
    esac
    "$bin" simulate --preset vc --seed "$s" "${args[@]}" --out "$f.tmp"
    mv "$f.tmp" "$f"
  done
done
