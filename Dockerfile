# quadcascade: one image for every co-simulation service (plant, controllers, bridge).
#
# Plain Dockerfile syntax only (no RUN --mount, no heredocs): it builds with the legacy builder
# (docker-compose 1.29, engines without buildx) as well as with BuildKit.
#
#   With a registry:   docker build -t quadcascade:latest .
#   Registry-free:     docker/build.sh   (local debootstrap base image + local wheelhouse)
#
# Build arguments:
#   BASE_IMAGE  Debian bookworm image with python3 (>= 3.11, venv module). Default: python:3.11-slim-bookworm;
#               docker/build-base-image.sh makes quadcascade-base:bookworm without a registry.
#   WHEELHOUSE  directory in the build context with wheels for docker/requirements.lock (default:
#               wheelhouse, made by docker/make-wheelhouse.sh). If it has wheels, the dependencies are
#               installed offline (pip --no-index); if it is absent or empty, from PyPI.
#   UID         uid of the non-root user "quad" (default 1000), e.g. to write to bind mounts.
#   PIP_INDEX_URL / PIP_EXTRA_INDEX_URL  optional, for a PyPI mirror.
ARG BASE_IMAGE=python:3.11-slim-bookworm

# ---------------------------------------------------------------------------------------------
# deps: a venv with the pinned dependencies. Only the lock (and the wheels) are copied, so a
# change to the project's source does not re-run this stage; the wheels stay out of the final image.
FROM ${BASE_IMAGE} AS deps
ARG WHEELHOUSE=wheelhouse
ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PIP_ROOT_USER_ACTION=ignore
RUN python3 -m venv /opt/venv
# The glob makes the wheel directory optional (no match is not an error when the lock matches).
COPY docker/requirements.lock ${WHEELHOUSE}* /tmp/deps/
RUN set -eu; \
    if ls /tmp/deps/*.whl >/dev/null 2>&1; then \
        echo "installing from the wheelhouse (offline)"; \
        /opt/venv/bin/pip install --no-index --find-links /tmp/deps -r /tmp/deps/requirements.lock; \
    else \
        echo "no wheelhouse: installing from the package index"; \
        /opt/venv/bin/pip install --only-binary=:all: -r /tmp/deps/requirements.lock; \
    fi; \
    /opt/venv/bin/pip check; \
    rm -rf /tmp/deps

# ---------------------------------------------------------------------------------------------
# project: the project itself, installed with the pinned setuptools into a separate prefix that is
# merged into the venv below. The context holds the wheelhouse too; this stage keeps it (and the
# source tree) out of the final image.
FROM deps AS project
COPY . /tmp/src
RUN set -eu; \
    /opt/venv/bin/pip install --no-index --no-deps --no-build-isolation --no-warn-script-location \
        --prefix /tmp/prefix /tmp/src; \
    site="$(/opt/venv/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib", vars={"base": "/tmp/prefix"}))')"; \
    PYTHONPATH="$site" /opt/venv/bin/python -c "import quadcascade"

# ---------------------------------------------------------------------------------------------
FROM ${BASE_IMAGE}
ARG UID=1000
ENV VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    LANG=C.UTF-8 \
    MPLBACKEND=Agg \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1
# gcc + libc headers: the plant FMU (and CasADi generated code) is compiled at run time.
# The debootstrap base has them already; python:slim gets them from Debian's mirror.
RUN set -eu; \
    if ! command -v gcc >/dev/null 2>&1 || [ ! -e /usr/include/stdio.h ]; then \
        apt-get update; \
        DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends gcc libc6-dev; \
        rm -rf /var/lib/apt/lists/*; \
    fi; \
    useradd --create-home --uid "${UID}" --user-group --shell /bin/bash quad
COPY --from=deps /opt/venv /opt/venv
USER quad
WORKDIR /home/quad
CMD ["quadcascade", "--help"]
# Last, so that a source change only redoes the "project" stage and this one small layer
# (files are owned by root; the venv is read-only for "quad").
COPY --from=project /tmp/prefix/ /opt/venv/
