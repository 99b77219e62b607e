#!/usr/bin/env bash
# Build the SAMALM image (one image, every role) from the host's venv, with or without a registry.
#
#   deploy/build-image.sh [TAG]          default TAG: samalm:latest ($SAMALM_IMAGE)
#
# BASE (env SAMALM_BASE) picks the base image. Unset: python:3.11-slim-bookworm if it is
# present locally or can be pulled, else the registry-free samalm-base:bookworm built by
# deploy/build-base-image.sh (cached). Steps: base image -> deploy/build-wheels.sh -> docker
# build (context deploy/) -> remove the untagged images earlier builds left.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
TAG=${1:-${SAMALM_IMAGE:-samalm:latest}}
BASE=${SAMALM_BASE:-}
start=$(date +%s)

if [[ -z $BASE ]]; then
  if docker image inspect python:3.11-slim-bookworm >/dev/null 2>&1 || \
     timeout 60 docker pull -q python:3.11-slim-bookworm >/dev/null 2>&1; then
    BASE=python:3.11-slim-bookworm
  else
    BASE=samalm-base:bookworm
  fi
fi
if [[ $BASE == samalm-base:* ]]; then
  "$ROOT/deploy/build-base-image.sh" "$BASE"
fi
"$ROOT/deploy/build-wheels.sh"
echo "building $TAG on $BASE ..."
quiet() { "$@" 2> >(grep -v -e 'DEPRECATED' -e 'legacy builder' -e 'buildx' -e '^ *$' >&2) >/dev/null; }
# The install stage is tagged so that the next build finds its dependency layer in the cache
# (an untagged stage would be removed below with the other leftovers).
CACHE_TAG=samalm-install:cache
quiet docker build -q --target install --build-arg "BASE=$BASE" -f "$ROOT/deploy/Dockerfile" \
  -t "$CACHE_TAG" "$ROOT/deploy"
quiet docker build -q --build-arg "BASE=$BASE" -f "$ROOT/deploy/Dockerfile" -t "$TAG" "$ROOT/deploy"
# Untagged images of earlier builds (the legacy builder leaves them): ~0.5 GB each.
docker image prune -f --filter label=samalm.stage >/dev/null
echo "built $TAG on $BASE in $(( $(date +%s) - start ))s: $(docker image inspect -f '{{.Size}}' "$TAG" | awk '{printf "%.0f MB", $1/1e6}')"
