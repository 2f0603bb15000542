#!/usr/bin/env bash
# Sets everything up (idempotent) and runs the main job: `v2xpnp demo`, the simulated
# 2-CAV + 2-RSU scenario. Arguments are passed on (`./scripts/demo.sh --help`).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

bash scripts/setup.sh
cargo build --release -p v2xpnp-cli -p v2xpnp-nodes --bins
exec "$root/target/release/v2xpnp" demo "$@"
