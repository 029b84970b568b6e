#!/usr/bin/env bash
# Make the secrets of a two-site dexlink deployment and fill them into this folder's
# configs: a CA and certificates (openssl; router-a, router-b, and the operators alice and
# bob for the stronger login, certificate and password), a fresh random password per user, and every config of site-a/ and site-b/ with its paths and passwords, into OUT
# (default: deploy/secrets, which git ignores). Usage:
#
#   deploy/make-secrets.sh [OUT]
#
# DEXLINK_ROUTER_A_HOSTS, DEXLINK_ROUTER_B_HOSTS: extra names of each site's router in its
# certificate (comma separated DNS names or IPs, e.g. "robot-lab.example.org,10.0.0.5");
# localhost and 127.0.0.1 are always in. A test CA for trials and tests: a real deployment uses its own.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-$here/secrets}
mkdir -p "$out/certs" "$out/site-a" "$out/site-b"
out=$(cd "$out" && pwd)
umask 077
cd "$out/certs"
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 90 \
  -subj "/CN=dexlink-test-ca" -keyout ca.key -out ca.pem \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
# cert NAME [HOSTS]: a key and a certificate for NAME (its common name, which access
# control matches) signed by the CA, valid for localhost, 127.0.0.1 and HOSTS
cert() {
  local name=$1 san="DNS:localhost,IP:127.0.0.1"
  for h in $(echo "${2:-}" | tr ',' ' '); do
    if [[ $h =~ ^[0-9.]+$ ]]; then san="$san,IP:$h"; else san="$san,DNS:$h"; fi
  done
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$name" \
    -keyout "$name.key" -out "$name.csr" 2>/dev/null
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days 90 \
    -out "$name.pem" -extfile <(printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n' "$san") 2>/dev/null
  rm "$name.csr"
}
cert router-a "${DEXLINK_ROUTER_A_HOSTS:-}"
cert router-b "${DEXLINK_ROUTER_B_HOSTS:-}"
cert alice
cert bob
# one password per user: @PW:<user>@ in the templates
declare -A pw
for user in hand-01 router-b alice bob monitor-1; do
  pw[$user]=$(openssl rand -hex 16)
done
fill() {
  local src=$1 dst=$2
  local args=(-e "s|@OUT@|$out|g")
  for user in "${!pw[@]}"; do args+=(-e "s|@PW:$user@|${pw[$user]}|g"); done
  sed "${args[@]}" "$src" > "$dst"
  if grep -q '@[A-Z]*[:@]' "$dst"; then echo "unfilled placeholder in $dst" >&2; exit 1; fi
}
for f in "$here"/site-a/* "$here"/site-b/*; do
  site=$(basename "$(dirname "$f")")
  fill "$f" "$out/$site/$(basename "$f")"
done
echo "$out"
