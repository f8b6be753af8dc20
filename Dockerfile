# quadcascade: one image for every co-simulation service (plant, controllers, bridge).
#
# Plain Dockerfile syntax only (no RUN --mount, no heredocs): it builds with the legacy builder
# (docker-compose 1.29, engines without buildx) as well as with BuildKit.
#
#   docker/build.sh                        registry-free: base image, wheelhouse, deps image, this
#   docker-compose build                   this file alone, once docker/build.sh has made the deps image
#   BASE_IMAGE=python:3.11-slim-bookworm docker/build.sh      the same on a registry base image
#
# It starts FROM the deps image (docker/deps.Dockerfile: the base image + gcc + /opt/venv with the
# pinned dependencies), so the build context is the source tree only (the wheelhouse is in
# .dockerignore). A source change re-runs one COPY step in an empty ("scratch") stage and one COPY
# into the final image: on storage drivers without a native diff (here fuse-overlayfs) every step on
# top of an image walks all of its files, so no build step of the project runs on the 1 GB deps image.
# The project's modules are not byte-compiled in the image (Python compiles the ~80 modules in about
# 0.3 s when a service starts); its metadata and console script come from a stage that depends on
# pyproject.toml alone.
#
# Build arguments:
#   DEPS_IMAGE  the deps image (default quadcascade-deps:latest, which docker/build.sh tags). The
#               build fails with one line if it was made from another requirements.lock.
#   BASE_IMAGE  the image the deps image was built on (default quadcascade-base:bookworm); the build
#               fails with one line if its python3 is not the deps image's.
#   UID         uid of the image's non-root user "quad" (default 1000; compose runs every service
#               as QC_UID:QC_GID instead).
ARG DEPS_IMAGE=quadcascade-deps:latest
ARG BASE_IMAGE=quadcascade-base:bookworm
FROM ${DEPS_IMAGE} AS deps

# ---------------------------------------------------------------------------------------------
# meta: the project's dist-info and console script, made by pip with the deps' pinned setuptools from
# pyproject.toml and an empty skeleton of its packages (dropped again). Re-run only when
# pyproject.toml, README.md or the deps image change.
FROM ${BASE_IMAGE} AS meta
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PIP_ROOT_USER_ACTION=ignore
COPY --from=deps /opt/venv/pyvenv.cfg /opt/venv/share/quadcascade/ /tmp/deps/
COPY docker/requirements.lock docker/not-installed.txt /tmp/lock/
RUN set -eu; \
    for f in requirements.lock not-installed.txt; do \
        cmp -s "/tmp/lock/$f" "/tmp/deps/$f" || { \
            echo "error: the deps image was made from another docker/$f: run docker/build.sh" >&2; exit 1; }; \
    done; \
    python3 -m venv --without-pip /opt/venv; \
    if [ "$(grep -E '^(home|version) ' /opt/venv/pyvenv.cfg)" != "$(grep -E '^(home|version) ' /tmp/deps/pyvenv.cfg)" ]; then \
        echo "error: BASE_IMAGE is not the image the deps image was built on (another python3): pass the same BASE_IMAGE" >&2; \
        exit 1; \
    fi; \
    site="$(/opt/venv/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')"; \
    [ "$site" = /opt/venv/lib/python3.11/site-packages ] || { echo "error: the venv's site-packages is $site, not python3.11's" >&2; exit 1; }; \
    tar -xzf /tmp/deps/buildtools.tar.gz -C "$site"
COPY pyproject.toml README.md /tmp/src/
RUN set -eu; \
    cd /tmp/src; \
    /opt/venv/bin/python -c 'import tomllib; print("\n".join(p.rstrip("*") for p in tomllib.load(open("pyproject.toml", "rb"))["tool"]["setuptools"]["packages"]["find"]["include"]))' > packages.txt; \
    while read -r pkg; do mkdir -p "$pkg"; : > "$pkg/__init__.py"; done < packages.txt; \
    /opt/venv/bin/python -m pip install -q --no-index --no-deps --no-build-isolation --no-compile \
        --no-warn-script-location --prefix /tmp/prefix /tmp/src; \
    while read -r pkg; do \
        rm -r "/tmp/prefix/lib/python3.11/site-packages/$pkg"; \
        ln -s "/opt/venv/share/quadcascade/src/$pkg" "/tmp/prefix/lib/python3.11/site-packages/$pkg"; \
    done < packages.txt; \
    test -x /tmp/prefix/bin/quadcascade; \
    ls -d /tmp/prefix/lib/python3.11/site-packages/quadcascade-*.dist-info

# ---------------------------------------------------------------------------------------------
# check: secrets never enter an image. The context as Docker sends it (after .dockerignore) must hold
# no credential file (docker/check-context.sh: keys, Zenoh's credentials and configs with a password,
# a `quadcascade secrets init` folder); else the build fails with one line naming them. The src stage
# copies this stage's empty /checked/, so every builder (BuildKit too) runs it first.
FROM ${BASE_IMAGE} AS check
COPY . /ctx/
RUN bash /ctx/docker/check-context.sh /ctx && mkdir /checked

# ---------------------------------------------------------------------------------------------
# src: the installed layout of the project in an empty stage, in one COPY of the whole build context
# (.dockerignore leaves the packages, pyproject.toml, README.md and four docker/ files). The
# packages are not copied into site-packages one by one (each step costs most of a second, so a change
# to foundation/ re-ran six of them): the context lands in share/quadcascade/src, off sys.path, and the
# meta stage put a symlink per package of pyproject.toml's [tool.setuptools.packages.find] include into
# site-packages.
FROM scratch AS src
COPY --from=check /checked/ /prefix/
COPY --from=meta /tmp/prefix/ /prefix/
COPY . /prefix/share/quadcascade/src/

# ---------------------------------------------------------------------------------------------
# compiled: the stages' and the built-in plant's generated C code, compiled at build time (`quadcascade
# prebuild`), so that no service compiles at container start and a cold `up` does not race the peers'
# timeouts. The final image finds them through QC_PREBUILT_CACHE (read-only; a config whose code
# differs still compiles into the qc-cache volume at first use). Re-run on every source change (tens
# of seconds of gcc).
FROM ${DEPS_IMAGE} AS compiled
COPY --from=src /prefix/ /opt/venv/
RUN /opt/venv/bin/quadcascade prebuild --out /prebuilt

# ---------------------------------------------------------------------------------------------
FROM ${DEPS_IMAGE}
ARG UID=1000
ENV QC_PREBUILT_CACHE=/opt/venv/share/quadcascade/prebuilt
RUN useradd --create-home --uid "${UID}" --user-group --shell /bin/bash quad
# the compose file's one-shot "init" (ownership of the mounts) and "check" (the FMU) services
COPY docker/compose-init.sh /usr/local/bin/qc-compose-init
USER quad
WORKDIR /home/quad
CMD ["quadcascade", "--help"]
# Last, so that a source change only redoes the "src" stage and this one layer
# (files are owned by root; the venv is read-only for "quad").
COPY --from=src /prefix/ /opt/venv/
COPY --from=compiled /prebuilt/ /opt/venv/share/quadcascade/prebuilt/
