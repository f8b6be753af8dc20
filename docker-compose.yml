# quadcascade: the distributed co-simulation in four containers on a private network.
#
#   docker-compose up --exit-code-from bridge        (or: docker compose up --exit-code-from bridge)
#
# flies the scenario in realtime mode; metrics (metrics.json), trajectory, plot and the services'
# logs land in ./results. The bridge records the run and exits when it is over; that stops the
# other services (--exit-code-from implies --abort-on-container-exit) and its exit code is the
# run's: 0 = the run completed and its metrics were written. (A plain `up` works too: the other
# services stay up LINGER = 30 s after the run, so that the bridge can collect their figures,
# then exit; its exit code does not tell the run's success.)
#
# Settings (environment or an .env file next to this file):
#   SCENARIO=step|rectangle|hover  CONTROLLER=cascade|monolithic  RUN_MODE=realtime|lockstep
#   DURATION=seconds (default: the scenario's)  DISTURBANCE=sigma in rad/s^2  SEED=n
#   PLANT_FMU=/fmus/NAME.fmu with FMU_DIR=folder holding it (default ./fmus): swap the plant without
#     rebuilding (make one with: quadcascade fmu build --variant motorlag_gyro -o fmus/variant.fmu)
#   GCS=udpout:host.docker.internal:14550  forward telemetry to a ground station on the host
#   RESULTS_DIR=folder for the results (default ./results)
#   QC_USER=uid:gid  run as this user (default root), e.g. QC_USER=$(id -u):$(id -g) for your own files
#   BASE_IMAGE=...   base image for the build (default python:3.11-slim-bookworm; see docker/README.md)
#   INJECT_LOSS=P  INJECT_DELAY_MS=MS  every receiver drops (seeded by SEED) / delays its inputs
#   SECRETS_DIR=folder  the deployment's credentials (default: the qc-secrets volume, docs/security.md)
#   GCS_KEY_FILE=/secrets/gcs.key  sign the ground-station link (a key file in the secrets folder)
#   QC_INSECURE=1  no MAVLink signing, no Zenoh authentication: for debugging only
#
# Security is on by default (docs/security.md): on its first start the bridge makes a fresh
# set of credentials (`quadcascade secrets init /secrets --keep`) in the qc-secrets volume, which
# the other services mount read-only; they wait until it is complete (/secrets/READY).
# `docker-compose down -v` deletes the set. Nothing is baked into the image. With QC_USER, give
# SECRETS_DIR=./folder made beforehand with `quadcascade secrets init ./folder`.
#
# Faults by hand (the same as `quadcascade run --inject`, docs/verdicts.md), e.g. the flight
# controller dying mid-flight: the plant cuts the motors after [sim] command_timeout and the
# bridge's exit code is the verdict's (11 = failsafe):
#   docker-compose up -d && sleep 8 && docker-compose kill attitude
#   docker wait $(docker-compose ps -q bridge)          # prints 11
#   docker-compose stop position / docker-compose start position   (stage lost, then back)
#   docker-compose kill -s SIGSTOP position; sleep 2; docker-compose kill -s SIGCONT position
#
# Docker has no multicast: every endpoint is explicit and uses the service names.

x-service: &service
  image: quadcascade:latest
  build:
    context: .
    args:
      BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}
  user: ${QC_USER:-root}
  init: true
  environment: &environment
    SCENARIO: ${SCENARIO:-step}
    CONTROLLER: ${CONTROLLER:-cascade}
    RUN_MODE: ${RUN_MODE:-realtime}
    DURATION: ${DURATION:-}
    DISTURBANCE: ${DISTURBANCE:-0}
    SEED: ${SEED:-0}
    PEER_TIMEOUT: ${PEER_TIMEOUT:-30}
    RESULTS: /results
    QUADCASCADE_LOG_DIR: /results/logs
    XDG_CACHE_HOME: /tmp/cache
    LINGER: ${LINGER:-30}
    INJECT_LOSS: ${INJECT_LOSS:-0}
    INJECT_DELAY_MS: ${INJECT_DELAY_MS:-0}
    QC_MAVLINK_KEY_FILE: /secrets/mavlink.key
    QC_INSECURE: ${QC_INSECURE:-}
  volumes:
    - ${RESULTS_DIR:-./results}:/results
    - ${SECRETS_DIR:-qc-secrets}:/secrets:ro
  networks:
    - cosim

services:
  bridge:
    <<: *service
    environment:
      <<: *environment
      LINGER: "0"
      GCS: ${GCS:-}
      QC_GCS_KEY_FILE: ${GCS_KEY_FILE:-}
      QC_ZENOH_CONFIG: /secrets/zenoh/bridge.json5
    volumes:
      - ${RESULTS_DIR:-./results}:/results
      - ${SECRETS_DIR:-qc-secrets}:/secrets
    extra_hosts:
      - "host.docker.internal:host-gateway"
    command:
      - sh
      - -c
      - >-
        quadcascade secrets init /secrets --keep >/dev/null &&
        exec quadcascade bridge --mode router --listen tcp/0.0.0.0:7447
        --mavlink-listen udpin:0.0.0.0:14562

  position:
    <<: *service
    depends_on:
      - bridge
    environment:
      <<: *environment
      QC_ZENOH_CONFIG: /secrets/zenoh/position.json5
    command: ["sh", "-c", "until [ -f /secrets/READY ]; do sleep 0.2; done; exec quadcascade position --mode client --connect tcp/bridge:7447"]

  attitude:
    <<: *service
    depends_on:
      - bridge
    environment:
      <<: *environment
      QC_ZENOH_CONFIG: /secrets/zenoh/attitude.json5
    command:
      - sh
      - -c
      - >-
        until [ -f /secrets/READY ]; do sleep 0.2; done; exec quadcascade attitude --mode client --connect tcp/bridge:7447
        --mavlink-listen udpin:0.0.0.0:14561 --mavlink-plant udpout:plant:14560

  plant:
    <<: *service
    depends_on:
      - bridge
      - attitude
      - position
    environment:
      <<: *environment
      PLANT_FMU: ${PLANT_FMU:-builtin}
    volumes:
      - ${RESULTS_DIR:-./results}:/results
      - ${SECRETS_DIR:-qc-secrets}:/secrets:ro
      - ${FMU_DIR:-./fmus}:/fmus:ro
    command:
      - sh
      - -c
      - >-
        until [ -f /secrets/READY ]; do sleep 0.2; done; exec quadcascade plant --mavlink-listen udpin:0.0.0.0:14560
        --mavlink-attitude udpout:attitude:14561 --mavlink-telemetry udpout:bridge:14562

  # Profile "dask" (optional; never started without --profile dask): the paper's suite on a Dask
  # cluster of this image -- a scheduler, N single-threaded workers and the suite's client
  # (docs/paper.md). Name the services, or `up` starts the co-simulation above as well:
  #   docker-compose --profile dask up --scale worker=4 --exit-code-from paper scheduler worker paper
  #   PAPER_ARGS=--quick docker-compose --profile dask up --exit-code-from paper scheduler worker paper
  # Figures, report and the resumable result store land in ${RESULTS_DIR:-./results}/paper.
  # The scheduler also listens on the host's ${DASK_PORT:-8786}: workers elsewhere may join.
  scheduler:
    <<: *service
    profiles: ["dask"]
    ports:
      - "${DASK_PORT:-8786}:8786"
    command: dask scheduler --port 8786 --no-dashboard

  worker:
    <<: *service
    profiles: ["dask"]
    depends_on:
      - scheduler
    command: dask worker tcp://scheduler:8786 --nthreads 1 --no-dashboard

  paper:
    <<: *service
    profiles: ["dask"]
    depends_on:
      - scheduler
      - worker
    command: quadcascade paper --scheduler tcp://scheduler:8786 --out /results/paper ${PAPER_ARGS:-}

networks:
  cosim: {}

volumes:
  qc-secrets: {}
