#!/usr/bin/env bash
# Build the Dockerfile's image with podman and run the project inside it: a generator shard
# (its index from JOB_COMPLETION_INDEX), --sensor startracker, starnav solve, one training
# epoch of starnav-train and starnav eval.  Prints a PASS/FAIL line per step, the image size
# and the wall time; exits non-zero when a step failed.  docs/guides/container.md explains it.
#
#   sudo scripts/check_container.sh                 # default image (pip's torch, with CUDA)
#   sudo VARIANT=cpu scripts/check_container.sh     # CPU-only torch
#
# Needs root, podman (buildah inside) and, for the local base, debootstrap:
#   apt-get install -y podman buildah debootstrap runc
# Environment:
#   BASE      base image; default: a Debian bookworm made here with debootstrap (python3,
#             python3-pip, python3-venv), imported as localhost/bookworm-python.  Set
#             BASE=python:3.11-slim-bookworm where an image registry is reachable.
#   WORK      scratch folder (rootfs, data); default /var/tmp/starnav-container
#   VARIANT   default | cpu.  cpu: torch and torchvision from TORCH_INDEX_URL (default
#             https://download.pytorch.org/whl/cpu); or, offline, TORCH_INDEX_URL= TORCH=torch==X+cpu
#             with PIP_FIND_LINKS, a folder of wheels (bind-mounted into the build)
#   CA_BUNDLE CA certificates pip trusts in the build (default: the host's PIP_CERT or pip's global.cert)
#   TORCH     pip constraints for the build, space-separated (default: none, i.e. pip's newest torch)
#   BUILD_IMAGE=0  reuse an existing image of the variant instead of building it
#   KEEP=1    keep the image afterwards (default: removed, with its build cache)
#   RUNNER    podman | chroot; default: podman run if it can start a container, else a chroot
#             into the container's mounted filesystem (podman mount)
set -uo pipefail

REPO=$(cd "$(dirname "$0")/.." && pwd)
WORK=${WORK:-/var/tmp/starnav-container}
VARIANT=${VARIANT:-default}
IMAGE=localhost/starnav-check:${VARIANT}
BASE_IMAGE=localhost/bookworm-python
START=$(date +%s)
declare -a RESULTS=()
declare -a RUN=()
RUNNER=${RUNNER:-}
FAILED=0

log() { printf '[check_container %s] %s\n' "$(date -u +%H:%M:%S)" "$*"; }
record() {  # record NAME RC
    if [ "$2" -eq 0 ]; then RESULTS+=("PASS  $1"); else RESULTS+=("FAIL  $1 (exit $2)"); FAILED=1; fi
}
summary() {
    local size="" elapsed=$(( $(date +%s) - START ))
    size=$(podman image inspect --format '{{.Size}}' "$IMAGE" 2>/dev/null || true)
    echo "==== scripts/check_container.sh summary ($(date -u +%Y-%m-%dT%H:%MZ), $(uname -m), $(nproc) cores, variant $VARIANT)"
    echo "base:  $BASE; runner: $RUNNER ${RUN[*]}"
    for r in "${RESULTS[@]}"; do echo "$r"; done
    [ -n "$size" ] && echo "image: $IMAGE $(awk -v b="$size" 'BEGIN { printf "%.2f GB (%.0f bytes)", b / 1e9, b }')"
    echo "wall:  $((elapsed / 60)) min $((elapsed % 60)) s"
    if [ "$FAILED" -eq 0 ]; then echo "RESULT: PASS"; else echo "RESULT: FAIL"; fi
}

for tool in podman; do
    command -v "$tool" >/dev/null || { echo "check_container.sh: $tool is not installed (apt-get install -y podman buildah debootstrap runc)" >&2; exit 2; }
done
mkdir -p "$WORK"

# ---------------------------------------------------------------- 1. the base image
if [ -z "${BASE:-}" ]; then
    BASE=$BASE_IMAGE
    if ! podman image exists "$BASE_IMAGE"; then
        command -v debootstrap >/dev/null || { echo "check_container.sh: debootstrap is not installed" >&2; exit 2; }
        log "debootstrap bookworm into $WORK/rootfs"
        rm -rf "$WORK/rootfs"
        debootstrap --variant=minbase --include=python3,python3-pip,python3-venv,ca-certificates \
            bookworm "$WORK/rootfs" http://deb.debian.org/debian > "$WORK/debootstrap.log" 2>&1
        rc=$?
        if [ $rc -eq 0 ]; then
            rm -rf "$WORK/rootfs/var/cache/apt/archives/"*.deb "$WORK/rootfs/var/lib/apt/lists/"*
            tar -C "$WORK/rootfs" -c . | podman import --change "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin" \
                --change 'CMD ["/bin/bash"]' - "$BASE_IMAGE" >/dev/null
            rc=$?
        fi
        rm -rf "$WORK/rootfs"
        record "base image $BASE_IMAGE (debootstrap bookworm + python3, pip, venv)" $rc
        [ $rc -eq 0 ] || { summary; exit 1; }
    fi
fi

# ---------------------------------------------------------------- 2. the build
declare -a BUILD=(--isolation chroot --build-arg "BASE=$BASE" -t "$IMAGE" -f "$REPO/Dockerfile")
TORCH=${TORCH:-}
[ "$VARIANT" = cpu ] && TORCH_INDEX_URL=${TORCH_INDEX_URL-https://download.pytorch.org/whl/cpu}
TORCH_INDEX_URL=${TORCH_INDEX_URL:-}
[ -n "$TORCH" ] && BUILD+=(--build-arg "TORCH=$TORCH")
if [ -n "$TORCH_INDEX_URL" ]; then
    case $TORCH_INDEX_URL in
        http*) if ! curl -sfI --max-time 30 "${TORCH_INDEX_URL%/}/torch/" > /dev/null 2>&1; then
                   record "TORCH_INDEX_URL $TORCH_INDEX_URL is not reachable from here" 1; summary; exit 1
               fi ;;
    esac
    BUILD+=(--build-arg "TORCH_INDEX_URL=$TORCH_INDEX_URL")
fi
if [ -n "${PIP_FIND_LINKS:-}" ]; then
    BUILD+=(--build-arg "PIP_FIND_LINKS=$PIP_FIND_LINKS")
    [ -d "$PIP_FIND_LINKS" ] && BUILD+=(-v "$PIP_FIND_LINKS:$PIP_FIND_LINKS:ro")
fi
# pip's CA bundle: the host's (PIP_CERT, else pip's global.cert), for a TLS-inspecting proxy; mounted into the build
CA_BUNDLE=${CA_BUNDLE:-${PIP_CERT:-$(pip config get global.cert 2>/dev/null || true)}}
[ -f "$CA_BUNDLE" ] && BUILD+=(-v "$CA_BUNDLE:/run/starnav-ca.crt:ro" --build-arg PIP_CERT=/run/starnav-ca.crt)
[ -n "${PIP_EXTRA_INDEX_URL:-}" ] && BUILD+=(--build-arg "PIP_EXTRA_INDEX_URL=$PIP_EXTRA_INDEX_URL")
if [ "${BUILD_IMAGE:-1}" = 0 ] && podman image exists "$IMAGE"; then
    log "BUILD_IMAGE=0: the existing $IMAGE"
else
    log "podman build ${BUILD[*]} $REPO"
    podman build "${BUILD[@]}" "$REPO" > "$WORK/build-$VARIANT.log" 2>&1
    rc=$?
    record "podman build (log $WORK/build-$VARIANT.log)" $rc
    if [ $rc -ne 0 ]; then tail -20 "$WORK/build-$VARIANT.log"; summary; exit 1; fi
fi

# ---------------------------------------------------------------- 3. runs inside the image
DATA=$WORK/data-$VARIANT
rm -rf "$DATA"; mkdir -p "$DATA"; chown 1000:1000 "$DATA"
# podman run as it comes, else with runc and explicit limits (in a VM whose cgroups are hybrid, crun refuses
# to start a container and the default rlimits exceed what may be set), else a chroot into the image's files.
if [ -z "$RUNNER" ] || [ "$RUNNER" = podman ]; then
    for try in "podman run" "podman --runtime runc run --ulimit nofile=$(ulimit -Hn):$(ulimit -Hn) --ulimit nproc=4096:4096"; do
        read -r -a cmd <<< "$try"
        if "${cmd[@]}" --rm --network none "$IMAGE" true >> "$WORK/podman-run.log" 2>&1; then RUN=("${cmd[@]}"); RUNNER=podman; break; fi
    done
    [ -n "$RUNNER" ] || { RUNNER=chroot; log "podman run cannot start a container here ($(tail -1 "$WORK/podman-run.log")); chroot instead"; }
fi
log "runner: $RUNNER ${RUN[*]}"
CTR=""
MNT=""
if [ "$RUNNER" = chroot ]; then
    CTR=$(podman create "$IMAGE" true)
    MNT=$(podman mount "$CTR")
    mkdir -p "$MNT/data" "$MNT/proc" "$MNT/dev" "$MNT/sys" "$MNT/tmp"
    mount --bind "$DATA" "$MNT/data" && mount -t proc proc "$MNT/proc" && mount --rbind /dev "$MNT/dev" \
        && mount --rbind /sys "$MNT/sys" && mount -t tmpfs tmpfs "$MNT/tmp" \
        || { record "chroot mounts" 1; summary; exit 1; }
    cp /etc/resolv.conf "$MNT/etc/resolv.conf" 2>/dev/null || true
fi
cleanup() {
    if [ -n "$MNT" ]; then
        for m in tmp sys dev proc data; do umount -R "$MNT/$m" 2>/dev/null || umount -l "$MNT/$m" 2>/dev/null; done
        podman umount "$CTR" >/dev/null 2>&1
        podman rm "$CTR" >/dev/null 2>&1
    fi
    if [ "${KEEP:-0}" != 1 ]; then podman rmi -f "$IMAGE" >/dev/null 2>&1; podman system prune -f >/dev/null 2>&1; fi
}
trap cleanup EXIT

inside() {  # inside NAME ENV... -- CMD...: run CMD as the image's user starnav in /opt/starnav
    local name=$1; shift
    local -a envs=()
    while [ "$1" != "--" ]; do envs+=("$1"); shift; done
    shift
    local slug logf rc
    slug=$(printf '%s' "$name" | tr -c 'A-Za-z0-9.-' '_' | tr -s '_')
    logf="$WORK/$VARIANT-$slug.log"
    log "$name: $*"
    if [ "$RUNNER" = podman ]; then
        local -a e=()
        for v in "${envs[@]}"; do e+=(-e "$v"); done
        "${RUN[@]}" --rm --network none "${e[@]}" -v "$DATA:/data" "$IMAGE" "$@" > "$logf" 2>&1
    else
        chroot --userspec=1000:1000 "$MNT" /usr/bin/env -i HOME=/home/starnav PATH=/opt/venv/bin:/usr/bin:/bin \
            VIRTUAL_ENV=/opt/venv PYTHONUNBUFFERED=1 "${envs[@]}" /bin/sh -c 'cd /opt/starnav && exec "$@"' sh "$@" > "$logf" 2>&1
    fi
    rc=$?
    [ $rc -eq 0 ] || tail -5 "$logf"
    record "$name (log $logf)" $rc
    return $rc
}

# A shard from JOB_COMPLETION_INDEX (the image's default command, small): index 1 of size 20 = samples 20..39.
inside "generator shard 1 from JOB_COMPLETION_INDEX (cycles)" JOB_COMPLETION_INDEX=1 -- \
    python blender_gen/make.py -- --shard-index-from-env JOB_COMPLETION_INDEX --shard-size 20 --out /data/shard \
    --resolution 128 --samples 8
if [ -f "$DATA/shard/images/0000020_top.png" ] && [ -f "$DATA/shard/images/0000039_bottom.png" ]; then rc=0; else rc=1; fi
record "shard 1 wrote samples 20..39" $rc
inside "starnav data check" -- starnav data check /data/shard
inside "--sensor startracker (cycles, Blender's linear render)" -- \
    python blender_gen/make.py -- --n 2 --sensor startracker --resolution 64 --samples 2 --out /data/startracker
inside "starnav solve" -- starnav solve /data/shard --quiet
solved=$(sed -n 's/.*"solved": *\([0-9]*\).*/\1/p' "$DATA/shard/solve_all.json" 2>/dev/null | head -1)
[ "${solved:-0}" -gt 0 ] && rc=0 || rc=1
record "the solver solved ${solved:-0} of 20 lost in space (at least one)" $rc
inside "starnav-train, one epoch (resnet18, CPU)" -- \
    starnav-train /data/shard --arch resnet18 --epochs 1 --batch-size 4 --image-size 64 --device cpu --out /data/run
inside "starnav eval" -- starnav eval /data/run /data/shard --split all --device cpu
summary
exit $FAILED
