#!/usr/bin/env bash
# Build the project's image where no registry serves base images, from what Debian's
# archive and PyPI serve:
#   1. a Debian bookworm root file system with Python 3.11 (debootstrap --variant=minbase),
#   2. made into the base image drs-base:bookworm (buildah from scratch, copy, commit),
#   3. docker/Dockerfile built on it (buildah bud, chroot isolation, vfs storage), with
#      torch's CPU wheel taken from a local directory instead of its wheel index.
# Then, with --check, the image's commands are run inside it (docker/README.md).
#
#   docker/build-image.sh [--check]          as root; needs: apt-get install debootstrap buildah
#
# Environment: DEBIAN_MIRROR (http://deb.debian.org/debian), WORK_DIR (/var/tmp/drs-image),
# TORCH_WHEELS (a directory with torch-2.13.0+cpu-*.whl; default /opt/wheels), CA_BUNDLE
# (the certificates pip trusts inside the build; default this machine's, which trusts the
# proxy in front of PyPI here).
set -euo pipefail

REPO=$(cd "$(dirname "$0")/.." && pwd)
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
WORK_DIR=${WORK_DIR:-/var/tmp/drs-image}
TORCH_WHEELS=${TORCH_WHEELS:-/opt/wheels}
CA_BUNDLE=${CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}
BASE_IMAGE=drs-base:bookworm
IMAGE=drs-quadruped:0.1.0
BUILDAH=(buildah --storage-driver vfs)

for tool in debootstrap buildah; do
    command -v "$tool" >/dev/null || { echo "build-image: $tool is not installed (apt-get install $tool)" >&2; exit 2; }
done

step() { echo "build-image: $* ($(date +%T))"; }

if ! "${BUILDAH[@]}" inspect --type image "$BASE_IMAGE" >/dev/null 2>&1; then
    if [ ! -x "$WORK_DIR/rootfs/usr/bin/python3" ]; then
        step "debootstrap bookworm from $MIRROR into $WORK_DIR/rootfs"
        mkdir -p "$WORK_DIR"
        debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
            bookworm "$WORK_DIR/rootfs" "$MIRROR"
    fi
    step "base image $BASE_IMAGE from the root file system"
    container=$("${BUILDAH[@]}" from scratch)
    "${BUILDAH[@]}" copy "$container" "$WORK_DIR/rootfs" /
    "${BUILDAH[@]}" config --env PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
        --cmd /bin/bash "$container"
    "${BUILDAH[@]}" commit --rm "$container" "$BASE_IMAGE"
fi

# torch's CPU build from the local wheel (its index, download.pytorch.org, is not one of
# the registries this machine reaches); the rest of the dependencies from PyPI.
shopt -s nullglob
wheels=("$TORCH_WHEELS"/torch-2.13.0+cpu-*.whl)
[ ${#wheels[@]} -gt 0 ] || { echo "build-image: no torch-2.13.0+cpu wheel in $TORCH_WHEELS" >&2; exit 2; }
cp "${wheels[@]}" "$REPO/docker/wheels/"
trap 'rm -f "$REPO"/docker/wheels/*.whl' EXIT

step "image $IMAGE on $BASE_IMAGE"
start=$(date +%s)
"${BUILDAH[@]}" bud --isolation chroot --layers \
    --build-arg BASE="$BASE_IMAGE" --build-arg TORCH_INDEX= \
    --build-arg PIP_CERT=/run/host-ca.crt -v "$CA_BUNDLE:/run/host-ca.crt:ro" \
    -f "$REPO/docker/Dockerfile" -t "$IMAGE" "$REPO"
step "built $IMAGE in $(($(date +%s) - start)) s"

[ "${1:-}" = "--check" ] || exit 0

# The image's commands, run inside it: validate, a one-iteration run with small settings,
# an evaluation of a committed checkpoint (a few episodes) and the table of that evaluation.
out=$(mktemp -d "$WORK_DIR/check.XXXX")
chmod 777 "$out"
run_in_image() {
    "${BUILDAH[@]}" run --isolation chroot --user 1000:1000 \
        -v "$out:/runs" -v "$REPO/results:/opt/drs/results:ro" "$container" -- "$@"
}
container=$("${BUILDAH[@]}" from "$IMAGE")
trap '"${BUILDAH[@]}" rm "$container" >/dev/null; rm -f "$REPO"/docker/wheels/*.whl' EXIT
step "in the image: drs validate"
run_in_image drs validate experiments/thesis.yaml
step "in the image: drs run, one iteration"
run_in_image drs run experiments/thesis.yaml --only exp6 --storage /runs --stop-iters 1 \
    --set num_env_runners=1 --set train_batch_size=400 --set rollout_fragment_length=200 \
    --set num_envs_per_env_runner=1 --set num_epochs=1 --set minibatch_size=200
committed=$(cd "$REPO" && ls -d results/exp6/checkpoint_* | sort | tail -1)
step "in the image: drs evaluate $committed, 3 episodes per terrain"
run_in_image drs evaluate "$committed" --episodes 3 --out /runs/evaluation
step "in the image: drs table"
run_in_image drs table /runs/evaluation --paper
step "checked; the run and evaluation are in $out"
