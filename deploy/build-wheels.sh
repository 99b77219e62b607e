#!/usr/bin/env bash
# Build every wheel the SAMALM image installs into deploy/.build/wheels (gitignored).
#
# Why: the image build has no package index (no registry on these machines, and no compiler
# in the image for llama.cpp). The host venv is the tested set of packages, so the image gets
# exactly those versions: deploy/venv_lock.py lists them from the venv's metadata, pip
# fetches/builds each one with --no-deps, and requirements.txt pins them for the image.
# llama-cpp-python comes from the per-machine wheel cache (built once with the CPU flags of
# DESIGN.md by `make setup`); it is never rebuilt here.
#
# Usage: deploy/build-wheels.sh          (from anywhere; uses <repo>/.venv)
# Env:   SAMALM_WHEEL_CACHE  (default ~/.cache/samalm/wheels), VENV (default <repo>/.venv)
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=${VENV:-$ROOT/.venv}
CACHE=${SAMALM_WHEEL_CACHE:-$HOME/.cache/samalm/wheels}
OUT=$ROOT/deploy/.build/wheels      # dependencies: change rarely (a cached image layer)
PROJ=$ROOT/deploy/.build/project    # the samalm wheel alone: rebuilt every time
PIP=("$VENV/bin/pip" --disable-pip-version-check -q)

[[ -x $VENV/bin/python ]] || { echo "error: no venv at $VENV (run make setup)" >&2; exit 2; }
start=$(date +%s)
mkdir -p "$OUT" "$PROJ"
LOCK=$(mktemp)
trap 'rm -f "$LOCK"' EXIT
"$VENV/bin/python" "$ROOT/deploy/venv_lock.py" --exclude samalm >"$LOCK"

# The project itself: always rebuilt (it is what changes), in its own folder so that the
# image's dependency layer stays cached.
rm -f "$PROJ"/samalm-*.whl "$OUT"/samalm-*.whl
"${PIP[@]}" wheel --no-deps -w "$PROJ" "$ROOT"
ls "$PROJ"/samalm-*.whl >/dev/null

# llama-cpp-python: the cached wheel only (a source build here would take minutes and might
# use CPU flags that crash, see DESIGN.md).
LLAMA=$(grep '^llama-cpp-python==' "$LOCK" | cut -d= -f3)
if ! ls "$OUT"/llama_cpp_python-"$LLAMA"-*.whl >/dev/null 2>&1; then
  src=$(ls "$CACHE"/llama_cpp_python-"$LLAMA"-*.whl 2>/dev/null | head -n1 || true)
  [[ -n $src ]] || { echo "error: no llama_cpp_python-$LLAMA wheel in $CACHE (run make setup)" >&2; exit 1; }
  cp "$src" "$OUT"/
fi

# Everything else: one pinned wheel each, skipped when already there (pip's own cache makes
# a rebuild of the folder cheap too). --only-binary keeps pip from compiling anything.
missing=()
while IFS= read -r pin; do
  name=${pin%%==*}; version=${pin##*==}
  [[ $name == llama-cpp-python ]] && continue
  norm=$(echo "$name" | tr '-' '_' | tr '[:upper:]' '[:lower:]')
  compgen -G "$OUT/${norm}-${version}-*.whl" >/dev/null || \
    compgen -G "$OUT/$(echo "$name" | tr '-' '_')-${version}-*.whl" >/dev/null || missing+=("$pin")
done <"$LOCK"
if ((${#missing[@]})); then
  "${PIP[@]}" wheel --no-deps --only-binary=:all: -w "$OUT" "${missing[@]}"
fi

# The dependency pins for the image (the project is installed from $PROJ on its own). Stale
# wheels of other versions are removed, so the folder holds exactly the pinned set.
sort "$LOCK" >"$OUT/requirements.txt.tmp"
mv "$OUT/requirements.txt.tmp" "$OUT/requirements.txt"
for whl in "$OUT"/*.whl; do
  base=$(basename "$whl"); name=${base%%-*}; rest=${base#*-}; version=${rest%%-*}
  norm=$(echo "$name" | tr '_' '-' | tr '[:upper:]' '[:lower:]')
  grep -qix "$norm==$version" "$OUT/requirements.txt" || rm -f "$whl"
done
echo "wheels in $OUT: $(ls "$OUT"/*.whl | wc -l) files, $(du -sh "$OUT" | cut -f1); project: $(basename "$PROJ"/samalm-*.whl); $(( $(date +%s) - start ))s"
