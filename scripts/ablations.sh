#!/usr/bin/env bash
# The paper's ablations as rows (issue 11 item 8), at equal training budget: the shipped
# weights fine-tuned ITERS fusion iterations on the same SCENES streamed scenes (seed 18)
# with one component removed, against a control fine-tuned the same way with every
# component; then each variant's V2XPnP on validation seeds 100 + 101 at 32 beams.
#
#   full        every component (the control)
#   notemporal  history_frames 1: no temporal attention over the agent's own frames
#   nomap       map.enabled false: no map attention
#   v2xvit      single frame and no map: heterogeneous multi-agent attention and
#               multi-scale windows only (V2X-ViT style)
#
# Without multi-agent attention is the F-Cooper row (max fusion, same encoder).
# One-step communication only for all (the multi-step link needs the history).
#
# Usage: scripts/ablations.sh [OUT_DIR] (env: ITERS=600 SCENES=12 THREADS=2, V2XPNP=binary)
# Needs bags/generated/val/vc_{100,101}_b32.mcap (scripts/make_eval_bags.sh val).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-out/ablations}
ITERS=${ITERS:-600}; SCENES=${SCENES:-12}; THREADS=${THREADS:-2}
V2XPNP=${V2XPNP:-target/release/v2xpnp}
mkdir -p "$OUT"
base=models/configs/lite.yaml
cp $base "$OUT/full.yaml"
sed 's/^  history_frames: 5$/  history_frames: 1/' $base > "$OUT/notemporal.yaml"
sed '/^map:$/,/^[a-z]/ s/^  enabled: true$/  enabled: false/' $base > "$OUT/nomap.yaml"
sed '/^map:$/,/^[a-z]/ s/^  enabled: true$/  enabled: false/; s/^  history_frames: 5$/  history_frames: 1/' $base > "$OUT/v2xvit.yaml"
for v in notemporal nomap v2xvit; do
  if cmp -s $base "$OUT/$v.yaml"; then echo "$OUT/$v.yaml: the edit did not apply" >&2; exit 1; fi
done
B="bags/generated/val/vc_100_b32.mcap bags/generated/val/vc_101_b32.mcap"
# The map-free variants start from the shipped weights without the map branch's tensors
# (training's --init accepts tensors the file lacks, not tensors the model lacks).
python3 scripts/merge_weights.py --drop "$OUT/lite_nomap.safetensors" models/weights/lite.safetensors ego.map.
for v in full notemporal nomap v2xvit; do
  init=models/weights/lite.safetensors
  case $v in nomap|v2xvit) init="$OUT/lite_nomap.safetensors" ;; esac
  if [ ! -f "$OUT/$v/lite.safetensors" ]; then
    "$V2XPNP" train --stream-scenes "$SCENES" --config "$OUT/$v.yaml" \
      --init "$init" --seed 18 --detect-iters 0 --fuse-iters "$ITERS" \
      --fuse-lr 3e-4 --peer-dropout 0.1 --multi-step-fraction 0 --recalibrate-bn 100 \
      --fcooper-iters 0 --checkpoint-every 250 --threads "$THREADS" --fuse-pred-scale 0.1 \
      --fuse-pred-ramp 0 --out-dir "$OUT/$v" --resume
  fi
  "$V2XPNP" eval --data $B --mode vc --methods v2xpnp --config "$OUT/$v.yaml" \
    --weights "$OUT/$v/lite.safetensors" --json "$OUT/${v}_b32.json" --quiet > "$OUT/${v}_b32.txt"
  grep "V2XPnP" "$OUT/${v}_b32.txt" | sed "s/^/$v: /"
done
