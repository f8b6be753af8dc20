#!/usr/bin/env bash
# Registry-free build of the quadcascade image (only Debian's mirror and PyPI are needed):
#   1. docker/build-base-image.sh   -> quadcascade-base:bookworm   (debootstrap + docker import)
#   2. docker/make-wheelhouse.sh    -> wheelhouse/                 (wheels pinned in docker/requirements.lock)
#   3. docker build -f docker/deps.Dockerfile wheelhouse/  -> quadcascade-deps:<hash>, tagged :latest
#      (base + gcc + the venv; skipped when that tag exists: the wheels are sent only when they change)
#   4. docker build --build-arg DEPS_IMAGE=quadcascade-deps:<hash> --build-arg BASE_IMAGE=... -t quadcascade:latest .
#      (the source tree only; what `docker-compose build` does with the :latest tag)
#   5. with Docker's cgroupfs driver, QC_CGROUP_PARENT=/ into .env (once; not when QC_CGROUP_PARENT is set)
#   6. with --view: docker/make-wheelhouse.sh --extra view -> wheelhouse-view/, then
#      docker build -f docker/view.Dockerfile wheelhouse-view/ -> quadcascade-view:latest (TAG plus the
#      live view's extra, some 700 MB more; the compose profile "view", docs/view.md)
#
# Usage: docker/build.sh [--no-cache] [--force-base] [--view] [TAG]   (default TAG: quadcascade:latest)
#
#   --no-cache    cold build: rebuild the deps image and pass --no-cache to both docker builds
#   --force-base  rebuild the base image (see build-base-image.sh --force)
#   --view        also build the view image (env VIEW_IMAGE, default quadcascade-view:latest)
# Environment: BASE_IMAGE (default quadcascade-base:bookworm; set to e.g. python:3.11-slim-bookworm
# to use a registry image instead, then step 1 is skipped), PYTHON (for make-wheelhouse.sh).
# Steps 1-3 are skipped when their result is already there, step 4 uses Docker's layer cache.
# As root, a missing debootstrap is installed with apt-get.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO="$(cd "$HERE/.." && pwd)"

NO_CACHE=()
COLD=0
FORCE_BASE=()
TAG=""
VIEW=0
for arg in "$@"; do
    case "$arg" in
        --no-cache) NO_CACHE=(--no-cache); COLD=1 ;;
        --view) VIEW=1 ;;
        --force-base) FORCE_BASE=(--force) ;;
        -h | --help) sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        -*) echo "build: unknown option: $arg" >&2; exit 2 ;;
        *) TAG="$arg" ;;
    esac
done
TAG="${TAG:-quadcascade:latest}"
BASE_IMAGE="${BASE_IMAGE:-quadcascade-base:bookworm}"

die() { echo "build: error: $*" >&2; exit 1; }
log() { echo "build: $*" >&2; }
START=$SECONDS

command -v docker >/dev/null 2>&1 || die "docker not found (install Docker Engine)"
docker info >/dev/null 2>&1 || die "cannot talk to the Docker daemon"

# 1. base image
t0=$SECONDS
if [[ $BASE_IMAGE == quadcascade-base:* ]]; then
    if ! command -v debootstrap >/dev/null 2>&1 && ! docker image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
        [[ $(id -u) -eq 0 ]] || die "debootstrap not found (apt-get install -y debootstrap)"
        log "installing debootstrap with apt-get"
        { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap; } >/dev/null \
            || die "apt-get install debootstrap failed"
    fi
    "$HERE/build-base-image.sh" "${FORCE_BASE[@]}" "$BASE_IMAGE"
elif ! docker image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
    docker pull "$BASE_IMAGE" || die "cannot pull $BASE_IMAGE (no registry? unset BASE_IMAGE for the registry-free base)"
fi
t_base=$((SECONDS - t0))

# 2. wheelhouse
t0=$SECONDS
"$HERE/make-wheelhouse.sh" "$REPO/wheelhouse"
t_wheels=$((SECONDS - t0))

# The Dockerfiles are plain (no BuildKit-only syntax); without the buildx plugin the docker CLI
# cannot use BuildKit, so ask for the classic builder instead of failing.
if [[ -z ${DOCKER_BUILDKIT:-} ]] && ! docker buildx version >/dev/null 2>&1; then
    export DOCKER_BUILDKIT=0
fi
LEGACY=()
# The classic builder leaves the container of a failed step behind unless told otherwise.
[[ ${DOCKER_BUILDKIT:-} == 0 ]] && LEGACY=(--force-rm)

# 3. deps image, named after what goes into it; its context is the wheelhouse (plus the lock and the
# list of packages left out), never the source tree.
t0=$SECONDS
base_id="$(docker image inspect -f '{{.Id}}' "$BASE_IMAGE" 2>/dev/null)" \
    || die "base image $BASE_IMAGE not found (docker/build-base-image.sh makes quadcascade-base:bookworm)"
deps_hash="$({ cat "$HERE/requirements.lock" "$HERE/not-installed.txt" "$HERE/deps.Dockerfile"; echo "$base_id"; } \
    | sha256sum | cut -c1-16)"
DEPS_IMAGE="quadcascade-deps:$deps_hash"
if [[ $COLD -eq 0 ]] && docker image inspect "$DEPS_IMAGE" >/dev/null 2>&1; then
    log "deps image $DEPS_IMAGE exists; skipping"
else
    cp "$HERE/requirements.lock" "$HERE/not-installed.txt" "$REPO/wheelhouse/"
    docker build "${NO_CACHE[@]}" "${LEGACY[@]}" -f "$HERE/deps.Dockerfile" --build-arg BASE_IMAGE="$BASE_IMAGE" \
        -t "$DEPS_IMAGE" "$REPO/wheelhouse"
fi
docker tag "$DEPS_IMAGE" quadcascade-deps:latest
# deps images of other hashes are superseded: untag them (their layers go when nothing uses them)
while read -r old; do
    [[ $old == "$DEPS_IMAGE" || $old == quadcascade-deps:latest ]] || docker rmi "$old" >/dev/null 2>&1 || true
done < <(docker image ls --format '{{.Repository}}:{{.Tag}}' quadcascade-deps)
t_deps=$((SECONDS - t0))

# 4. image
t0=$SECONDS
docker build "${NO_CACHE[@]}" "${LEGACY[@]}" --build-arg DEPS_IMAGE="$DEPS_IMAGE" --build-arg BASE_IMAGE="$BASE_IMAGE" \
    -t "$TAG" "$REPO"
t_image=$((SECONDS - t0))

docker run --rm "$TAG" sh -c "python -c 'import casadi, zenoh, pymavlink, fmpy, numpy, matplotlib, quadcascade.cli' && quadcascade --help >/dev/null" \
    || die "import check in $TAG failed"

# 6. the view image (the compose profile "view"): the extra's wheels, installed in a stage of the deps
# image (cached while the lock and the deps image stay), copied onto TAG in one layer
t_view=0
if [[ $VIEW -eq 1 ]]; then
    t0=$SECONDS
    VIEW_IMAGE="${VIEW_IMAGE:-quadcascade-view:latest}"
    "$HERE/make-wheelhouse.sh" --extra view "$REPO/wheelhouse-view"
    cp "$HERE/view-requirements.lock" "$REPO/wheelhouse-view/"
    docker build "${NO_CACHE[@]}" "${LEGACY[@]}" -f "$HERE/view.Dockerfile" --build-arg DEPS_IMAGE="$DEPS_IMAGE" \
        --build-arg QC_IMAGE="$TAG" -t "$VIEW_IMAGE" "$REPO/wheelhouse-view"
    docker run --rm "$VIEW_IMAGE" sh -c "python -c 'import rerun, quadcascade.view' && quadcascade view --help >/dev/null" \
        || die "import check in $VIEW_IMAGE failed"
    t_view=$((SECONDS - t0))
fi

# 5. where the containers' CPU weights count (docs/realtime.md, "Containers on a shared host"): with
# Docker's cgroupfs driver every container sits in one /docker cgroup that the host weighs as ONE
# process against each of its own, and a loaded host then stalls the loop for 250 ms and more. Put
# the containers beside the host's processes (compose reads .env), unless the user chose already.
if [[ "$(docker info --format '{{.CgroupDriver}}' 2>/dev/null || true)" == cgroupfs && -z ${QC_CGROUP_PARENT+x} ]] \
    && ! grep -qs '^QC_CGROUP_PARENT=' "$REPO/.env"; then
    printf '%s\n%s\n' "# docker/build.sh: Docker's cgroupfs driver: each container beside the host's processes (docs/realtime.md)" \
        "QC_CGROUP_PARENT=/" >> "$REPO/.env"
    log "Docker's cgroupfs driver: wrote QC_CGROUP_PARENT=/ to .env (the containers beside the host's processes, each with its own CPU weight; docs/realtime.md); delete the line for Docker's default"
fi

size="$(docker image inspect -f '{{.Size}}' "$TAG" | awk '{printf "%.0f MB", $1/1e6}')"
log "image $TAG: $size"
[[ $VIEW -eq 0 ]] || log "view image $VIEW_IMAGE: $(docker image inspect -f '{{.Size}}' "$VIEW_IMAGE" | awk '{printf "%.0f MB", $1/1e6}')"
log "times: base ${t_base} s, wheelhouse ${t_wheels} s, deps image ${t_deps} s, docker build ${t_image} s, view ${t_view} s, total $((SECONDS - START)) s"
