#!/usr/bin/env bash
# Run the configured episodes with docker compose and wait for the results, then clean up.
#
#   deploy/compose-run.sh [--no-build] [--keep] [-p PROJECT] [-f COMPOSE_FILE]
#
# 1. builds the image (deploy/build-image.sh, cached) unless --no-build;
# 2. makes the results folder ($SAMALM_RUNS_DIR, default ./runs) writable for the containers:
#    as a normal user the containers run with your uid (SAMALM_UID/SAMALM_GID), as root the
#    folder is given to the image's user 10001;
# 3. `up -d`, waits for the runner container (startup is ordered by healthchecks), prints its
#    output (one line per episode + totals; details in <runs>/<run>/summary.json);
# 4. `down -v --remove-orphans` unless --keep (also on Ctrl-C).
# Exit status: the runner's (0: every episode has a completed record).
# All SAMALM_* settings of docker-compose.yml apply, e.g.
#   SAMALM_LLM_SERVER=fake SAMALM_SET="sim.time_limit=10" deploy/compose-run.sh
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
BUILD=1 KEEP=0 PROJECT=${COMPOSE_PROJECT_NAME:-samalm} FILE=$ROOT/docker-compose.yml
while (($#)); do
  case $1 in
    --no-build) BUILD=0 ;;
    --keep) KEEP=1 ;;
    -p) PROJECT=${2:?-p needs a name}; shift ;;
    -f) FILE=${2:?-f needs a file}; shift ;;
    *) echo "usage: $0 [--no-build] [--keep] [-p PROJECT] [-f COMPOSE_FILE]" >&2; exit 2 ;;
  esac
  shift
done
if docker compose version >/dev/null 2>&1; then COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null; then COMPOSE=(docker-compose)
else echo "error: neither 'docker compose' nor 'docker-compose' is installed" >&2; exit 2
fi
DC=("${COMPOSE[@]}" -p "$PROJECT" -f "$FILE" --project-directory "$ROOT")

((BUILD)) && "$ROOT/deploy/build-image.sh" "${SAMALM_IMAGE:-samalm:latest}"
RUNS=${SAMALM_RUNS_DIR:-$ROOT/runs}
mkdir -p "$RUNS"
export SAMALM_RUNS_DIR=$RUNS
if [[ $(id -u) -eq 0 ]]; then
  [[ -n ${SAMALM_UID:-} ]] || chown "10001:10001" "$RUNS"
else
  export SAMALM_UID=${SAMALM_UID:-$(id -u)} SAMALM_GID=${SAMALM_GID:-$(id -g)}
fi

down() { ((KEEP)) || "${DC[@]}" down -v --remove-orphans -t 10 >/dev/null 2>&1 || true; }
trap down EXIT
"${DC[@]}" up -d --no-build
runner=$("${DC[@]}" ps -q runner)
[[ -n $runner ]] || { echo "error: no runner container" >&2; exit 1; }
code=$(docker wait "$runner")
"${DC[@]}" logs --no-color runner | sed 's/^[^|]*| //'
echo "results: $RUNS/${SAMALM_RUN:-compose}/ (runner exit $code)"
exit "$code"
