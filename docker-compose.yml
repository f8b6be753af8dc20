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
  volumes:
    - ${RESULTS_DIR:-./results}:/results
  networks:
    - cosim

services:
  bridge:
    <<: *service
    environment:
      <<: *environment
      LINGER: "0"
      GCS: ${GCS:-}
    extra_hosts:
      - "host.docker.internal:host-gateway"
    command: >-
      quadcascade bridge --mode router --listen tcp/0.0.0.0:7447
      --mavlink-listen udpin:0.0.0.0:14562

  position:
    <<: *service
    depends_on:
      - bridge
    command: quadcascade position --mode client --connect tcp/bridge:7447

  attitude:
    <<: *service
    depends_on:
      - bridge
    command: >-
      quadcascade attitude --mode client --connect tcp/bridge:7447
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
      - ${FMU_DIR:-./fmus}:/fmus:ro
    command: >-
      quadcascade plant --mavlink-listen udpin:0.0.0.0:14560
      --mavlink-attitude udpout:attitude:14561 --mavlink-telemetry udpout:bridge:14562

networks:
  cosim: {}
