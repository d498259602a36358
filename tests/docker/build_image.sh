#!/usr/bin/env bash
# Build the Phalanx image on a machine with no container registry:
#   1. the local base image (tests/docker/build_base_image.sh, skipped when it exists),
#   2. the project's Dockerfile on it, tagged $PHALANX_IMAGE (default phalanx:test), from the work
#      tree (or from commit $PHALANX_BUILD_REF).
# Where pip's TLS is intercepted, the local CA certificates this machine trusts
# (/usr/local/share/ca-certificates/*.crt, read at run time, never committed) are passed as the
# EXTRA_CA_CERTS build argument, used by the image's pip steps only.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
BASE="${PHALANX_BASE_IMAGE:-phalanx-base:bookworm}"
IMAGE="${PHALANX_IMAGE:-phalanx:test}"

PHALANX_BASE_IMAGE="$BASE" bash "$REPO/tests/docker/build_base_image.sh"

extra_ca=""
for f in /usr/local/share/ca-certificates/*.crt; do
    [ -f "$f" ] && extra_ca+="$(cat "$f")"$'\n'
done
# PHALANX_BUILD_REF=HEAD (or any commit) builds from `git archive` of that commit instead of the
# work tree, leaving out uncommitted edits.
REF="${PHALANX_BUILD_REF:-}"
echo "build_image: docker build -t $IMAGE (BASE_IMAGE=$BASE, context ${REF:-work tree}${extra_ca:+, with local CA certificates})" >&2
build() {
    DOCKER_BUILDKIT=0 docker build --quiet \
        --build-arg BASE_IMAGE="$BASE" \
        --build-arg EXTRA_CA_CERTS="$extra_ca" \
        -t "$IMAGE" "$@" >/dev/null
}
if [ -n "$REF" ]; then
    git -C "$REPO" archive --format=tar "$REF" | build -
else
    build "$REPO"
fi
docker image inspect "$IMAGE" --format 'build_image: {{.RepoTags}} {{.Size}} bytes' >&2
