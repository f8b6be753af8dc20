#!/usr/bin/env bash
# Build a Debian bookworm base image without any container registry:
#   debootstrap --variant=minbase (python3, python3-venv, ca-certificates, gcc, libc6-dev)
#   -> rootfs tarball -> `docker import`.
#
# Usage: docker/build-base-image.sh [--force] [TAG]      (default TAG: quadcascade-base:bookworm)
#
#   --force   rebuild even if TAG exists (and ignore the cached rootfs tarball)
#
# The Debian mirror is read at run time from this machine's apt sources
# (/etc/apt/sources.list, /etc/apt/sources.list.d/*.list|*.sources); override with
# DEBIAN_MIRROR=<url> (and DEBIAN_SECURITY_MIRROR=<url>, or "none" to skip security updates).
# Cache: ${QUADCASCADE_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/quadcascade} keeps the downloaded
# .debs and the finished rootfs tarball, so re-creating a deleted image is a plain `docker import`.
# Needs root (debootstrap chroots), debootstrap, docker and the debian-archive-keyring.
set -euo pipefail

SUITE=bookworm
# ca-certificates: TLS to PyPI; gcc + libc6-dev: the plant FMU is compiled at run time;
# python3-venv: /opt/venv (PEP 668 forbids pip into the system python); passwd: useradd.
PACKAGES=python3,python3-venv,ca-certificates,gcc,libc6-dev,passwd
# Bump when the recipe below changes, so cached rootfs tarballs are not reused.
RECIPE_VERSION=1

FORCE=0
TAG=""
for arg in "$@"; do
    case "$arg" in
        --force) FORCE=1 ;;
        -h | --help) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        -*) echo "build-base-image: unknown option: $arg" >&2; exit 2 ;;
        *) TAG="$arg" ;;
    esac
done
TAG="${TAG:-quadcascade-base:$SUITE}"

die() { echo "build-base-image: error: $*" >&2; exit 1; }
log() { echo "build-base-image: $*" >&2; }

START=$SECONDS
report_time() { log "done in $((SECONDS - START)) s"; }

command -v docker >/dev/null 2>&1 || die "docker not found (install Docker Engine)"
docker info >/dev/null 2>&1 || die "cannot talk to the Docker daemon (is it running? are you root/in group docker?)"

if [[ $FORCE -eq 0 ]] && docker image inspect "$TAG" >/dev/null 2>&1; then
    log "image $TAG exists; skipping (use --force to rebuild)"
    exit 0
fi

CACHE_DIR="${QUADCASCADE_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/quadcascade}"
key="$(printf '%s|%s|%s' "$SUITE" "$PACKAGES" "$RECIPE_VERSION" | sha256sum | cut -c1-12)"
ROOTFS_TAR="$CACHE_DIR/base-$SUITE-rootfs-$key.tar.gz"

import_tarball() {
    log "docker import $ROOTFS_TAR -> $TAG"
    docker import \
        --change 'ENV LANG=C.UTF-8' \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'CMD ["/bin/bash"]' \
        --message "debootstrap --variant=minbase $SUITE + $PACKAGES" \
        "$ROOTFS_TAR" "$TAG" >/dev/null
    log "image $TAG: $(docker image inspect -f '{{.Size}}' "$TAG" | awk '{printf "%.0f MB", $1/1e6}')"
}

if [[ $FORCE -eq 0 && -s "$ROOTFS_TAR" ]]; then
    log "using cached rootfs $ROOTFS_TAR"
    import_tarball
    report_time
    exit 0
fi

[[ $(id -u) -eq 0 ]] || die "debootstrap needs root (run as root or with sudo)"
command -v debootstrap >/dev/null 2>&1 || die "debootstrap not found (apt-get install -y debootstrap)"
command -v wget >/dev/null 2>&1 || die "wget not found (apt-get install -y wget)"
KEYRING=/usr/share/keyrings/debian-archive-keyring.gpg
[[ -r $KEYRING ]] || die "$KEYRING missing (apt-get install -y debian-archive-keyring)"

# --- Debian mirror from the machine's apt sources ------------------------------------------
# Prints "URI SUITE" for every enabled deb entry (one-line *.list and deb822 *.sources).
apt_source_entries() {
    local f
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [[ -r $f ]] || continue
        awk '
            /^[[:space:]]*deb[[:space:]]/ {
                i = 2
                if ($i ~ /^\[/) { while (i <= NF && $i !~ /\]$/) i++; i++ }
                if (i + 1 <= NF) print $i, $(i + 1)
            }' "$f"
    done
    for f in /etc/apt/sources.list.d/*.sources; do
        [[ -r $f ]] || continue
        awk '
            function flush(   n, m, u, s, i, j) {
                if (types ~ /(^| )deb( |$)/ && enabled !~ /^(no|false)$/) {
                    n = split(uris, u, " "); m = split(suites, s, " ")
                    for (i = 1; i <= n; i++) for (j = 1; j <= m; j++) print u[i], s[j]
                }
                types = uris = suites = ""; enabled = "yes"
            }
            BEGIN { enabled = "yes" }
            /^[[:space:]]*#/ { next }
            /^[[:space:]]*$/ { flush(); next }
            {
                key = tolower($1); sub(/:$/, "", key)
                val = $0; sub(/^[^:]*:[[:space:]]*/, "", val)
                if (key == "types") types = val
                else if (key == "uris") uris = val
                else if (key == "suites") suites = val
                else if (key == "enabled") enabled = tolower(val)
            }
            END { flush() }' "$f"
    done
}

url_ok() { wget -q -O /dev/null --timeout=20 --tries=2 "$1"; }

# First URI (exact suite match preferred) that serves dists/<suite>/Release.
pick_mirror() {
    local want="$1" uri suite
    local -a exact=() others=()
    while read -r uri suite; do
        uri="${uri%/}"
        if [[ $suite == "$want" ]]; then exact+=("$uri"); else others+=("$uri"); fi
    done < <(apt_source_entries)
    for uri in "${exact[@]}" "${others[@]}"; do
        if url_ok "$uri/dists/$want/Release"; then
            echo "$uri"
            return 0
        fi
    done
    return 1
}

if [[ -n ${DEBIAN_MIRROR:-} ]]; then
    MIRROR="${DEBIAN_MIRROR%/}"
    url_ok "$MIRROR/dists/$SUITE/Release" || die "cannot read $MIRROR/dists/$SUITE/Release (DEBIAN_MIRROR)"
else
    MIRROR="$(pick_mirror "$SUITE")" \
        || die "no Debian mirror serving '$SUITE' found in /etc/apt/sources.list{,.d/*} (or unreachable); set DEBIAN_MIRROR=<url>"
fi
if [[ ${DEBIAN_SECURITY_MIRROR:-} == none ]]; then
    SECURITY=""
elif [[ -n ${DEBIAN_SECURITY_MIRROR:-} ]]; then
    SECURITY="${DEBIAN_SECURITY_MIRROR%/}"
else
    SECURITY="$(pick_mirror "$SUITE-security" || true)"
fi
log "mirror: $MIRROR${SECURITY:+ (security: $SECURITY)}"

# --- debootstrap -----------------------------------------------------------------------------
mkdir -p "$CACHE_DIR/debs-$SUITE"
WORK="$(mktemp -d "${TMPDIR:-/var/tmp}/quadcascade-rootfs.XXXXXX")"
ROOT="$WORK/rootfs"
cleanup() {
    if [[ -d $ROOT ]]; then
        umount "$ROOT/proc" 2>/dev/null || true
        umount "$ROOT/sys" 2>/dev/null || true
    fi
    rm -rf "$WORK"
}
trap cleanup EXIT

log "debootstrap --variant=minbase $SUITE (+ $PACKAGES) into $ROOT"
t0=$SECONDS
debootstrap --variant=minbase --keyring="$KEYRING" --include="$PACKAGES" \
    --cache-dir="$CACHE_DIR/debs-$SUITE" "$SUITE" "$ROOT" "$MIRROR" >"$WORK/debootstrap.log" 2>&1 \
    || { tail -n 30 "$WORK/debootstrap.log" >&2; die "debootstrap failed (log above)"; }
log "debootstrap took $((SECONDS - t0)) s"

# apt sources inside the image: the same mirror(s), deb822 like Debian's own images.
rm -f "$ROOT/etc/apt/sources.list"
{
    printf 'Types: deb\nURIs: %s\nSuites: %s %s-updates\nComponents: main\nSigned-By: %s\n' \
        "$MIRROR" "$SUITE" "$SUITE" "$KEYRING"
    if [[ -n $SECURITY ]]; then
        printf '\nTypes: deb\nURIs: %s\nSuites: %s-security\nComponents: main\nSigned-By: %s\n' \
            "$SECURITY" "$SUITE" "$KEYRING"
    fi
} >"$ROOT/etc/apt/sources.list.d/debian.sources"

# Like Debian's docker images: no docs/man/locales from later apt installs, no apt caches.
cat >"$ROOT/etc/dpkg/dpkg.cfg.d/docker-excludes" <<'EOF'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/info/*
path-exclude /usr/share/locale/*
path-include /usr/share/locale/locale.alias
EOF
cat >"$ROOT/etc/apt/apt.conf.d/docker-clean" <<'EOF'
DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
APT::Update::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
Dir::Cache::pkgcache "";
Dir::Cache::srcpkgcache "";
EOF
printf 'APT::Install-Recommends "false";\nAPT::Install-Suggests "false";\n' \
    >"$ROOT/etc/apt/apt.conf.d/docker-no-recommends"

# Point-release + security updates (the suite alone lags behind -security).
log "apt-get upgrade inside the rootfs"
t0=$SECONDS
cp /etc/resolv.conf "$ROOT/etc/resolv.conf"
mount -t proc proc "$ROOT/proc"
chroot "$ROOT" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin DEBIAN_FRONTEND=noninteractive \
    sh -c 'apt-get update -qq && apt-get -y -qq -o Dpkg::Use-Pty=0 dist-upgrade && apt-get clean' \
    >"$WORK/upgrade.log" 2>&1 \
    || { tail -n 30 "$WORK/upgrade.log" >&2; die "apt-get upgrade in the rootfs failed (log above)"; }
umount "$ROOT/proc"
log "upgrade took $((SECONDS - t0)) s"

# Slim down and drop host-specific files.
find "$ROOT/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete 2>/dev/null || true
find "$ROOT/usr/share/doc" -mindepth 1 -type d -empty -delete 2>/dev/null || true
rm -rf "$ROOT"/usr/share/man/* "$ROOT"/usr/share/info/* \
    "$ROOT"/var/lib/apt/lists/* "$ROOT"/var/cache/apt/* "$ROOT"/var/cache/debconf/*-old \
    "$ROOT"/var/log/* "$ROOT"/tmp/* "$ROOT"/var/tmp/*
find "$ROOT/usr/share/locale" -mindepth 1 -maxdepth 1 -not -name locale.alias -exec rm -rf {} + 2>/dev/null || true
: >"$ROOT/etc/resolv.conf"
: >"$ROOT/etc/hostname"
rm -f "$ROOT/etc/machine-id" && : >"$ROOT/etc/machine-id"

# --- tarball (cached) + docker import -------------------------------------------------------
mkdir -p "$CACHE_DIR"
rm -f "$CACHE_DIR"/base-"$SUITE"-rootfs-*.tar.gz
tar --numeric-owner -C "$ROOT" -czf "$ROOTFS_TAR.part" .
mv "$ROOTFS_TAR.part" "$ROOTFS_TAR"
rm -rf "$ROOT"
import_tarball

docker run --rm "$TAG" sh -c 'python3 -c "import ensurepip, venv, ssl" && gcc --version >/dev/null' \
    || die "image $TAG: python3/venv/ssl/gcc check failed"
report_time
