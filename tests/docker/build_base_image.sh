#!/usr/bin/env bash
# Build a local base image for the Phalanx Dockerfile on a machine with no container registry.
#
# debootstraps a minimal Debian bookworm with python3 (3.11) from the Debian mirror already named in
# this machine's apt sources, and imports it as a Docker image (default tag phalanx-base:bookworm).
# Then:  docker build --build-arg BASE_IMAGE=phalanx-base:bookworm -t phalanx:test .
#
# Idempotent: does nothing when the image exists (FORCE=1 rebuilds it); the rootfs tarball is
# cached in $PHALANX_BASE_CACHE (default: <repo>/.cache/docker-base, gitignored) so a re-import
# after `docker image rm` needs no network.
# Needs root, a Docker Engine, and apt access to a Debian mirror (installs debootstrap if missing).
set -euo pipefail

IMAGE="${PHALANX_BASE_IMAGE:-phalanx-base:bookworm}"
SUITE="${PHALANX_BASE_SUITE:-bookworm}"
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CACHE="${PHALANX_BASE_CACHE:-$REPO/.cache/docker-base}"
TARBALL="$CACHE/rootfs-$SUITE.tar"
# python3-venv brings ensurepip; ca-certificates lets pip reach an HTTPS index; libgomp1 is what
# some numeric wheels expect from the system.
INCLUDE="python3,python3-venv,python3-pip,ca-certificates,libgomp1"

log() { echo "build_base_image: $*" >&2; }

if [ "${FORCE:-0}" != 1 ] && docker image inspect "$IMAGE" >/dev/null 2>&1; then
    log "$IMAGE already exists; nothing to do (FORCE=1 rebuilds it)"
    exit 0
fi

# The Debian mirror this machine's apt already uses (deb822 .sources or one-line sources.list).
find_mirror() {
    local f
    for f in /etc/apt/sources.list.d/*.sources; do
        [ -f "$f" ] || continue
        awk -v suite="$SUITE" '
            /^[[:space:]]*$/ { if (uris != "" && suites ~ ("(^| )" suite "( |$)") && types ~ /deb( |$)/) { print uris; exit } uris=""; suites=""; types=""; next }
            tolower($1) == "types:" { $1=""; types=$0 }
            tolower($1) == "uris:" { uris=$2 }
            tolower($1) == "suites:" { $1=""; suites=$0" " }
            END { if (uris != "" && suites ~ ("(^| )" suite "( |$)")) print uris }
        ' "$f" | head -n1
    done
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [ -f "$f" ] || continue
        # deb [opts] URI suite components...
        sed -E 's/\[[^]]*\]//' "$f" | awk -v suite="$SUITE" '$1 == "deb" && $3 == suite { print $2; exit }'
    done
}

if [ ! -s "$TARBALL" ]; then
    MIRROR="${PHALANX_DEBIAN_MIRROR:-$(find_mirror | grep -v -- '-security' | head -n1 || true)}"
    if [ -z "$MIRROR" ]; then
        log "no Debian $SUITE mirror found in /etc/apt/sources.list{,.d/}; set PHALANX_DEBIAN_MIRROR"
        exit 1
    fi
    if ! command -v debootstrap >/dev/null 2>&1; then
        log "installing debootstrap"
        apt-get -o DPkg::Lock::Timeout=600 update -qq
        DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=600 install -y -qq debootstrap >/dev/null
    fi
    mkdir -p "$CACHE"
    WORK="$(mktemp -d "$CACHE/work.XXXXXX")"
    trap 'umount -R "$WORK/rootfs/proc" "$WORK/rootfs/sys" 2>/dev/null || true; rm -rf "$WORK"' EXIT
    log "debootstrap $SUITE from $MIRROR into $WORK/rootfs (a few minutes)"
    debootstrap --variant=minbase --include="$INCLUDE" "$SUITE" "$WORK/rootfs" "$MIRROR" >"$WORK/debootstrap.log" 2>&1 || {
        tail -n 30 "$WORK/debootstrap.log" >&2
        log "debootstrap failed"
        exit 1
    }
    # Keep the image small: no downloaded .debs, no package lists, no docs.
    rm -rf "$WORK/rootfs/var/cache/apt/archives/"*.deb "$WORK/rootfs/var/lib/apt/lists/"* \
        "$WORK/rootfs/usr/share/doc/"* "$WORK/rootfs/usr/share/man/"* "$WORK/rootfs/var/log/"*.log
    tar --numeric-owner -C "$WORK/rootfs" -cf "$TARBALL.tmp" .
    mv "$TARBALL.tmp" "$TARBALL"
    log "cached rootfs in $TARBALL ($(du -h "$TARBALL" | cut -f1))"
fi

log "importing $TARBALL as $IMAGE"
docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["python3"]' \
    "$TARBALL" "$IMAGE" >/dev/null
docker run --rm "$IMAGE" python3 -c 'import sys, venv, ensurepip, ssl; print("base ok:", sys.version.split()[0])'
