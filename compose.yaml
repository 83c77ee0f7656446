# The one description of the stack's topology. Docker Compose runs it in containers;
# `qddhand run` runs the same services as local processes (it reads this file).
# Select the scenario / clock / hand with environment variables, e.g.
#   QDD_SCENARIO=hold QDD_CLOCK=lockstep docker compose up
name: qddhand

x-env: &env
  QDD_HAND_ID: ${QDD_HAND_ID:-h0}
  QDD_SCENARIO: ${QDD_SCENARIO:-press}
  QDD_CLOCK: ${QDD_CLOCK:-lockstep}
  QDD_SEED: ${QDD_SEED:-0}
  QDD_SET: ${QDD_SET:-}
  QDD_CONNECT: tcp/127.0.0.1:${QDD_PORT:-7447}
  QDD_RECORD: ${QDD_RECORD:-true}
  QDD_RECORD_DIR: /recordings
  QDD_RECORD_PATH: ${QDD_RECORD_PATH:-}
  QDD_LOG_LEVEL: ${QDD_LOG_LEVEL:-info}

x-service: &service
  image: ${QDD_IMAGE:-qddhand:latest}
  network_mode: host
  init: true
  environment: *env
  stop_grace_period: 3s

services:
  router:
    <<: *service
    command: ["qddhand", "service", "router"]
    healthcheck:
      test: ["CMD", "qddhand", "health", "router"]
      interval: 2s
      timeout: 5s
      retries: 10
      start_period: 2s
    restart: unless-stopped

  recorder:
    <<: *service
    command: ["qddhand", "service", "recorder"]
    user: "${QDD_UID:-1000}:${QDD_GID:-1000}"
    volumes:
      - ./recordings:/recordings
    depends_on:
      router: { condition: service_healthy }

  physics:
    <<: *service
    command: ["qddhand", "service", "physics"]
    depends_on:
      router: { condition: service_healthy }

  foc0:
    <<: *service
    command: ["qddhand", "service", "foc", "--finger", "0"]
    depends_on:
      router: { condition: service_healthy }

  foc1:
    <<: *service
    command: ["qddhand", "service", "foc", "--finger", "1"]
    depends_on:
      router: { condition: service_healthy }

  coordinator:
    <<: *service
    command: ["qddhand", "service", "coordinator"]
    depends_on:
      router: { condition: service_healthy }
