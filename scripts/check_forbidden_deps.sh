#!/usr/bin/env bash
# Fails when a low-layer crate depends, directly or through other crates, on what it
# must not know (STYLE.md, after rerun's check_forbidden_dependencies.py): the
# protocol crate v2xpnp-msgs on any model, transport or file-format crate; the
# shared vocabulary (v2xpnp-vocab) and the ROS 2 tooling (v2xpnp-ros: parameters,
# names, QoS, topics, launch files) on tch, any transport, the bag format or any
# other v2xpnp crate but the messages (so their tests build without libtorch); the
# bag crate (v2xpnp-rosbag) on tch and the transports; the scenario-bag crate
# (v2xpnp-data: samples, the simulator writer, the OpenCOOD converter) on tch, the
# transports, the model or the command line (clap only behind its optional `clap`
# feature, for the converter's option enums); the metrics (v2xpnp-eval)
# and the simulator (v2xpnp-sim) on tch or any transport; the model (v2xpnp-models)
# on the bag format or a transport; the trainer and evaluator (v2xpnp-pipeline) on
# a transport or the nodes; the nodes on the command line or the trainer; the
# pictures (v2xpnp-render) on tch, a transport, the bag format or the model.
#
#   bash scripts/check_forbidden_deps.sh
#
# Normal dependencies only, for every target platform and with all features on.
# Works offline once the dependencies are fetched, and fetches them otherwise.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
TRANSPORTS=(ros2-client rustdds iceoryx2 tokio)

# check CRATE FORBIDDEN...
check() {
  local crate="$1"
  shift
  local tree_args=(tree --manifest-path "$ROOT/Cargo.toml" -p "$crate" -e normal --target all
    --all-features --prefix none --format '{p}')
  local tree
  if ! tree="$(cargo "${tree_args[@]}" --offline 2>/dev/null)"; then
    tree="$(cargo "${tree_args[@]}")" || {
      echo "check_forbidden_deps: cargo tree failed for $crate" >&2
      exit 2
    }
  fi
  # Lines are `name vX.Y.Z [(path)] [(*)]`; keep the names.
  local deps
  deps="$(awk '{print $1}' <<<"$tree" | sort -u)"
  local found=() name
  for name in "$@"; do
    if grep -qxF -- "$name" <<<"$deps"; then
      found+=("$name")
    fi
  done
  if ((${#found[@]} > 0)); then
    echo "check_forbidden_deps: $crate must not depend on: ${found[*]}" >&2
    for name in "${found[@]}"; do
      echo "--- how $crate reaches $name:" >&2
      cargo tree --manifest-path "$ROOT/Cargo.toml" -p "$crate" -e normal --target all \
        --all-features --offline -i "$name" >&2 2>/dev/null || true
    done
    return 1
  fi
  echo "check_forbidden_deps: $crate is free of $* ($(wc -l <<<"$deps") crates checked)"
}

status=0
check v2xpnp-msgs tch torch-sys mcap "${TRANSPORTS[@]}" || status=1
check v2xpnp-vocab tch torch-sys mcap v2xpnp-ros v2xpnp-rosbag v2xpnp-sim v2xpnp-models \
  "${TRANSPORTS[@]}" || status=1
check v2xpnp-ros tch torch-sys mcap v2xpnp-vocab v2xpnp-rosbag v2xpnp-sim v2xpnp-models \
  "${TRANSPORTS[@]}" || status=1
check v2xpnp-rosbag tch torch-sys v2xpnp-models "${TRANSPORTS[@]}" || status=1
check v2xpnp-data tch torch-sys v2xpnp-models v2xpnp-cli "${TRANSPORTS[@]}" || status=1
check v2xpnp-models v2xpnp-rosbag v2xpnp-nodes mcap "${TRANSPORTS[@]}" || status=1
check v2xpnp-pipeline v2xpnp-nodes v2xpnp-cli "${TRANSPORTS[@]}" || status=1
check v2xpnp-nodes v2xpnp-cli v2xpnp-pipeline || status=1
check v2xpnp-render tch torch-sys mcap v2xpnp-rosbag v2xpnp-models "${TRANSPORTS[@]}" || status=1
check v2xpnp-eval tch torch-sys "${TRANSPORTS[@]}" || status=1
check v2xpnp-sim tch torch-sys "${TRANSPORTS[@]}" || status=1
exit "$status"
