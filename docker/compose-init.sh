#!/usr/bin/env bash
# The compose file's one-shot services (installed in the image as /usr/local/bin/qc-compose-init):
#
#   qc-compose-init owners   (service "init", the only one that runs as root, with CHOWN, DAC_OVERRIDE
#                            and FOWNER only): make /results/logs and hand /results, /secrets and
#                            /cache to QC_UID:QC_GID, the user every other service runs as.
#   qc-compose-init check    (service "check", as QC_UID): `quadcascade fmu check` on PLANT_FMU (with
#                            --plant-map PLANT_MAP when set) unless the plant is the built-in one.
#
# With QC_UID unset the services run as 1000:1000; if the compose project's folder (mounted at
# /project) belongs to another non-root user, that user would not own ./results, so `owners` stops
# with one line telling them to export QC_UID and QC_GID. With QC_UID=0 (`export QC_UID=$(id -u)` run
# as root) or QC_GID=0 it goes on, but warns in one loud line that the services will run as root.
set -euo pipefail

die() { echo "init: error: $*" >&2; exit 2; }

# one line on stderr when the services would run as root (uid or gid 0): they lose the hardening of a
# non-root user (a service that is broken into owns the container's root, the mounts' files as root)
root_warning() {
    local uid="$1" gid="$2"
    if [[ $uid == 0 || $gid == 0 ]]; then
        echo "init: WARNING: QC_UID=$uid QC_GID=$gid: every service will run as ROOT, not as an unprivileged user; export QC_UID and QC_GID of a non-root user (e.g. QC_UID=1000 QC_GID=1000) unless you mean it" >&2
    fi
}

owners() {
    local uid="${QC_UID:-1000}" gid="${QC_GID:-1000}" dir owner
    [[ $uid =~ ^[0-9]+$ && $gid =~ ^[0-9]+$ ]] || die "QC_UID=$uid / QC_GID=$gid: not numeric ids (export QC_UID=\$(id -u) QC_GID=\$(id -g))"
    uid=$((10#$uid)) gid=$((10#$gid))  # "00" is root too
    root_warning "$uid" "$gid"
    if [[ -z ${QC_UID_GIVEN:-} && -d /project ]]; then
        owner="$(stat -c %u /project)"
        if [[ $owner != 0 && $owner != "$uid" ]]; then
            die "QC_UID is not set, so the services would run as uid $uid, but this project folder belongs to uid $owner: export QC_UID=\$(id -u) QC_GID=\$(id -g) (or put them in .env)"
        fi
    fi
    mkdir -p /results/logs
    for dir in /results /secrets /cache; do
        [[ -d $dir ]] || continue
        # only what is not theirs yet (a big results folder is not rewritten on every start)
        find "$dir" -xdev \( ! -user "$uid" -o ! -group "$gid" \) -exec chown -h "$uid:$gid" {} +
    done
    chmod 0700 /secrets 2>/dev/null || true
    echo "init: /results, /secrets and /cache belong to $uid:$gid; the services run as $uid:$gid"
}

check() {
    local fmu="${PLANT_FMU:-builtin}" map=()
    [[ -n ${PLANT_MAP:-} ]] && map=(--plant-map "$PLANT_MAP")
    if [[ $fmu == builtin ]]; then
        [[ ${#map[@]} -eq 0 ]] || die "PLANT_MAP=$PLANT_MAP is set but PLANT_FMU is builtin (a mapping is for an FMU)"
        echo "check: built-in plant, no FMU to check"
        return 0
    fi
    quadcascade fmu check "$fmu" "${map[@]}"
}

[[ ${BASH_SOURCE[0]} == "$0" ]] || return 0  # sourced (a test calls the functions): no command
case "${1:-}" in
    owners) owners ;;
    check) check ;;
    *) echo "usage: qc-compose-init owners|check" >&2; exit 2 ;;
esac
