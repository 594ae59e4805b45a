#!/usr/bin/env bash
# Create a fleet's certificates for Zenoh TLS with mutual authentication.
#
#   deploy/make-fleet-certs.sh OUT_DIR [--router-host NAME_OR_IP]... [--days N] ROBOT_ID... [--operator NAME]...
#
# Example (router on 192.168.1.10, three robots, one operator):
#   deploy/make-fleet-certs.sh /etc/platoon/certs --router-host 192.168.1.10 --router-host fleet-router \
#       leader f1 f2 --operator operator
#
# Writes into OUT_DIR:
#   ca.pem, ca.key            the fleet CA (keep ca.key OFF the robots: whoever holds it can mint robots)
#   router.pem, router.key    the router's certificate; SAN = every --router-host (default: 127.0.0.1
#                             and localhost), so robots can verify the name they connect to
#   <id>.pem, <id>.key        one client certificate per robot, CN = the robot id: the router's
#                             access_control matches robots by this CN (cert_common_names)
#   <name>.pem, <name>.key    the same for each --operator (CN = the operator's name)
# Keys are mode 600. An existing CA in OUT_DIR is reused (so robots can be added later); existing
# leaf certificates are overwritten.
#
# Why these extensions: Zenoh's TLS is rustls + webpki, which rejects a CA without
# basicConstraints CA:TRUE, a server certificate without a subjectAltName matching the address
# the client dials (CN alone is ignored), and a client certificate whose extendedKeyUsage lacks
# clientAuth. Keys are EC P-256 (small, fast handshakes on an Odroid).
set -euo pipefail

usage() { sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; }

if [[ $# -lt 1 || "$1" == "-h" || "$1" == "--help" ]]; then usage; exit 0; fi
out=$1; shift
hosts=(); robots=(); operators=(); days=825
while [[ $# -gt 0 ]]; do
  case "$1" in
    --router-host) hosts+=("$2"); shift 2 ;;
    --operator) operators+=("$2"); shift 2 ;;
    --days) days=$2; shift 2 ;;
    -*) echo "make-fleet-certs: unknown option $1" >&2; exit 2 ;;
    *) robots+=("$1"); shift ;;
  esac
done
[[ ${#hosts[@]} -gt 0 ]] || hosts=(127.0.0.1 localhost)
command -v openssl >/dev/null || { echo "make-fleet-certs: openssl not found" >&2; exit 2; }
for id in "${robots[@]}" "${operators[@]}"; do
  # the same rule as drivers/ids.py validate_id (an id is the certificate's CN)
  [[ "$id" =~ ^[A-Za-z0-9_@:][A-Za-z0-9_.@:-]{0,63}$ ]] || { echo "make-fleet-certs: bad id '$id'" >&2; exit 2; }
done

mkdir -p "$out"
umask 077
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT

if [[ ! -f "$out/ca.pem" || ! -f "$out/ca.key" ]]; then
  openssl ecparam -name prime256v1 -genkey -noout -out "$out/ca.key"
  openssl req -x509 -new -key "$out/ca.key" -sha256 -days "$days" -subj "/CN=platoon fleet CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$out/ca.pem"
fi

# leaf NAME CN EXT_FILE
leaf() {
  local name=$1 cn=$2 ext=$3
  openssl ecparam -name prime256v1 -genkey -noout -out "$out/$name.key"
  openssl req -new -key "$out/$name.key" -subj "/CN=$cn" -out "$tmp/$name.csr"
  openssl x509 -req -in "$tmp/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
    -CAserial "$tmp/ca.srl" -days "$days" -sha256 -extfile "$ext" -out "$out/$name.pem" 2>/dev/null
}

san=""
for h in "${hosts[@]}"; do
  if [[ "$h" =~ ^[0-9.]+$ || "$h" == *:* ]]; then san+="IP:$h,"; else san+="DNS:$h,"; fi
done
cat > "$tmp/router.ext" <<EXT
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=${san%,}
EXT
leaf router "${hosts[0]}" "$tmp/router.ext"

cat > "$tmp/client.ext" <<EXT
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=clientAuth
EXT
for id in "${robots[@]}" "${operators[@]}"; do
  leaf "$id" "$id" "$tmp/client.ext"
done

chmod 600 "$out"/*.key
chmod 644 "$out"/*.pem
echo "make-fleet-certs: CA, router (${hosts[*]}), clients: ${robots[*]} ${operators[*]} -> $out"
