# quadcascade-deps: the base image + gcc + a venv at /opt/venv with the pinned dependencies.
# The main Dockerfile starts FROM this image, so the ~200 MB of wheels never enter its build context.
#
# docker/build.sh builds it as quadcascade-deps:<hash> (hash of the lock, docker/not-installed.txt,
# this file and the base image id) and tags it quadcascade-deps:latest, from a context that holds
# only the wheelhouse plus copies of docker/requirements.lock and docker/not-installed.txt:
#   docker build -f docker/deps.Dockerfile --build-arg BASE_IMAGE=... -t quadcascade-deps:latest wheelhouse/
# Without wheels in the context the dependencies come from the package index (PIP_INDEX_URL honoured).
# The build backend (setuptools, wheel: pinned in the lock) is not left in the venv: it is kept, with
# pip, as /opt/venv/share/quadcascade/buildtools.tar.gz (one file), for the main Dockerfile to install
# the project with.
#
# Plain syntax only (no RUN --mount, no heredocs): the classic builder and BuildKit both build it.
#   BASE_IMAGE  Debian bookworm with python3 3.11 and its venv module. Default: the registry-free
#               quadcascade-base:bookworm (docker/build-base-image.sh); with a registry e.g.
#               python:3.11-slim-bookworm.
ARG BASE_IMAGE=quadcascade-base:bookworm

# ---------------------------------------------------------------------------------------------
# venv: the wheels are copied in and installed here; only /opt/venv leaves this stage.
FROM ${BASE_IMAGE} AS venv
ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PIP_ROOT_USER_ACTION=ignore
COPY . /tmp/deps/
RUN set -eu; \
    cd /tmp/deps; \
    test -s requirements.lock || { echo "deps: requirements.lock missing from the context (docker/build.sh copies it)" >&2; exit 1; }; \
    sed -e 's/#.*//' -e 's/[[:space:]]//g' -e '/^$/d' not-installed.txt > skip.txt; \
    grep -v -i -E "^($(paste -sd '|' skip.txt))==" requirements.lock > install.txt; \
    python3 -m venv /opt/venv; \
    if ls ./*.whl >/dev/null 2>&1; then \
        echo "deps: installing from the wheelhouse (offline), without: $(paste -sd ' ' skip.txt)"; \
        /opt/venv/bin/pip install --no-index --find-links . --no-deps -r install.txt; \
    else \
        echo "deps: no wheelhouse: installing from the package index"; \
        /opt/venv/bin/pip install --only-binary=:all: --no-deps -r install.txt; \
    fi; \
    /opt/venv/bin/pip check > check.txt || true; \
    if grep -v -i -E -e "requires ($(paste -sd '|' skip.txt)), which is not installed" \
            -e "^No broken requirements" check.txt; then \
        echo "deps: pip check found more than the deliberately skipped packages (above)" >&2; exit 1; \
    fi; \
    mkdir -p /opt/venv/share/quadcascade; \
    cp requirements.lock not-installed.txt /opt/venv/share/quadcascade/; \
    cd "$(/opt/venv/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')"; \
    tar -czf /opt/venv/share/quadcascade/buildtools.tar.gz pip pip-*.dist-info setuptools setuptools-*.dist-info \
        _distutils_hack distutils-precedence.pth wheel wheel-*.dist-info; \
    /opt/venv/bin/pip uninstall -y -q setuptools wheel

# ---------------------------------------------------------------------------------------------
FROM ${BASE_IMAGE}
ENV VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    LANG=C.UTF-8 \
    MPLBACKEND=Agg \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1
# gcc + libc headers: the plant FMU, the built-in plant's step and both stages' solvers are
# generated as C and compiled at run time. The debootstrap base has them; python:slim gets them here.
RUN set -eu; \
    if ! command -v gcc >/dev/null 2>&1 || [ ! -e /usr/include/stdio.h ]; then \
        apt-get update; \
        DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends gcc libc6-dev; \
        rm -rf /var/lib/apt/lists/*; \
    fi
COPY --from=venv /opt/venv /opt/venv
