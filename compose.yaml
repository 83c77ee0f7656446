# The one description of the stack's topology. Docker Compose runs it in containers;
# `qddhand run` runs the same services as local processes (it reads this file).
# Select the scenario / clock / hand with environment variables, e.g.
#   QDD_SCENARIO=hold QDD_CLOCK=lockstep docker compose up
#
# `docker compose up` runs one scenario end to end and returns when the run is over:
# physics, foc0, foc1, coordinator and recorder exit 0 at the end of a lockstep run; the
# router has `attach: false`, so `up` does not wait for it (it keeps running, detached,
# until `docker compose down`). Add `--abort-on-container-failure` to stop everything as
# soon as one service fails (exit code: that service's). The verdict is in the recording
# (./recordings, or QDD_RECORDINGS): `qddhand info FILE`.
# Recordings are written as ${QDD_UID}:${QDD_GID}; pass your own ids so the files are yours:
#   mkdir -p recordings && QDD_UID=$(id -u) QDD_GID=$(id -g) docker compose up
# Watch it live: add `--profile view` and open ws://127.0.0.1:8765 (QDD_VIEW_PORT) in Foxglove.
#
# This file is the two-finger, one-hand stack. For another finger count or several hands on
# this one router, generate the expanded file (foc/board services copied from foc1/board1,
# one copy NAME-ID of every service but the router per hand) and run that instead:
#   qddhand compose --fingers 3 --hands 2 -o compose.hands.yaml
#   QDD_SCENARIO=press3 docker compose -f compose.hands.yaml up
# (`qddhand run --hands 2` starts the same services locally; docs/how-to/several-hands-and-fingers.md.)
name: qddhand

x-env: &env
  QDD_HAND_ID: ${QDD_HAND_ID:-h0}
  QDD_SCENARIO: ${QDD_SCENARIO:-press}
  QDD_CLOCK: ${QDD_CLOCK:-lockstep}
  QDD_STAMP_CLOCK: ${QDD_STAMP_CLOCK:-monotonic}
  QDD_SEED: ${QDD_SEED:-0}
  QDD_SET: ${QDD_SET:-}
  QDD_CONNECT: tcp/127.0.0.1:${QDD_PORT:-7447}
  QDD_RECORD: ${QDD_RECORD:-true}
  QDD_RECORD_DIR: /recordings
  QDD_RECORD_PATH: ${QDD_RECORD_PATH:-}
  QDD_SPLIT_SIZE_MB: ${QDD_SPLIT_SIZE_MB:-0} # > 0: a split recording, a directory of files (recorder)
  QDD_SPLIT_DURATION_S: ${QDD_SPLIT_DURATION_S:-0} # > 0: a file per this much session time
  QDD_LOG_LEVEL: ${QDD_LOG_LEVEL:-info}
  QDD_VIEW_PORT: ${QDD_VIEW_PORT:-8765}
  QDD_SERIAL_BOARDS: ${QDD_SERIAL_BOARDS:-false}
  QDD_ROUTER_LINKS: ${QDD_ROUTER_LINKS:-} # router: other routers to link to (docs/deployment.md)
  QDD_GRAPH: ${QDD_GRAPH:-} # the graph as JSON (`qddhand graph --json`); empty: this file's
  QDD_RT_PRIORITY: ${QDD_RT_PRIORITY:-} # loops' SCHED_FIFO priority; empty: 50 in realtime

# Healthchecks run `qddhand health NAME` inside the container: it opens its own Zenoh
# session (QDD_CONNECT, QDD_HAND_ID from the environment above) and passes only when NAME's
# liveliness token is there and NAME published a health message (its loop runs).
x-health: &health
  interval: 5s
  timeout: 5s
  retries: 3
  start_period: 30s

x-service: &service
  image: ${QDD_IMAGE:-qddhand:latest}
  network_mode: host # loopback Zenoh, no bridge network (see docs/design.md §7)
  init: true # tini as PID 1 forwards SIGTERM; every service stops cleanly within 1 s
  environment: *env
  stop_grace_period: 3s
  # Realtime loops ask for SCHED_FIFO; the image's user may not by default (one log line
  # each, normal scheduling). To grant it, merge an override that sets, per loop service,
  # `ulimits: { rtprio: 99, memlock: -1 }` (docs/how-to/run-realtime.md).
  # A lockstep run cannot resume with one participant restarted: a failed service stays
  # failed (the others end on its lost liveliness), and the run is started again as a whole.
  restart: "no"

services:
  router:
    <<: *service
    # Built once here; every other service uses the same image. BASE_IMAGE: any image with
    # Python 3.11 and its venv module; .wheelhouse/ (wheels) makes the build offline.
    build:
      context: .
      network: host
      args:
        BASE_IMAGE: ${QDD_BASE_IMAGE:-python:3.11-slim-bookworm}
    command: ["qddhand", "service", "router"]
    healthcheck:
      test: ["CMD", "qddhand", "health", "router", "--timeout", "2"]
      interval: 1s
      timeout: 4s
      retries: 20
      start_period: 1s
    restart: unless-stopped
    attach: false

  recorder:
    <<: *service
    x-qddhand: { records: true, sched: background }
    command: ["qddhand", "service", "recorder"]
    user: "${QDD_UID:-1000}:${QDD_GID:-1000}"
    volumes:
      - ${QDD_RECORDINGS:-./recordings}:/recordings
    healthcheck:
      <<: *health
      test: ["CMD", "qddhand", "health", "recorder"]
    depends_on:
      router: { condition: service_healthy }

  physics:
    <<: *service
    x-qddhand:
      barrier: true
      clock: true
      inputs:
        finger/*/encoder/**: encoder # each board's report: the torque it applies over the tick
        finger/*/board: { type: encoder, optional: true } # --serial-boards: the emulated boards'
      outputs:
        rotor: { type: rotor, lead: 1 } # published at step k for tick k + 1: it is the clock
        truth: truth
        verdict: verdict
    command: ["qddhand", "service", "physics"]
    healthcheck:
      <<: *health
      test: ["CMD", "qddhand", "health", "physics"]
    depends_on:
      router: { condition: service_healthy }

  foc0:
    <<: *service
    x-qddhand:
      finger: 0
      barrier: true
      inputs:
        rotor: rotor
        finger/{finger}/command: { type: command, lag: 1 }
      outputs:
        finger/{finger}/encoder: encoder
        finger/{finger}/encoder/between: encoder # lockstep: the ticks the coordinator skips
    # --serial PORT: the bridge to finger 0's board on that port (empty: simulated in-process)
    command: ["qddhand", "service", "foc", "--finger", "0", "--serial", "${QDD_SERIAL0:-}"]
    healthcheck:
      <<: *health
      test: ["CMD", "qddhand", "health", "foc0"]
    depends_on:
      router: { condition: service_healthy }

  foc1:
    <<: *service
    x-qddhand:
      finger: 1
      barrier: true
      inputs:
        rotor: rotor
        finger/{finger}/command: { type: command, lag: 1 }
      outputs:
        finger/{finger}/encoder: encoder
        finger/{finger}/encoder/between: encoder # lockstep: the ticks the coordinator skips
    # --serial PORT: the bridge to finger 1's board on that port (empty: simulated in-process)
    command: ["qddhand", "service", "foc", "--finger", "1", "--serial", "${QDD_SERIAL1:-}"]
    healthcheck:
      <<: *health
      test: ["CMD", "qddhand", "health", "foc1"]
    depends_on:
      router: { condition: service_healthy }

  coordinator:
    <<: *service
    x-qddhand:
      barrier: true
      inputs:
        finger/*/encoder: encoder
      outputs:
        finger/*/command: command
        coordinator/state: state
      serves: [control]
    command: ["qddhand", "service", "coordinator"]
    healthcheck:
      <<: *health
      test: ["CMD", "qddhand", "health", "coordinator"]
    depends_on:
      router: { condition: service_healthy }

  # Optional (profile `view`): the live Foxglove bridge, read-only. It publishes nothing, not
  # even health, so it has no healthcheck; like the router it is not attached, so `up` still
  # returns when the run is over (it serves until `docker compose down`).
  viewer:
    <<: *service
    x-qddhand: { sched: background, health: false }
    profiles: [view]
    command: ["qddhand", "service", "viewer"]
    attach: false
    depends_on:
      router: { condition: service_healthy }

  # Optional (profile `serial`, what `qddhand run --serial-boards` adds): each finger's board
  # emulated behind a pseudo-terminal linked at QDD_SERIALn (`qddhand board-emulator`), its
  # foc the bridge to it over that line (QDD_SERIALn, QDD_SERIAL_BOARDS=true, realtime). The
  # launcher starts a service with x-ready-file first and waits for the file. Local
  # processes only: a container's pseudo-terminals are its own (on the real hand, map the
  # board's device into foc's container instead: docs/how-to/the-real-hand.md).
  board0:
    <<: *service
    x-qddhand:
      finger: 0
      barrier: true
      inputs:
        rotor: rotor
      outputs:
        finger/{finger}/board: encoder
    profiles: [serial]
    command: ["qddhand", "service", "board", "--finger", "0", "--serial", "${QDD_SERIAL0:-/tmp/qddhand-board0}"]
    x-ready-file: ${QDD_SERIAL0:-/tmp/qddhand-board0}
    healthcheck:
      <<: *health
      test: ["CMD", "qddhand", "health", "board0"]
    depends_on:
      router: { condition: service_healthy }

  board1:
    <<: *service
    x-qddhand:
      finger: 1
      barrier: true
      inputs:
        rotor: rotor
      outputs:
        finger/{finger}/board: encoder
    profiles: [serial]
    command: ["qddhand", "service", "board", "--finger", "1", "--serial", "${QDD_SERIAL1:-/tmp/qddhand-board1}"]
    x-ready-file: ${QDD_SERIAL1:-/tmp/qddhand-board1}
    healthcheck:
      <<: *health
      test: ["CMD", "qddhand", "health", "board1"]
    depends_on:
      router: { condition: service_healthy }
