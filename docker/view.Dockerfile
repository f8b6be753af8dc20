# quadcascade-view: the image plus the "view" extra (Rerun's SDK, relay and web viewer: docs/view.md),
# for the compose profile "view". Some 700 MB more than quadcascade:latest, so the flight services'
# image does not carry it. Made by `docker/build.sh --view` (plain syntax: the legacy builder too).
#
# Build context: wheelhouse-view/ (docker/make-wheelhouse.sh --extra view: the wheels that
# docker/view-requirements.lock pins on top of requirements.lock, and a copy of that lock).
#
#   QC_IMAGE    the image it extends (default quadcascade:latest)
#   DEPS_IMAGE  the deps image that image was built from (default quadcascade-deps:latest): the
#               extra is installed there into a prefix of its own, a stage that source changes do
#               not invalidate, and copied into /opt/venv in one layer.
ARG DEPS_IMAGE=quadcascade-deps:latest
ARG QC_IMAGE=quadcascade:latest
FROM ${DEPS_IMAGE} AS extra
COPY . /tmp/wheels/
RUN set -eu; \
    test -s /tmp/wheels/view-requirements.lock \
        || { echo "view: view-requirements.lock missing from the context (docker/build.sh --view copies it)" >&2; exit 1; }; \
    /opt/venv/bin/pip install -q --no-index --no-deps --no-compile --find-links /tmp/wheels \
        --prefix /extra -r /tmp/wheels/view-requirements.lock; \
    PYTHONPATH=/extra/lib/python3.11/site-packages /opt/venv/bin/python -c 'import rerun'

FROM ${QC_IMAGE}
COPY --from=extra /extra/ /opt/venv/
