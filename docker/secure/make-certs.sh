#!/bin/sh
# Make what docker/secure/compose.yaml mounts: a demo CA, the router's TLS certificate and a
# random password for each user. Needs only the openssl command. See docker/README.md.
#   sh docker/secure/make-certs.sh [OUT_DIR]        # default: docker/secure/certs
#
#   OUT_DIR/ca/ca.pem, ca-key.pem          the CA (never mounted: keep ca-key.pem private)
#   OUT_DIR/zenohd/zenohd.pem, zenohd-key.pem, users.txt
#                                          the router's certificate, key and user dictionary
#   OUT_DIR/{svc-a,svc-b,cam0,ctl0}/ca.pem, password
#                                          what each user needs: the CA and its password
set -eu
out=${1:-"$(dirname "$0")/certs"}
days=${DAYS:-365}
if [ -e "$out/ca/ca.pem" ]; then
    echo "make-certs: $out/ca/ca.pem exists; remove $out to start over" >&2
    exit 1
fi
umask 077
mkdir -p "$out/ca" "$out/zenohd"

# The CA: a self-signed certificate that may sign others.
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days "$days" \
    -subj "/CN=quadgrasp demo CA" -keyout "$out/ca/ca-key.pem" -out "$out/ca/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign"

# The router: a key, a request, and the CA's signature, for the names clients connect to
# (tls/zenohd:7447 inside the compose network, tls/localhost:7447 from the host).
openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=zenohd" \
    -keyout "$out/zenohd/zenohd-key.pem" -out "$out/zenohd/zenohd.csr"
printf '%s\n' "basicConstraints=critical,CA:FALSE" "keyUsage=critical,digitalSignature" \
    "extendedKeyUsage=serverAuth" "subjectAltName=DNS:zenohd,DNS:localhost,IP:127.0.0.1" \
    > "$out/zenohd/zenohd.ext"
openssl x509 -req -in "$out/zenohd/zenohd.csr" -CA "$out/ca/ca.pem" \
    -CAkey "$out/ca/ca-key.pem" -CAcreateserial -days "$days" \
    -extfile "$out/zenohd/zenohd.ext" -out "$out/zenohd/zenohd.pem"
rm "$out/zenohd/zenohd.csr" "$out/zenohd/zenohd.ext"

# The users: a random password each, and the router's dictionary of them all.
: > "$out/zenohd/users.txt"
for user in svc-a svc-b cam0 ctl0; do
    mkdir -p "$out/$user"
    password=$(openssl rand -hex 16)
    printf '%s\n' "$password" > "$out/$user/password"
    printf '%s:%s\n' "$user" "$password" >> "$out/zenohd/users.txt"
    cp "$out/ca/ca.pem" "$out/$user/ca.pem"
done

# The containers do not run as the files' owner (grasp-service is uid 10001): what they mount
# must be readable by others. ca/ and ctl0/ (for a client on the host) stay private.
chmod -R a+rX "$out/zenohd" "$out/svc-a" "$out/svc-b" "$out/cam0"
chmod a+x "$out"
echo "make-certs: wrote $out"
