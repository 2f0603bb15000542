#!/usr/bin/env bash
# Robustness curves (issue 14 item 7): AP@0.5 and EPA of V2XPnP and late fusion with
# the peers' messages delayed (0-500 ms), their poses noisy (0.2 m / 0.2 degrees to
# 1 m / 1 degree), lost (0-50 %) and the features compressed (8x to 128x of the raw
# f32 backbone map), `v2xpnp eval`'s options (pipeline/src/perturb.rs says exactly
# what each one does). One validation bag, VC mode, the shipped weights.
#
#   bash scripts/robustness.sh [BAG] [POINTS_DIR] [IMAGES_DIR]
#
# V2XPNP_BIN, V2XPNP_WEIGHTS and V2XPNP_CONFIG override the executable, weights and
# config (their sha256 go into every point). Defaults:
# bags/generated/val/vc_100_b32.mcap (`bash scripts/make_eval_bags.sh val 32`),
# models/results/robustness/, docs/images/. Writes one JSON per point
# (POINTS_DIR/<axis>_<value>.json: options, eval report, bytes per peer message,
# seconds), then IMAGES_DIR/robustness_<axis>.svg and POINTS_DIR/table.md. Points
# already written are kept (the sweep resumes); the first few points are each
# axis' extremes, so a cut sweep still has every curve's ends. Needs the release
# build of `v2xpnp`. On a shared machine run it under `chrt --idle 0 nice -n 19`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="${V2XPNP_BIN:-$root/target/release/v2xpnp}"
bag="${1:-$root/bags/generated/val/vc_100_b32.mcap}"
points="${2:-$root/models/results/robustness}"
images="${3:-$root/docs/images}"
# Pin the model for the whole sweep (a copy, if the files may change meanwhile).
weights="${V2XPNP_WEIGHTS:-$root/models/weights/lite.safetensors}"
config="${V2XPNP_CONFIG:-$root/models/configs/lite.yaml}"
[[ -x "$bin" ]] || { echo "robustness: $bin missing: cargo build --release -p v2xpnp-cli" >&2; exit 1; }
[[ -e "$bag" ]] || { echo "robustness: $bag missing: bash scripts/make_eval_bags.sh val 32" >&2; exit 1; }
mkdir -p "$points"
python="$root/.deps/venv/bin/python"
[[ -x "$python" ]] || python=python3

# point NAME AXIS VALUE [EVAL OPTIONS...]
point() {
  local name="$1" axis="$2" value="$3"
  shift 3
  local json="$points/$name.json"
  [[ -e "$json" ]] && return 0
  echo "robustness: $name: v2xpnp eval $*" >&2
  local start end
  start=$(date +%s%N)
  "$bin" eval --data "$bag" --mode vc --methods late,v2xpnp --quiet \
    --config "$config" --weights "$weights" \
    --json "$points/$name.eval.json" "$@" >"$points/$name.log"
  end=$(date +%s%N)
  "$python" "$root/scripts/plot_robustness.py" point "$json.tmp" "$axis" "$value" \
    "$points/$name.eval.json" "$points/$name.log" "$(((end - start) / 1000000))e-3" -- \
    --config "$config" --weights "$weights" "$@"
  mv "$json.tmp" "$json"
  rm -f "$points/$name.eval.json"
}

# The baseline (no option: every axis' zero), then each axis' far end, then the rest.
point none none 0
point delay_500 delay_ms 500 --delay-ms 500
point pose_noise_1.0 pose_noise 1.0 --pose-noise 1.0,1.0
point message_loss_0.5 message_loss 0.5 --message-loss 0.5
point compression_128 compression 128 --compression 128
point compression_16 compression 16 --compression 16
point compression_32 compression 32 --compression 32
point compression_64 compression 64 --compression 64
point delay_100 delay_ms 100 --delay-ms 100
point delay_300 delay_ms 300 --delay-ms 300
point pose_noise_0.2 pose_noise 0.2 --pose-noise 0.2,0.2
point pose_noise_0.6 pose_noise 0.6 --pose-noise 0.6,0.6
point message_loss_0.2 message_loss 0.2 --message-loss 0.2
point message_loss_0.3 message_loss 0.3 --message-loss 0.3
point delay_200 delay_ms 200 --delay-ms 200
point delay_400 delay_ms 400 --delay-ms 400
point pose_noise_0.4 pose_noise 0.4 --pose-noise 0.4,0.4
point pose_noise_0.8 pose_noise 0.8 --pose-noise 0.8,0.8
point message_loss_0.1 message_loss 0.1 --message-loss 0.1
point message_loss_0.4 message_loss 0.4 --message-loss 0.4
# Equal to the baseline's scores by construction (f32 as computed; unit-tested).
point compression_8 compression 8 --compression 8

"$python" "$root/scripts/plot_robustness.py" plot "$points" "$images" >"$points/table.md"
echo "robustness: wrote $points/table.md and $images/robustness_*.svg" >&2
