#!/usr/bin/env bash
# The full Table I sweep: every configuration x every method, resumable, widest-first.
#
#   bench/table1_sweep.sh [OUT]            (default OUT=runs/table1)
#
# Environment (all optional):
#   CASES=0:50       test cases (seeds) per cell, START:STOP
#   CHUNK=5          run cases in chunks of this size across ALL cells before the next chunk,
#                    so an interrupted sweep still has a complete (smaller) table
#   LLM=embedded     'embedded' (bundled llama.cpp servers for the whole sweep) or URLs,
#                    separated by commas (each eval spreads its --parallel episodes over them)
#   MODEL=           model name for a URL endpoint (e.g. gpt-4o)
#   PRESETS="fov90_h5_r3 fov360_h5_r3 fov360_h10_r5"
#   VARIANTS="goal orca centralized ablation samalm samalm:faithful"
#            METHOD[:PROFILE[:CRITIC[:SHIELD]]], e.g. samalm:enhanced:hybrid, samalm:enhanced:rule:orca
#   PARALLEL=1       episodes (or batches) at once per eval
#   BATCH=1          cases per set of simulator + robot processes (`samalm eval --batch`); more
#                    saves process start-up, but a robot that crashes stays dead for the rest
#                    of its batch: keep 1 for fault experiments and final tables. An eval
#                    runs at most CHUNK new cases, so BATCH > CHUNK gains nothing
#   LLM_SERVERS=1    embedded servers; with PARALLEL=LLM_SERVERS each episode in flight has
#                    its own. On 2 cores LLM_SERVERS=2 PARALLEL=2 (1 thread each) serves more
#                    decisions per second than one 2-thread server: a 135M model's matmuls
#                    are too small to keep two threads busy (bench/llm_servers.py)
#   LLM_THREADS=     CPU threads of each embedded server (default: the cores shared between
#                    the servers, <= 4 each)
#   EXTRA=           more flags for every `samalm eval` (e.g. "--set runtime.step_deadline_s=30")
#
# Re-running the same command resumes: finished cases are skipped. The table is rewritten after
# every chunk: OUT/table1.md, OUT/table1.csv, OUT/table1.json (last line), OUT/table1.png.
set -euo pipefail

OUT=${1:-runs/table1}
CASES=${CASES:-0:50}
CHUNK=${CHUNK:-5}
LLM=${LLM:-embedded}
MODEL=${MODEL:-}
PRESETS=${PRESETS:-"fov90_h5_r3 fov360_h5_r3 fov360_h10_r5"}
VARIANTS=${VARIANTS:-"goal orca centralized ablation samalm samalm:faithful"}
PARALLEL=${PARALLEL:-1}
BATCH=${BATCH:-1}
EXTRA=${EXTRA:-}
LLM_THREADS=${LLM_THREADS:-}
HERE=$(cd "$(dirname "$0")/.." && pwd)
SAMALM=${SAMALM:-$HERE/.venv/bin/samalm}
[ -x "$SAMALM" ] || SAMALM=samalm

START=${CASES%%:*}
STOP=${CASES##*:}
mkdir -p "$OUT"
T0=$(date +%s)

LLM_SERVERS=${LLM_SERVERS:-1}
case "$LLM_SERVERS" in ''|*[!0-9]*|0) echo "LLM_SERVERS: expected a whole number >= 1, got '$LLM_SERVERS'" >&2; exit 2 ;; esac
if [ -z "$LLM_THREADS" ] && [ "$LLM_SERVERS" -gt 1 ]; then
  # the eval's own rule for sharing the cores (samalm.eval.llm_pool.embedded_layout)
  LLM_THREADS=$("$HERE/.venv/bin/python" -c 'import os, sys
from samalm.eval.llm_pool import embedded_layout
print(embedded_layout(int(sys.argv[1]), 1, os.cpu_count() or 1)[1])' "$LLM_SERVERS")
fi

SERVER_PIDS=()
cleanup() {
  for pid in "${SERVER_PIDS[@]}"; do kill "$pid" 2>/dev/null || true; done
  for pid in "${SERVER_PIDS[@]}"; do wait "$pid" 2>/dev/null || true; done
}
trap cleanup EXIT
# A signal stops the sweep (the eval in flight keeps what it finished); it must not go on.
trap 'cleanup; exit 143' INT TERM

NEEDS_LLM=0
for v in $VARIANTS; do case "${v%%:*}" in goal|orca) ;; *) NEEDS_LLM=1 ;; esac; done

LLM_URL="$LLM"
LLM_EXTRA=()
if [ "$LLM" = "embedded" ] && [ "$NEEDS_LLM" = 1 ]; then
  # Embedded servers for the whole sweep instead of one per eval.
  THREAD_ARGS=()
  [ -n "$LLM_THREADS" ] && THREAD_ARGS=(--threads "$LLM_THREADS")
  URLS=()
  for i in $(seq 1 "$LLM_SERVERS"); do
    PORT=$("$HERE/.venv/bin/python" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
    LOG="$OUT/llm-server.log"; [ "$LLM_SERVERS" -gt 1 ] && LOG="$OUT/llm-server-$i.log"
    "$SAMALM" llm serve --host 127.0.0.1 --port "$PORT" "${THREAD_ARGS[@]}" >"$LOG" 2>&1 &
    SERVER_PIDS+=($!)
    for _ in $(seq 1 240); do
      if curl -sf "http://127.0.0.1:$PORT/v1/models" >/dev/null 2>&1; then break; fi
      kill -0 "${SERVER_PIDS[-1]}" 2>/dev/null || { echo "embedded LLM server died; see $LOG" >&2; exit 1; }
      sleep 0.5
    done
    URLS+=("http://127.0.0.1:$PORT/v1")
  done
  LLM_URL=$(IFS=,; echo "${URLS[*]}")
  # llama-cpp-python's server answers HTTP 500 to json_schema: skip auto's probe per process.
  LLM_EXTRA=(--set llm.dialect=json_object)
fi

lo=$START
while [ "$lo" -lt "$STOP" ]; do
  hi=$((lo + CHUNK)); [ "$hi" -gt "$STOP" ] && hi=$STOP
  for preset in $PRESETS; do
    for v in $VARIANTS; do
      IFS=: read -r method profile critic shield <<<"$v"
      args=(eval --preset "$preset" --method "$method" --cases "$START:$hi" --out "$OUT"
            --parallel "$PARALLEL" --batch "$BATCH" --no-progress)
      case "$method" in goal|orca) ;; *) args+=(--llm "$LLM_URL" "${LLM_EXTRA[@]}") ;; esac
      [ -n "${profile:-}" ] && args+=(--profile "$profile")
      [ -n "${critic:-}" ] && args+=(--critic "$critic")
      [ -n "${shield:-}" ] && args+=(--shield "$shield")
      [ -n "$MODEL" ] && args+=(--model "$MODEL")
      echo "== $(date -u +%H:%M:%S) $preset $v cases $START:$hi" >&2
      # shellcheck disable=SC2086
      "$SAMALM" "${args[@]}" $EXTRA >/dev/null || echo "!! $preset $v exited $?" >&2
    done
  done
  "$SAMALM" table "$OUT" --markdown "$OUT/table1.md" --csv "$OUT/table1.csv" --plot \
    --json > "$OUT/table1.json"
  lo=$hi
done

cat "$OUT/table1.md"
echo "sweep wall time: $(( $(date +%s) - T0 )) s on $(nproc) cores ($(uname -m)); records in $OUT" >&2
