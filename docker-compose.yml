# quadcascade: the distributed co-simulation in four containers on a private network.
#
#   export QC_UID=$(id -u) QC_GID=$(id -g)        # the services run as you (or put both in .env)
#   docker-compose up -d && docker wait $(docker-compose ps -q bridge)      # prints the run's exit code
#   docker-compose down                          # (docker compose ... works the same)
#
# flies the scenario in realtime mode; metrics (metrics.json), trajectory, plot and the services'
# logs land in ./results, owned by QC_UID:QC_GID. The bridge records the run and exits when it is
# over; its exit code is the run's verdict (0 ok, 11 failsafe ... docs/verdicts.md). The other
# services stay up LINGER = 30 s after the run, so that the bridge can collect their figures, then
# exit. `docker-compose logs -f` follows the services; a plain foreground `docker-compose up` works
# too. (Not `up --exit-code-from bridge`: the one-shot init and check services exit first, and that
# would stop every service.)
#
# The image: docker/build.sh (registry-free: base image, wheelhouse, deps image, then this file's
# build); after that `docker-compose build` rebuilds it alone (only the "init" service has `build:`,
# every other service runs the same image and never pulls it; there is no registry).
#
# Start order (healthchecks, both compose implementations): init (root with CHOWN, DAC_OVERRIDE and
# FOWNER only: makes ./results and hands it, the secrets and the compile cache to QC_UID:QC_GID) ->
# check (`quadcascade fmu check` of PLANT_FMU and PLANT_MAP; nothing for the built-in plant) ->
# bridge (healthy: Zenoh router listening for TLS on 7447 and MAVLink socket open) -> position and
# attitude (healthy: session and sockets open) -> plant. A bad FMU or mapping stops `up` before any
# co-simulation service starts; its one-line reason: `docker-compose logs check` (1.29's `up` names
# only the dependent service and the container's id).
#
# Hardened: every service but init runs as QC_UID:QC_GID (default 1000:1000; init refuses the
# default when the project folder belongs to another non-root user), with cap_drop ALL,
# no-new-privileges, a read-only root file system and a tmpfs /tmp (exec: the compiled solvers
# and plant are loaded from there or from the qc-cache volume). CPU under contention: plant and
# attitude (the 2 ms loop) get cpu_shares 4096, position and bridge 2048, against a process's 1024
# (docker-compose 1.29 and compose v2 both pass it to the engine; deploy.resources.reservations.cpus
# has no engine equivalent outside Swarm). These weights count against the host's other work only
# where the containers' cgroups sit beside it: with Docker's cgroupfs driver on cgroup v1 they sit
# in /docker, which weighs all of them together like ONE process; QC_CGROUP_PARENT=/ puts them at
# the top level (docs/realtime.md, "Containers on a shared host"; each realtime service says at
# start-up when its group is capped so).
#
# Settings (environment or an .env file next to this file):
#   QC_UID, QC_GID  the user the services run as (default 1000:1000): export QC_UID=$(id -u) QC_GID=$(id -g)
#     (0, e.g. exported as root: the services run as root, and init warns in one line)
#   SCENARIO=step|rectangle|hover  CONTROLLER=cascade|monolithic  RUN_MODE=realtime|lockstep
#   DURATION=seconds (default: the scenario's)  DISTURBANCE=sigma in rad/s^2  SEED=n
#   WIRE=exact|standard  MAVLink between plant and flight controller (standard: ODOMETRY and
#     HIL_ACTUATOR_CONTROLS only, float32)
#   PLANT_FMU=/fmus/NAME.fmu with FMU_DIR=host folder holding it (default ./fmus), mounted at /fmus:
#     swap the plant without rebuilding (make one with: quadcascade fmu build --variant motorlag_gyro
#     -o fmus/variant.fmu). The path is the one inside the container (/fmus/...), not the host's.
#   PLANT_MAP=/fmus/NAME.toml  the mapping of a foreign FMU's variables (docs/fmu.md), in FMU_DIR too
#   GCS=udpout:host.docker.internal:14550  forward telemetry to a ground station on the host
#     (the traffic comes from the docker bridge's address: listen on 0.0.0.0, not 127.0.0.1);
#     GCS=udpout:view:14550 to the live view (profile "view", below)
#   VIEW_PORT, VIEW_GRPC_PORT, VIEW_LINGER, QC_VIEW_IMAGE  the live view's (profile "view", below)
#   RESULTS_DIR=folder for the results (default ./results)
#   QC_IMAGE=name:tag  the image every service runs (default quadcascade:latest; init builds it if missing)
#   DEPS_IMAGE=..., BASE_IMAGE=...  what `docker-compose build` starts from (default quadcascade-deps:latest
#     and quadcascade-base:bookworm, made by docker/build.sh; with a registry, build with
#     BASE_IMAGE=python:3.11-slim-bookworm docker/build.sh and keep BASE_IMAGE set for compose builds)
#   INJECT_LOSS=P  INJECT_DELAY_MS=MS  every receiver drops (seeded by SEED) / delays its inputs
#   SECRETS_DIR=folder  the deployment's credentials (default: the qc-secrets volume, docs/security.md)
#   GCS_KEY_FILE=/secrets/gcs.key  sign the ground-station link (a key file in the secrets folder)
#   GCS_TRUST=172.17.0.1           let these addresses (comma-separated IP or IP:PORT) steer unsigned
#   QC_INSECURE=1  no MAVLink signing, Zenoh over plain tcp instead of TLS: for debugging only
#   QC_CGROUP_PARENT=/  the services' cgroups beside the host's processes, each with its own CPU weight
#     (cgroupfs driver; with the systemd driver a slice, e.g. qc.slice; default: Docker's)
#
# Security is on by default (docs/security.md): on its first start the bridge makes a fresh
# set of credentials (`quadcascade secrets init /secrets --keep`: MAVLink key, Zenoh passwords,
# a CA and a TLS certificate per service) in the qc-secrets volume, which the other services
# mount read-only and use once the bridge is healthy. Zenoh runs over mutual TLS (the endpoints
# are tls/...; the router's certificate is valid for the name "bridge"); a volume made before TLS
# gets its certificates added by the same `--keep` on the next `up`. `docker-compose down -v`
# deletes the set (and the qc-cache volume of code compiled for a non-default config; the default
# config's solvers are built into the image). No secret is baked into the image.
# SECRETS_DIR=folder takes a set made beforehand with `quadcascade secrets init` (by default in
# ~/.config/quadcascade/secrets: outside the source tree, the build refuses a context holding credentials).
#
# Faults by hand (the same as `quadcascade run --inject`, docs/verdicts.md), e.g. the flight
# controller dying mid-flight: the plant cuts the motors after [sim] command_timeout and the
# bridge's exit code is the verdict's (11 = failsafe):
#   DURATION=20 docker-compose up -d && sleep 8 && docker-compose kill attitude
#   docker wait $(docker-compose ps -q bridge)          # prints 11 (18 on a starved host: host_overloaded)
#   DURATION=30 docker-compose up -d && sleep 8 && docker-compose stop position && sleep 2 \
#     && docker-compose start position                  # stage lost, then back: 0 (the restart takes 8-12 s)
#   docker-compose kill -s SIGSTOP position; sleep 2; docker-compose kill -s SIGCONT position
#
# Docker has no multicast: every endpoint is explicit and uses the service names.

x-hardened: &hardened
  image: ${QC_IMAGE:-quadcascade:latest}
  user: "${QC_UID:-1000}:${QC_GID:-1000}"
  init: true
  read_only: true
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  tmpfs:
    - /tmp:exec,mode=1777,size=1g

x-environment: &environment
  SCENARIO: ${SCENARIO:-step}
  CONTROLLER: ${CONTROLLER:-cascade}
  RUN_MODE: ${RUN_MODE:-realtime}
  DURATION: ${DURATION:-}
  DISTURBANCE: ${DISTURBANCE:-0}
  SEED: ${SEED:-0}
  WIRE: ${WIRE:-exact}
  PEER_TIMEOUT: ${PEER_TIMEOUT:-30}
  RESULTS: /results
  QUADCASCADE_LOG_DIR: /results/logs
  HOME: /tmp
  XDG_CACHE_HOME: /cache
  MPLCONFIGDIR: /tmp/matplotlib
  QC_READY_FILE: /tmp/qc-ready
  LINGER: ${LINGER:-30}
  INJECT_LOSS: ${INJECT_LOSS:-0}
  INJECT_DELAY_MS: ${INJECT_DELAY_MS:-0}
  QC_MAVLINK_KEY_FILE: /secrets/mavlink.key
  QC_INSECURE: ${QC_INSECURE:-}

# a service's sockets and session are open (foundation/service.py: ready() writes QC_READY_FILE)
x-ready: &ready
  test: ["CMD", "test", "-f", "/tmp/qc-ready"]
  interval: 1s
  timeout: 5s
  retries: 5
  start_period: 300s

x-service: &service
  <<: *hardened
  cgroup_parent: ${QC_CGROUP_PARENT:-}
  pull_policy: never  # built by the "init" service (compose v2; docker-compose 1.29 builds init first)
  environment:
    <<: *environment
  volumes:
    - ${RESULTS_DIR:-./results}:/results
    - ${SECRETS_DIR:-qc-secrets}:/secrets:ro
    - qc-cache:/cache
  networks:
    - cosim
  healthcheck: *ready

services:
  # One-shot, root: the mounts to QC_UID:QC_GID. The only service with `build:`.
  init:
    <<: *hardened
    build:
      context: .
      args:
        DEPS_IMAGE: ${DEPS_IMAGE:-quadcascade-deps:latest}
        BASE_IMAGE: ${BASE_IMAGE:-quadcascade-base:bookworm}
    user: "0:0"
    cap_add: [CHOWN, DAC_OVERRIDE, FOWNER]
    network_mode: none
    environment:
      QC_UID: ${QC_UID:-1000}
      QC_GID: ${QC_GID:-1000}
      QC_UID_GIVEN: ${QC_UID:-}
    volumes:
      - ${RESULTS_DIR:-./results}:/results
      - ${SECRETS_DIR:-qc-secrets}:/secrets
      - qc-cache:/cache
      - .:/project:ro
    command: ["qc-compose-init", "owners"]

  # One-shot: the FMU and its mapping, before any co-simulation service starts.
  check:
    <<: *hardened
    pull_policy: never
    network_mode: none
    depends_on:
      init: {condition: service_completed_successfully}
    environment:
      <<: *environment
      PLANT_FMU: ${PLANT_FMU:-builtin}
      PLANT_MAP: ${PLANT_MAP:-}
      QC_FMU_HOST_DIR: ${FMU_DIR:-./fmus}
    volumes:
      - qc-cache:/cache
      - ${FMU_DIR:-./fmus}:/fmus:ro
    command: ["qc-compose-init", "check"]

  bridge:
    <<: *service
    depends_on:
      init: {condition: service_completed_successfully}
      check: {condition: service_completed_successfully}
    environment:
      <<: *environment
      LINGER: "0"
      GCS: ${GCS:-}
      QC_GCS_KEY_FILE: ${GCS_KEY_FILE:-}
      QC_GCS_TRUST: ${GCS_TRUST:-}
      QC_ZENOH_CONFIG: /secrets/zenoh/bridge.json5
    cpu_shares: 2048
    volumes:
      - ${RESULTS_DIR:-./results}:/results
      - ${SECRETS_DIR:-qc-secrets}:/secrets
      - qc-cache:/cache
    extra_hosts:
      - "host.docker.internal:host-gateway"
    healthcheck:
      <<: *ready
      # ready: written once the router listens (zenoh.open returns only then). No TCP probe of
      # 7447: a connection closed before the TLS handshake is a refused session in the bridge's count
      test: ["CMD", "test", "-f", "/tmp/qc-ready"]
    command:
      - sh
      - -c
      - >-
        quadcascade secrets init /secrets --keep >/dev/null &&
        exec quadcascade bridge --mode router --listen tls/0.0.0.0:7447
        --mavlink-listen udpin:0.0.0.0:14562

  position:
    <<: *service
    depends_on:
      bridge: {condition: service_healthy}
    environment:
      <<: *environment
      QC_ZENOH_CONFIG: /secrets/zenoh/position.json5
    cpu_shares: 2048
    command: ["quadcascade", "position", "--mode", "client", "--connect", "tls/bridge:7447"]

  attitude:
    <<: *service
    depends_on:
      bridge: {condition: service_healthy}
    cpu_shares: 4096
    environment:
      <<: *environment
      QC_ZENOH_CONFIG: /secrets/zenoh/attitude.json5
    command: ["quadcascade", "attitude", "--mode", "client", "--connect", "tls/bridge:7447",
              "--mavlink-listen", "udpin:0.0.0.0:14561", "--mavlink-plant", "udpout:plant:14560"]

  plant:
    <<: *service
    depends_on:
      bridge: {condition: service_healthy}
      attitude: {condition: service_healthy}
      position: {condition: service_healthy}
    cpu_shares: 4096
    environment:
      <<: *environment
      PLANT_FMU: ${PLANT_FMU:-builtin}
      PLANT_MAP: ${PLANT_MAP:-}
      QC_FMU_HOST_DIR: ${FMU_DIR:-./fmus}
    volumes:
      - ${RESULTS_DIR:-./results}:/results
      - ${SECRETS_DIR:-qc-secrets}:/secrets:ro
      - qc-cache:/cache
      - ${FMU_DIR:-./fmus}:/fmus:ro
    command: ["quadcascade", "plant", "--mavlink-listen", "udpin:0.0.0.0:14560",
              "--mavlink-attitude", "udpout:attitude:14561", "--mavlink-telemetry", "udpout:bridge:14562"]

  # Profile "view" (optional; never started without --profile view): the live view in the browser
  # (docs/view.md), Rerun's web viewer fed by the bridge's ground-station stream and by Zenoh as the
  # read-only observer. Its image is this one plus Rerun (docker/build.sh --view makes it; some 700 MB
  # more, so the flight services' image does not carry it). Point the bridge's stream at it:
  #   GCS=udpout:view:14550 docker-compose --profile view up -d     then open http://127.0.0.1:9090
  # (the URL with the relay's address is in `docker-compose logs view`). Both ports are published on
  # 127.0.0.1 only, the same number inside and out (VIEW_PORT, VIEW_GRPC_PORT). It writes
  # flight.rrd beside metrics.json, shows the records and the verdict once the bridge has written
  # them, and stays VIEW_LINGER s (default 300) for the browser; `docker-compose down` ends it.
  # No flight service waits for it: it starts beside the bridge (its servers come up while the stages
  # start; it waits for the credentials the bridge makes, then joins the router), so that it is there
  # when the plant's clock starts; it weighs one process on the CPU (cpu_shares 1024, a quarter of the
  # 2 ms loop's services'; at 256 it took 18 s to start beside the stages at load 3-4 and missed the
  # first 13 s of the flight).
  view:
    <<: *service
    image: ${QC_VIEW_IMAGE:-quadcascade-view:latest}
    profiles: ["view"]
    depends_on:
      init: {condition: service_completed_successfully}
      check: {condition: service_completed_successfully}
    cpu_shares: 1024
    environment:
      <<: *environment
      QC_ZENOH_CONFIG: /secrets/zenoh/observer.json5
      LINGER: ${VIEW_LINGER:-300}
    ports:
      - "127.0.0.1:${VIEW_PORT:-9090}:${VIEW_PORT:-9090}"
      - "127.0.0.1:${VIEW_GRPC_PORT:-9876}:${VIEW_GRPC_PORT:-9876}"
    command: ["quadcascade", "view", "--bind", "0.0.0.0", "--host", "127.0.0.1",
              "--port", "${VIEW_PORT:-9090}", "--grpc-port", "${VIEW_GRPC_PORT:-9876}",
              "--gcs-listen", "udpin:0.0.0.0:14550", "--connect", "tls/bridge:7447"]

  # Profile "dask" (optional; never started without --profile dask): the paper's suite on a Dask
  # cluster of this image -- a scheduler, N single-threaded workers and the suite's client
  # (docs/paper.md). Name the services, or `up` starts the co-simulation above as well:
  #   docker-compose --profile dask up --scale worker=4 --exit-code-from paper scheduler worker paper
  #   PAPER_ARGS=--quick docker-compose --profile dask up --exit-code-from paper scheduler worker paper
  # (--exit-code-from is right here: naming the services leaves init unattached.)
  # Figures, report and the resumable result store land in ${RESULTS_DIR:-./results}/paper.
  # The scheduler also listens on the host's ${DASK_PORT:-8786}: workers elsewhere may join.
  scheduler:
    <<: *service
    profiles: ["dask"]
    depends_on:
      init: {condition: service_completed_successfully}
    healthcheck:
      <<: *ready
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8786"]
    ports:
      - "${DASK_PORT:-8786}:8786"
    command: dask scheduler --port 8786 --no-dashboard

  worker:
    <<: *service
    profiles: ["dask"]
    depends_on:
      scheduler: {condition: service_healthy}
    healthcheck:
      disable: true
    command: dask worker tcp://scheduler:8786 --nthreads 1 --no-dashboard

  paper:
    <<: *service
    profiles: ["dask"]
    depends_on:
      scheduler: {condition: service_healthy}
      worker: {condition: service_started}
    healthcheck:
      disable: true
    command: quadcascade paper --scheduler tcp://scheduler:8786 --out /results/paper ${PAPER_ARGS:-}

networks:
  cosim: {}

volumes:
  qc-secrets: {}
  qc-cache: {}
