# The secured profile for Docker Compose, on top of compose.yaml (the topology stays there):
#
#   qddhand certs init certs          # once: CA, and a certificate, key, password per identity
#   QDD_UID=$(id -u) QDD_GID=$(id -g) docker compose -f compose.yaml -f compose.secure.yaml up
#
# Every link is TLS; every service is a client of the router and authenticates as itself
# (QDD_AUTH: mtls, the default, or userpass); the router enforces the default-deny ACL of
# services/shell/security/acl.py. Each container gets only its own key, certificate and password
# and the CA certificate, read-only; nothing secret is in the image. Services run as your
# uid/gid, so that they can read the keys `qddhand certs init` made readable by you only.
# QDD_CERTS_DIR: the credentials directory (default ./certs).
#
# Several hands, rights per hand: expand this overlay as compose.yaml (each hand's copy of
# a service authenticates as NAME.ID, with rights on hand/ID/ only; the router gets
# QDD_ACL_HANDS):
#   qddhand certs init certs --hands 2
#   qddhand compose --hands 2 -o compose.hands.yaml
#   qddhand compose --hands 2 --file compose.secure.yaml -o compose.hands.secure.yaml
#   docker compose -f compose.hands.yaml -f compose.hands.secure.yaml up

x-secure: &secure
  QDD_PROFILE: secure
  QDD_CERTS: /certs
  QDD_AUTH: ${QDD_AUTH:-mtls}

services:
  router:
    user: "${QDD_UID:-1000}:${QDD_GID:-1000}"
    environment: { <<: *secure, QDD_IDENTITY: router }
    volumes:
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/ca.crt", target: /certs/ca.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/router.crt", target: /certs/router.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/router.key", target: /certs/router.key, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/users.txt", target: /certs/users.txt, read_only: true, bind: { create_host_path: false } }
  recorder:
    user: "${QDD_UID:-1000}:${QDD_GID:-1000}"
    environment: { <<: *secure, QDD_IDENTITY: recorder }
    volumes:
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/ca.crt", target: /certs/ca.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/recorder.crt", target: /certs/recorder.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/recorder.key", target: /certs/recorder.key, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/recorder.password", target: /certs/recorder.password, read_only: true, bind: { create_host_path: false } }
  physics:
    user: "${QDD_UID:-1000}:${QDD_GID:-1000}"
    environment: { <<: *secure, QDD_IDENTITY: physics }
    volumes:
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/ca.crt", target: /certs/ca.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/physics.crt", target: /certs/physics.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/physics.key", target: /certs/physics.key, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/physics.password", target: /certs/physics.password, read_only: true, bind: { create_host_path: false } }
  foc0:
    user: "${QDD_UID:-1000}:${QDD_GID:-1000}"
    environment: { <<: *secure, QDD_IDENTITY: foc0 }
    volumes:
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/ca.crt", target: /certs/ca.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/foc0.crt", target: /certs/foc0.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/foc0.key", target: /certs/foc0.key, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/foc0.password", target: /certs/foc0.password, read_only: true, bind: { create_host_path: false } }
  foc1:
    user: "${QDD_UID:-1000}:${QDD_GID:-1000}"
    environment: { <<: *secure, QDD_IDENTITY: foc1 }
    volumes:
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/ca.crt", target: /certs/ca.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/foc1.crt", target: /certs/foc1.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/foc1.key", target: /certs/foc1.key, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/foc1.password", target: /certs/foc1.password, read_only: true, bind: { create_host_path: false } }
  coordinator:
    user: "${QDD_UID:-1000}:${QDD_GID:-1000}"
    environment: { <<: *secure, QDD_IDENTITY: coordinator }
    volumes:
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/ca.crt", target: /certs/ca.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/coordinator.crt", target: /certs/coordinator.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/coordinator.key", target: /certs/coordinator.key, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/coordinator.password", target: /certs/coordinator.password, read_only: true, bind: { create_host_path: false } }
  viewer:
    user: "${QDD_UID:-1000}:${QDD_GID:-1000}"
    environment: { <<: *secure, QDD_IDENTITY: viewer }
    volumes:
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/ca.crt", target: /certs/ca.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/viewer.crt", target: /certs/viewer.crt, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/viewer.key", target: /certs/viewer.key, read_only: true, bind: { create_host_path: false } }
      - { type: bind, source: "${QDD_CERTS_DIR:-./certs}/viewer.password", target: /certs/viewer.password, read_only: true, bind: { create_host_path: false } }
