#!/usr/bin/env bash
# The prepared GPU check (issue 15 item 3): from an unpacked release (no Rust needed),
# after bin/v2xpnp-link-libtorch, measures with the release's own `v2xpnp bench`
#
#   step/<lite|paper>/fp32   agent step + 4-agent fusion (models/benches/step.rs)
#   step/<lite|paper>/fp16   the same with the weights in half precision (cuda only;
#                            "not supported" with libtorch's reason if the network
#                            cannot run it)
#   train/<lite|paper>       samples/s of a short streamed stage-1 training burst
#   node_latency             not included (see BENCHMARKS.md)
#
# and writes one JSON results file. Each part has its own timeout and its own entry:
# a part that fails or times out is recorded with its status and the last lines of its
# log, and the parts after it still run. The default budget is under 8 minutes.
#
#   bin/gpu_check.sh --device cuda [--out results.json]
#   bin/gpu_check.sh --device cpu  [--out results.json]
#
# Environment (defaults in brackets): V2XPNP_CHECK_CONFIGS ["lite paper"],
# V2XPNP_CHECK_POINTS [220000], V2XPNP_CHECK_ITERS [20], V2XPNP_CHECK_WARMUP [3],
# V2XPNP_CHECK_TRAIN_ITERS [30], V2XPNP_CHECK_PART_TIMEOUT [step parts' seconds: 50],
# V2XPNP_CHECK_TRAIN_TIMEOUT [100], V2XPNP_CHECK_FP16 [1 on cuda, 0 on cpu]: at most
# 4 x (50 + 5) + 2 x (100 + 5) = 430 s with the defaults. The results file is rewritten
# after every part, so a check stopped from outside keeps the parts it finished.
# Exit status 0 when every part ran (fp16 "not supported" counts as ran), 1 otherwise.
set -uo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
v2xpnp="${V2XPNP_CHECK_BIN:-$here/v2xpnp}"
device=cpu
out="$PWD/gpu_check_results.json"
while (($#)); do
  case "$1" in
    --device) device="${2:?--device needs cpu, cuda or cuda:N}"; shift ;;
    --out) out="${2:?--out needs a file}"; shift ;;
    -h | --help) sed -n '2,/^set -uo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) printf 'gpu_check: unknown argument %s (--device DEV, --out FILE)\n' "$1" >&2; exit 2 ;;
  esac
  shift
done
configs="${V2XPNP_CHECK_CONFIGS:-lite paper}"
points="${V2XPNP_CHECK_POINTS:-220000}"
iters="${V2XPNP_CHECK_ITERS:-20}"
warmup="${V2XPNP_CHECK_WARMUP:-3}"
train_iters="${V2XPNP_CHECK_TRAIN_ITERS:-30}"
part_timeout="${V2XPNP_CHECK_PART_TIMEOUT:-50}"
train_timeout="${V2XPNP_CHECK_TRAIN_TIMEOUT:-100}"
fp16=0
[[ "$device" == cuda* ]] && fp16=1
fp16="${V2XPNP_CHECK_FP16:-$fp16}"

work="$(mktemp -d)"
trap 'rm -rf -- "$work"' EXIT
names=()
failed=0

# JSON string of stdin's text (quotes, backslashes, control characters escaped).
json_string() {
  printf '"'
  sed -e 's/\\/\\\\/g' -e 's/"/\\"/g' -e 's/\t/ /g' -e 's/[[:cntrl:]]//g' | awk 'NR > 1 {printf "\\n"} {printf "%s", $0}'
  printf '"'
}

# run_part NAME TIMEOUT ARGS...: one `v2xpnp bench` under its timeout; its JSON, or
# a status entry when it did not finish.
run_part() {
  local name="$1" limit="$2"
  shift 2
  local file="$work/${#names[@]}.json" log="$work/${#names[@]}.log" started rc
  names+=("$name")
  printf 'gpu_check: %-18s (timeout %s s) ... ' "$name" "$limit" >&2
  started=$SECONDS
  timeout --kill-after=5 "$limit" "$v2xpnp" bench --device "$device" --json "$file" "$@" >"$log" 2>&1
  rc=$?
  if ((rc == 0)) && [[ -s "$file" ]]; then
    if grep -q '"status": "not supported"' "$file"; then
      printf 'not supported (%s s)\n' "$((SECONDS - started))" >&2
    else
      printf 'done (%s s)\n' "$((SECONDS - started))" >&2
    fi
    write_results
    return
  fi
  failed=1
  local status="failed (exit status $rc)"
  ((rc == 124 || rc == 137)) && status="timed out after $limit s"
  printf '%s\n' "$status" >&2
  tail -n 5 "$log" >&2
  {
    printf '{"status": "%s", "log_tail": ' "$status"
    tail -n 20 "$log" | json_string
    printf '}\n'
  } >"$file"
  write_results
}

# write_results: the results file from the parts so far (node_latency last).
write_results() {
  version="$(cat "$here/../share/v2xpnp/VERSION" 2>/dev/null || "$v2xpnp" --version)"
  gpu="none"
  if command -v nvidia-smi >/dev/null 2>&1; then
    gpu="$(nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null | head -n 1)"
  fi
  tmp="$out.tmp.$$"
  {
    printf '{\n  "version": '
    printf '%s' "$version" | json_string
    printf ',\n  "device": "%s",\n  "gpu": ' "$device"
    printf '%s' "${gpu:-unknown}" | json_string
    printf ',\n  "host": '
    uname -srm | json_string
    printf ',\n  "cpu_cores": %s,\n  "started": "%s",\n  "finished": "%s",\n' "$(nproc)" "$started_at" "$(date -u +%Y-%m-%dT%H:%M:%SZ)"
    printf '  "targets_ms": {"paper_agent_step_median": 15, "fusion_4_agents_median": 15, "cloud_stamp_to_objects_p99": 50},\n'
    printf '  "parts": {\n'
    for i in "${!names[@]}"; do
      printf '    "%s": ' "${names[$i]}"
      sed 's/^/    /; 1s/^    //' "$work/$i.json"
      printf ',\n'
    done
    printf '    "node_latency": {"status": "not included", "reason": "needs the node processes, a transport and the bag player: tests/benches/node_latency.rs (cargo bench, a source checkout)"}\n'
    printf '  }\n}\n'
  } >"$tmp"
  mv -f -- "$tmp" "$out"
}

started_at="$(date -u +%Y-%m-%dT%H:%M:%SZ)"
for c in $configs; do
  run_part "step/$c/fp32" "$part_timeout" --part step --config "$c" --precision fp32 \
    --points "$points" --iterations "$iters" --warmup "$warmup"
  if ((fp16)); then
    run_part "step/$c/fp16" "$part_timeout" --part step --config "$c" --precision fp16 \
      --points "$points" --iterations "$iters" --warmup "$warmup"
  fi
done
for c in $configs; do
  run_part "train/$c" "$train_timeout" --part train --config "$c" --train-iters "$train_iters"
done

printf 'gpu_check: results in %s\n' "$out" >&2
exit "$failed"
