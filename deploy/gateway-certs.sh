#!/usr/bin/env bash
# deploy/gateway-certs.sh DIR SITE=ADDR[,ADDR...] [SITE=ADDR...]
#
# What the gateways of a multi-site station (skyweave-gateway, [gateway] in the config) need
# to trust each other, made with openssl into DIR:
#   ca.pem, ca.key            a CA for the station (keep ca.key offline once the sites have theirs)
#   SITE.pem, SITE.key        each site's certificate (its ADDRs as subject alternative names:
#                             IP addresses or DNS names) and private key (PKCS#8, P-256)
#   SITE.credentials          the one line `SITE:PASSWORD` that site presents
#   users                     every site's `SITE:PASSWORD` line: whom a gateway accepts
# A site's gateway reads ca.pem, its own pem/key/credentials and users
# (tls_root_ca, tls_cert, tls_key, credentials, users). Files that exist are kept, so a second
# run for a new site adds it without changing the others (then copy the new users file to
# every site). Example:
#   deploy/gateway-certs.sh /etc/skyweave/gateway site-a=10.77.0.1 site-b=10.77.0.2
set -euo pipefail

usage() {
    echo "usage: $0 DIR SITE=ADDR[,ADDR...] [SITE=ADDR...]" >&2
    exit 2
}
(($# >= 2)) || usage
dir=$1
shift
command -v openssl >/dev/null || { echo "$0: openssl is needed" >&2; exit 2; }
mkdir -p "$dir"
umask 077

if [[ ! -f $dir/ca.pem ]]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$dir/ca.key" -out "$dir/ca.pem" -days 3650 \
        -subj "/CN=skyweave station CA" 2>/dev/null
    echo "made $dir/ca.pem"
fi

for spec in "$@"; do
    site=${spec%%=*}
    addrs=${spec#*=}
    [[ $site != "$spec" && -n $site && -n $addrs ]] || usage
    [[ $site =~ ^[a-z0-9_-]+$ ]] || { echo "$0: site name $site: a-z, 0-9, _ or -" >&2; exit 2; }
    san=""
    IFS=, read -ra list <<<"$addrs"
    for a in "${list[@]}"; do
        if [[ $a =~ ^[0-9.]+$ || $a == *:* ]]; then san+="IP:$a,"; else san+="DNS:$a,"; fi
    done
    san=${san%,}
    if [[ ! -f $dir/$site.pem ]]; then
        openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
            -keyout "$dir/$site.key" -out "$dir/$site.csr" -subj "/CN=$site" 2>/dev/null
        ext=$(mktemp)
        printf '%s\n' "subjectAltName=$san" "basicConstraints=critical,CA:FALSE" \
            "keyUsage=critical,digitalSignature,keyEncipherment" \
            "extendedKeyUsage=serverAuth,clientAuth" >"$ext"
        openssl x509 -req -in "$dir/$site.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" \
            -CAcreateserial -out "$dir/$site.pem" -days 825 -extfile "$ext" 2>/dev/null
        rm -f "$ext" "$dir/$site.csr"
        echo "made $dir/$site.pem ($san)"
    fi
    if [[ ! -f $dir/$site.credentials ]]; then
        password=$(openssl rand -hex 16)
        echo "$site:$password" >"$dir/$site.credentials"
        echo "made $dir/$site.credentials"
    fi
    line=$(head -n1 "$dir/$site.credentials")
    touch "$dir/users"
    grep -qxF "$line" "$dir/users" || echo "$line" >>"$dir/users"
done
