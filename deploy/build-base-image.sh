#!/usr/bin/env bash
# Build a local Debian 12 base image for SAMALM without an image registry.
#
# Why: these machines run a Docker engine but cannot pull images, so `FROM python:3.11-slim`
# is unavailable. debootstrap fetches .deb packages from a Debian mirror (a package registry,
# reachable here) into a root filesystem, which `docker import` turns into an image.
# The result is cached: the script does nothing if the image already exists (use --force).
#
# Usage: [EXTRA_PACKAGES=a,b] deploy/build-base-image.sh [--force] [IMAGE]
#        (default IMAGE: samalm-base:bookworm)
# Needs: root (debootstrap chroots), debootstrap (installed with apt-get when missing).
set -euo pipefail

FORCE=0
if [[ "${1:-}" == "--force" ]]; then FORCE=1; shift; fi
IMAGE="${1:-${SAMALM_BASE_IMAGE:-samalm-base:bookworm}}"
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
SUITE=bookworm
# python3 (3.11 in bookworm) and venv for the app; ca-certificates for TLS to external LLM
# endpoints; libgomp1 because llama.cpp is built with OpenMP; tini reaps zombies as PID 1.
PACKAGES=python3,python3-venv,ca-certificates,libgomp1,tini
# More packages for a derived use, comma-separated: tests/deploy/test_systemd_container.py
# adds systemd,systemd-sysv,dbus for an image that boots systemd as PID 1.
if [[ -n "${EXTRA_PACKAGES:-}" ]]; then PACKAGES="$PACKAGES,$EXTRA_PACKAGES"; fi

if [[ $FORCE -eq 0 ]] && docker image inspect "$IMAGE" >/dev/null 2>&1; then
  echo "base image $IMAGE exists (cached); use --force to rebuild"
  exit 0
fi
if [[ $(id -u) -ne 0 ]]; then
  echo "error: debootstrap needs root; run as root (or sudo)" >&2
  exit 2
fi
if ! command -v debootstrap >/dev/null 2>&1; then
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q debootstrap >/dev/null
fi

start=$(date +%s)
ROOTFS=$(mktemp -d /var/tmp/samalm-rootfs.XXXXXX)
cleanup() {
  # debootstrap may leave /proc or /sys mounted inside the rootfs if it fails midway.
  for m in proc sys dev/pts dev; do
    mountpoint -q "$ROOTFS/$m" 2>/dev/null && umount -l "$ROOTFS/$m" || true
  done
  rm -rf --one-file-system "$ROOTFS"
}
trap cleanup EXIT

echo "debootstrap $SUITE ($PACKAGES) from $MIRROR into $ROOTFS ..."
debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$ROOTFS" "$MIRROR" >"$ROOTFS.log" 2>&1 || {
  tail -n 30 "$ROOTFS.log" >&2
  echo "error: debootstrap failed (full log: $ROOTFS.log)" >&2
  exit 1
}
rm -f "$ROOTFS.log"

# Slim the image: package caches, docs, man pages and locales are not needed at run time.
chroot "$ROOTFS" apt-get clean
rm -rf "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/var/cache/apt/*.bin \
       "$ROOTFS"/usr/share/doc/* "$ROOTFS"/usr/share/man/* "$ROOTFS"/usr/share/info/* \
       "$ROOTFS"/var/log/*.log "$ROOTFS"/tmp/*
find "$ROOTFS"/usr/share/locale -mindepth 1 -maxdepth 1 ! -name 'en*' -exec rm -rf {} + 2>/dev/null || true
# A plain sources.list so users can apt-get inside derived images if they have a mirror.
echo "deb $MIRROR $SUITE main" >"$ROOTFS/etc/apt/sources.list"

tar -C "$ROOTFS" --numeric-owner -c . | docker import \
  --change 'ENV LANG=C.UTF-8 PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'CMD ["/bin/bash"]' \
  --message "SAMALM base: debootstrap $SUITE minbase + $PACKAGES" \
  - "$IMAGE" >/dev/null

echo "built $IMAGE in $(( $(date +%s) - start ))s: $(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.0f MB", $1/1e6}')"
