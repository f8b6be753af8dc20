#!/usr/bin/env bash
# Download the image's Python dependencies as binary wheels (CPython 3.11, manylinux x86_64),
# so that `docker build` can install them with `pip install --no-index` (no PyPI in the build).
#
# Usage: docker/make-wheelhouse.sh [--update-lock] [--extra NAME] [DIR]   (default DIR: <repo>/wheelhouse)
#
#   (default)      download exactly the versions pinned in docker/requirements.lock
#   --update-lock  re-resolve the project's dependencies ([project].dependencies and
#                  [build-system].requires of pyproject.toml) against PyPI and rewrite
#                  docker/requirements.lock from the result (also done if the lock is missing)
#   --extra NAME   the same for an extra of pyproject.toml ([project.optional-dependencies] NAME) on top
#                  of the image: lock docker/NAME-requirements.lock (only what requirements.lock does
#                  not pin; resolved with requirements.lock as constraints), DIR <repo>/wheelhouse-NAME
#                  (docker/view.Dockerfile's context: the view image, docker/build.sh --view)
#
# Idempotent: a stamp file records the lock's hash; if it matches and every pinned wheel is
# present, nothing is downloaded (no network). Wheels not in the lock are removed.
# PYTHON=<interpreter with pip> (default python3) runs pip; the host's Python version does not
# matter, the target is fixed by --python-version/--platform below.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO="$(cd "$HERE/.." && pwd)"
LOCK="$HERE/requirements.lock"
PYTHON="${PYTHON:-python3}"
# Target: the image's interpreter (Debian bookworm python3 = 3.11; python:3.11-slim-bookworm).
PY_VERSION=3.11
GLIBC_MINOR=36   # bookworm's glibc 2.36: accept manylinux_2_5 ... manylinux_2_36

UPDATE=0
DIR=""
EXTRA=""
want_extra=0
for arg in "$@"; do
    if [[ $want_extra -eq 1 ]]; then EXTRA="$arg"; want_extra=0; continue; fi
    case "$arg" in
        --update-lock) UPDATE=1 ;;
        --extra) want_extra=1 ;;
        -h | --help) sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        -*) echo "make-wheelhouse: unknown option: $arg" >&2; exit 2 ;;
        *) DIR="$arg" ;;
    esac
done
[[ $want_extra -eq 0 ]] || { echo "make-wheelhouse: --extra needs a NAME" >&2; exit 2; }
if [[ -n $EXTRA ]]; then
    [[ $EXTRA =~ ^[a-z0-9-]+$ ]] || { echo "make-wheelhouse: bad extra name: $EXTRA" >&2; exit 2; }
    BASE_LOCK="$LOCK"
    LOCK="$HERE/$EXTRA-requirements.lock"
    DIR="${DIR:-$REPO/wheelhouse-$EXTRA}"
fi
DIR="${DIR:-$REPO/wheelhouse}"

die() { echo "make-wheelhouse: error: $*" >&2; exit 1; }
log() { echo "make-wheelhouse: $*" >&2; }
START=$SECONDS

"$PYTHON" -c 'import sys; assert sys.version_info >= (3, 11)' 2>/dev/null \
    || die "$PYTHON must be Python >= 3.11 (tomllib); set PYTHON=..."
"$PYTHON" -m pip --version >/dev/null 2>&1 || die "$PYTHON has no pip; set PYTHON=... or install python3-pip"

platform_args=()
for ((m = GLIBC_MINOR; m >= 17; m--)); do platform_args+=(--platform "manylinux_2_${m}_x86_64"); done
platform_args+=(--platform manylinux2014_x86_64 --platform manylinux2010_x86_64 --platform manylinux1_x86_64)
for ((m = 16; m >= 5; m--)); do platform_args+=(--platform "manylinux_2_${m}_x86_64"); done

pip_download() {   # pip_download DEST PIP-ARGS...
    local dest="$1"
    shift
    # PIP_FIND_LINKS / PIP_NO_INDEX from the environment would make the result depend on the host.
    env -u PIP_FIND_LINKS -u PIP_NO_INDEX "$PYTHON" -m pip download --disable-pip-version-check \
        --only-binary=:all: --implementation cp --python-version "$PY_VERSION" \
        --abi "cp${PY_VERSION/./}" --abi abi3 --abi none "${platform_args[@]}" \
        --dest "$dest" "$@"
}

# Helper: list "name==version" for the wheels in DIR, or check DIR against the lock.
wheel_tool() {
    "$PYTHON" - "$@" <<'EOF'
import pathlib, re, sys, tomllib

def norm(name):
    return re.sub(r"[-_.]+", "-", name).lower()

def wheels(d):
    out = {}
    for p in sorted(pathlib.Path(d).glob("*.whl")):
        name, version = p.name.split("-")[:2]
        out.setdefault((norm(name), version), []).append(p)
    return out

def read_lock(path):
    pins = {}
    for line in pathlib.Path(path).read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, version = line.split("==")
            pins[norm(name)] = version.strip()
    return pins

cmd = sys.argv[1]
if cmd == "requirements":          # pyproject -> requirement strings, one per line
    data = tomllib.loads(pathlib.Path(sys.argv[2]).read_text())
    if len(sys.argv) > 3:          # an extra: [project.optional-dependencies] NAME
        extras = data["project"].get("optional-dependencies", {})
        if sys.argv[3] not in extras:
            sys.exit(f"pyproject.toml has no extra {sys.argv[3]!r} (has: {', '.join(sorted(extras))})")
        reqs = extras[sys.argv[3]]
    else:
        reqs = data["project"].get("dependencies", []) + data["build-system"].get("requires", [])
    for req in reqs:
        print(req)
elif cmd == "write-lock":          # wheel dir -> lock file
    d, lock, pyproject = sys.argv[2:5]
    data = tomllib.loads(pathlib.Path(pyproject).read_text())
    build = {norm(re.split(r"[<>=!~;\[ ]", r, 1)[0]) for r in data["build-system"].get("requires", [])}
    pins = sorted(wheels(d))
    if len(sys.argv) > 6:          # an extra's lock: only what the base lock does not pin
        extra, base = sys.argv[5], read_lock(sys.argv[6])
        pins = [(n, v) for n, v in pins if base.get(n) != v]
        clash = sorted(n for n, v in pins if n in base)
        if clash:
            sys.exit(f"the extra {extra!r} needs other versions of {', '.join(clash)} than requirements.lock")
    names = [n for n, _ in pins]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        sys.exit(f"several versions of {', '.join(dup)} in {d}; empty it and retry")
    if len(sys.argv) > 6:
        lines = [
            f"# Exact versions of the extra {extra!r} (CPython 3.11, manylinux x86_64), on top of requirements.lock:",
            f"# generated by docker/make-wheelhouse.sh --update-lock --extra {extra} from pyproject.toml; do not edit.",
            "# Only what requirements.lock does not pin (resolved with it as constraints).",
        ]
    else:
        lines = [
            "# Exact versions installed into the Docker image (CPython 3.11, manylinux x86_64).",
            "# Generated by docker/make-wheelhouse.sh --update-lock from pyproject.toml; do not edit.",
            "# Runtime dependencies (with transitive ones) and the build backend",
            "# (" + ", ".join(sorted(build)) + ": the project is installed with --no-build-isolation).",
        ]
    lines += [f"{n}=={v}" for n, v in pins]
    pathlib.Path(lock).write_text("\n".join(lines) + "\n")
    print(len(pins))
elif cmd == "check":               # prune wheels not in the lock; fail if pinned ones are missing
    d, lock, prune = sys.argv[2], sys.argv[3], sys.argv[4] == "1"
    pins = read_lock(lock)
    have = wheels(d)
    extra = [(n, v) for (n, v) in have if pins.get(n) != v]
    unpinned = sorted({n for n, _ in extra if n not in pins})
    if unpinned:
        sys.exit(f"the lock misses {', '.join(unpinned)}: run docker/make-wheelhouse.sh --update-lock")
    if prune:
        for key in extra:
            for p in have.pop(key):
                p.unlink()
                print(f"removed stale {p.name}", file=sys.stderr)
    missing = sorted(f"{n}=={v}" for n, v in pins.items() if (n, v) not in have)
    if missing:
        sys.exit("missing wheels: " + " ".join(missing))
EOF
}

mkdir -p "$DIR"
STAMP="$DIR/.stamp"
lock_hash() { { sha256sum "$LOCK"; echo "$PY_VERSION $GLIBC_MINOR"; } | sha256sum | cut -c1-16; }

if [[ $UPDATE -eq 0 && -s $LOCK && -f $STAMP && "$(cat "$STAMP")" == "$(lock_hash)" ]] \
    && wheel_tool check "$DIR" "$LOCK" 0 2>/dev/null; then
    log "$DIR is up to date with $(basename "$LOCK") (nothing downloaded)"
    exit 0
fi

if [[ $UPDATE -eq 1 || ! -s $LOCK ]]; then
    log "resolving pyproject.toml dependencies against the index"
    reqs="$(mktemp)"
    fresh="$(mktemp -d)"
    trap 'rm -rf "$reqs" "$fresh"' EXIT
    if [[ -n $EXTRA ]]; then
        wheel_tool requirements "$REPO/pyproject.toml" "$EXTRA" >"$reqs" || die "no extra $EXTRA"
        pip_download "$fresh" -r "$reqs" -c "$BASE_LOCK" >/dev/null || die "pip download failed (is PyPI reachable?)"
        n="$(wheel_tool write-lock "$fresh" "$LOCK" "$REPO/pyproject.toml" "$EXTRA" "$BASE_LOCK")"
    else
        wheel_tool requirements "$REPO/pyproject.toml" >"$reqs"
        pip_download "$fresh" -r "$reqs" >/dev/null || die "pip download failed (is PyPI reachable?)"
        n="$(wheel_tool write-lock "$fresh" "$LOCK" "$REPO/pyproject.toml")"
    fi
    log "wrote $LOCK ($n pins)"
    [[ -n $EXTRA ]] || cp -n "$fresh"/*.whl "$DIR"/ 2>/dev/null || true
fi

log "downloading the pinned wheels into $DIR"
pip_download "$DIR" --no-deps -r "$LOCK" >/dev/null || die "pip download failed (is PyPI reachable?)"
wheel_tool check "$DIR" "$LOCK" 1 || die "wheelhouse does not match the lock"
lock_hash >"$STAMP"
log "$(find "$DIR" -name '*.whl' | wc -l) wheels, $(du -sh "$DIR" | cut -f1) in $DIR; took $((SECONDS - START)) s"
