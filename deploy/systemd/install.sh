#!/usr/bin/env bash
# Install SAMALM's systemd units for the checkout they are in (or --prefix DIR).
#
#   deploy/systemd/install.sh [--prefix DIR] [--user NAME] [--units DIR] [--etc DIR] [--check]
#
#   --prefix DIR  the SAMALM checkout whose .venv the units run (default: this one)
#   --user NAME   who the units run as (default: the owner of the checkout, who can read it
#                 and its .venv wherever they are, a home folder included)
#   --units DIR   where the units go (default /etc/systemd/system)
#   --etc DIR     where samalm.env and router.env go (default /etc/samalm); existing ones are
#                 kept, so a re-install after `git pull` does not undo your settings
#   --check       run `systemd-analyze verify` on the installed units
#
# Then: systemctl daemon-reload; systemctl enable --now samalm-router samalm-robot@0 ...
# (deploy/README.md, "systemd").
set -euo pipefail

HERE=$(cd "$(dirname "$0")" && pwd)
PREFIX=$(cd "$HERE/../.." && pwd)
UNITS=/etc/systemd/system
ETC=/etc/samalm
RUN_AS=
CHECK=0
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix|--units|--etc|--user)
      [ $# -ge 2 ] || { echo "install.sh: $1 needs a value" >&2; exit 2; }
      case "$1" in --prefix) PREFIX=$2 ;; --units) UNITS=$2 ;; --etc) ETC=$2 ;; --user) RUN_AS=$2 ;; esac
      shift 2 ;;
    --check) CHECK=1; shift ;;
    -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "install.sh: unknown argument '$1' (--prefix DIR, --user NAME, --units DIR, --etc DIR, --check)" >&2
       exit 2 ;;
  esac
done
for dir in "$PREFIX" "$ETC"; do
  case "$dir" in
    /*) ;;
    *) echo "install.sh: '$dir' must be an absolute path (systemd runs the units from /)" >&2
       exit 2 ;;
  esac
  case "$dir" in
    *[[:space:]\|%\$]*) echo "install.sh: '$dir': a path with spaces, |, % or \$ cannot go in a unit's command line" >&2
       exit 2 ;;
  esac
done
[ -x "$PREFIX/.venv/bin/samalm" ] || {
  echo "install.sh: $PREFIX/.venv/bin/samalm not found: run 'make setup' in $PREFIX, or give --prefix" >&2
  exit 2
}
RUN_AS=${RUN_AS:-$(stat -c %U "$PREFIX")}
id -u "$RUN_AS" >/dev/null 2>&1 || { echo "install.sh: --user: no such user '$RUN_AS'" >&2; exit 2; }
mkdir -p "$UNITS" "$ETC"
for env in samalm.env router.env; do
  if [ -e "$ETC/$env" ]; then
    echo "kept $ETC/$env"
  else
    cp "$HERE/$env" "$ETC/.$env.tmp" && mv "$ETC/.$env.tmp" "$ETC/$env"
    echo "wrote $ETC/$env (edit it for this host)"
  fi
done
# The simulator's records: /var/lib/samalm is its StateDirectory; under ProtectSystem=strict
# any other folder is read-only unless a drop-in names it (re-run install.sh after changing
# SAMALM_RECORDS in samalm.env). Checked before any unit is written, so a bad one leaves none.
RECORDS=$(sed -n 's/^[[:space:]]*SAMALM_RECORDS=//p' "$ETC/samalm.env" | tail -n 1)
RECORDS=${RECORDS%\"}; RECORDS=${RECORDS#\"}
DROPIN="$UNITS/samalm-sim@.service.d"
case "$RECORDS" in
  ""|/var/lib/samalm|/var/lib/samalm/*)
    rm -f "$DROPIN/records.conf"
    rmdir "$DROPIN" 2>/dev/null || true ;;
  *[[:space:]\|%\$]*)
    echo "install.sh: SAMALM_RECORDS='$RECORDS' in $ETC/samalm.env: a path with spaces, |, % or \$ cannot go in a unit" >&2
    exit 2 ;;
  /*)
    mkdir -p "$RECORDS" "$DROPIN"
    if [ "$(id -u)" = 0 ]; then chown "$RUN_AS" "$RECORDS"; fi
    printf '[Service]\n# SAMALM_RECORDS of %s (install.sh)\nReadWritePaths=%s\n' \
      "$ETC/samalm.env" "$RECORDS" > "$DROPIN/.records.conf.tmp"
    mv "$DROPIN/.records.conf.tmp" "$DROPIN/records.conf"
    echo "installed $DROPIN/records.conf (the simulator may write $RECORDS)" ;;
  *)
    echo "install.sh: SAMALM_RECORDS='$RECORDS' in $ETC/samalm.env must be an absolute path" >&2
    exit 2 ;;
esac
for unit in "$HERE"/*.service; do
  name=$(basename "$unit")
  # written whole, then renamed: systemd never reads half a unit
  sed -e "s|@PREFIX@|$PREFIX|g" -e "s|@ETC@|$ETC|g" -e "s|@USER@|$RUN_AS|g" "$unit" \
    > "$UNITS/.$name.tmp"
  mv "$UNITS/.$name.tmp" "$UNITS/$name"
  echo "installed $UNITS/$name"
done
if [ "$CHECK" = 1 ]; then
  # Templates are verified through an instance; the output is empty when all is well.
  complaints=$(cd "$UNITS" && systemd-analyze verify samalm-router.service \
     samalm-llm.service samalm-robot@0.service samalm-sim@0.service 2>&1) || true
  if [ -n "$complaints" ]; then
    echo "$complaints" >&2
    echo "install.sh: systemd-analyze verify complained (above)" >&2
    exit 1
  fi
  echo "systemd-analyze verify: no complaints"
fi
