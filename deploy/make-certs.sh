#!/usr/bin/env bash
# Make TEST certificates and credentials for a secure SAMALM Zenoh deployment.
#
# Writes into DIR (created, mode 0700):
#   ca.pem, ca-key.pem            a throw-away certificate authority (10 years, test use only)
#   router.pem, router-key.pem    the router's TLS certificate (CN=router, SAN: the names given)
#   <name>.pem, <name>-key.pem    one client certificate per identity (CN=<name>) for mTLS
#   credentials.txt               the router's user:password dictionary (one line per identity)
#   <name>.password               each identity's password alone (give it via an env variable)
# Identities: sim, runner, router, robot0..robot<N-1>.
#
# Usage: deploy/make-certs.sh DIR [ROBOTS] [ROUTER_NAME ...]
#   ROBOTS        number of robot identities (default 5, the largest Table I preset)
#   ROUTER_NAME   DNS names/IPs clients use to reach the router (default: localhost 127.0.0.1
#                 router); clients verify it, so list every name they connect with.
# Existing files are kept (re-running adds missing identities); delete DIR to start over.
# For production use your own CA; these keys are unencrypted on disk.
set -euo pipefail

DIR=${1:?usage: make-certs.sh DIR [ROBOTS] [ROUTER_NAME ...]}
ROBOTS=${2:-5}
shift $(( $# >= 2 ? 2 : 1 ))
NAMES=("$@")
((${#NAMES[@]})) || NAMES=(localhost 127.0.0.1 router)
[[ $ROBOTS =~ ^[0-9]+$ ]] || { echo "error: ROBOTS must be a number, got '$ROBOTS'" >&2; exit 2; }
command -v openssl >/dev/null || { echo "error: openssl not found" >&2; exit 2; }

umask 077
mkdir -p "$DIR"
cd "$DIR"

san() {  # subjectAltName value for a list of names: IPs as IP:, the rest as DNS:
  local out=() n
  for n in "$@"; do
    if [[ $n =~ ^[0-9.]+$ || $n == *:* ]]; then out+=("IP:$n"); else out+=("DNS:$n"); fi
  done
  (IFS=,; echo "${out[*]}")
}

sign() {  # sign NAME EXTENSIONS: key + CSR + certificate signed by the test CA
  local name=$1 ext=$2
  [[ -s $name.pem && -s $name-key.pem ]] && return 0
  # Zenoh (rustls) reads PKCS#8 or SEC1 EC keys; P-256 is small and fast.
  openssl ecparam -name prime256v1 -genkey -noout 2>/dev/null | openssl pkcs8 -topk8 -nocrypt -out "$name-key.pem"
  openssl req -new -key "$name-key.pem" -subj "/CN=$name" -out "$name.csr" 2>/dev/null
  printf '%s\n' "$ext" >"$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial \
    -days 825 -sha256 -extfile "$name.ext" -out "$name.pem" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
}

if [[ ! -s ca.pem ]]; then
  openssl ecparam -name prime256v1 -genkey -noout 2>/dev/null | openssl pkcs8 -topk8 -nocrypt -out ca-key.pem
  openssl req -x509 -new -key ca-key.pem -sha256 -days 3650 -subj "/CN=SAMALM test CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out ca.pem 2>/dev/null
fi

# The router is a TLS server (clients verify its name) and a TLS client (router-to-router).
sign router "basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$(san "${NAMES[@]}")"

IDS=(sim runner)
for ((i = 0; i < ROBOTS; i++)); do IDS+=("robot$i"); done
for id in "${IDS[@]}"; do
  sign "$id" "basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=clientAuth
subjectAltName=DNS:$id"
done

# user:password dictionary for the router (zenoh usrpwd). Routers authenticate each other
# with the "router" identity, so it is in the dictionary too.
touch credentials.txt
for id in router "${IDS[@]}"; do
  if [[ ! -s $id.password ]]; then
    openssl rand -hex 16 >"$id.password"
  fi
  grep -q "^$id:" credentials.txt || echo "$id:$(cat "$id.password")" >>credentials.txt
done
rm -f ca.srl
# Containers run as uid 10001 and must read these: group/other read is left to the operator
# (chown 10001 DIR, or mount read-only into the container).
echo "certificates and credentials for ${IDS[*]} router in $(pwd)"
