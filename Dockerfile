# The image of every service of compose.yaml (router, physics, foc0/foc1, coordinator,
# recorder): the qddhand package in a virtual environment, run as a non-root user.
#
# With internet:  docker build -t qddhand:latest .        (or: docker compose build)
# Offline:        docker build -t qddhand:latest --network host \
#                   --build-arg BASE_IMAGE=<a local Debian/Python 3.11 image> .
#   with .wheelhouse/ in the build context holding wheels of every dependency and of the
#   build backend (setuptools): it is used automatically (--build-arg WHEELHOUSE=wheelhouse
#   picks ./wheelhouse/ instead). scripts/docker-e2e makes both and builds this way.
#
# BASE_IMAGE needs python3 (3.11, as pyproject.toml requires) with the venv module
# (ensurepip); both stages use it, so the venv's interpreter is the one it was built for.
# No `# syntax=` line on purpose: it would make BuildKit fetch a frontend image.
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS build
# A directory of wheels inside the build context (.dockerignore lets in .wheelhouse/ and
# wheelhouse/). When it holds wheels, pip installs from it alone (--no-index); when it is
# absent (the glob below then matches nothing) pip uses the index as usual.
ARG WHEELHOUSE=.wheelhouse
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PIP_ROOT_USER_ACTION=ignore
RUN python3 -m venv /opt/qddhand
# Layer 1: the dependencies at the lock's versions (constraints.txt), rebuilt only when
# pyproject.toml, the lock or the wheels change.
COPY pyproject.toml constraints.txt ${WHEELHOUSE}* /deps/
RUN set -eu; cd /deps; \
    python3 -c 'import tomllib; \
print("\n".join(tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]))' \
        > requirements.txt; \
    if ls ./*.whl >/dev/null 2>&1; then \
        echo "offline install from the wheelhouse ($(ls ./*.whl | wc -l) wheels)"; \
        echo "--no-index --find-links /deps" > pip-args; \
    else : > pip-args; fi; \
    /opt/qddhand/bin/pip install $(cat pip-args) -r requirements.txt -c constraints.txt
# Layer 2: the project itself, non-editable. Only the package sources (no tests,
# recordings, logs, keys or certificates: see also .dockerignore).
COPY pyproject.toml README.md /src/
# The world is built procedurally (services/physics/bodies.py): pybullet's example assets
# (pybullet_data, ~145 MB), gym envs and EGL renderer plugin are not needed at run time.
ARG PRUNE_PYBULLET_EXTRAS=true
COPY proto /src/proto
COPY hand_model /src/hand_model
COPY services /src/services
COPY recorder /src/recorder
COPY scenarios /src/scenarios
COPY qddhand /src/qddhand
COPY compose.yaml /src/compose.yaml
# The graph the services run in when QDD_GRAPH is empty (docs/graph.md): the topology the
# image was built with (QDD_COMPOSE).
COPY compose.yaml /opt/qddhand/compose.yaml
RUN set -eu; \
    /opt/qddhand/bin/pip install --no-deps $(cat /deps/pip-args) /src; \
    /opt/qddhand/bin/pip check; \
    /opt/qddhand/bin/pip uninstall -y -q pip setuptools wheel 2>/dev/null || true; \
    if [ "$PRUNE_PYBULLET_EXTRAS" = true ]; then \
        sp=$(/opt/qddhand/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])'); \
        rm -rf "$sp"/pybullet_data "$sp"/pybullet_envs "$sp"/pybullet_robots \
               "$sp"/pybullet_utils/examples "$sp"/eglRenderer*.so; \
    fi; \
    cd /; /opt/qddhand/bin/python -c 'from importlib import resources as r; \
assert r.files("qddhand.services.zenoh").joinpath("router.json5").is_file(); \
assert r.files("qddhand.services.zenoh").joinpath("client.json5").is_file(); \
assert r.files("qddhand.scenarios").joinpath("press.toml").is_file(); \
import qddhand.cli, qddhand.recorder.service, qddhand.services.physics.service'; \
    /opt/qddhand/bin/qddhand scenarios

FROM ${BASE_IMAGE}
ARG QDD_USER_ID=10001
RUN set -eu; \
    if command -v useradd >/dev/null; then \
        groupadd --gid "$QDD_USER_ID" qdd; \
        useradd --uid "$QDD_USER_ID" --gid qdd --home-dir /home/qdd --create-home \
            --shell /usr/sbin/nologin qdd; \
    else \
        echo "qdd:x:$QDD_USER_ID:$QDD_USER_ID::/home/qdd:/usr/sbin/nologin" >> /etc/passwd; \
        echo "qdd:x:$QDD_USER_ID:" >> /etc/group; \
        mkdir -p /home/qdd; chown "$QDD_USER_ID:$QDD_USER_ID" /home/qdd; \
    fi; \
    mkdir -p /recordings; chown "$QDD_USER_ID:$QDD_USER_ID" /recordings
COPY --from=build /opt/qddhand /opt/qddhand
# MPLCONFIGDIR: compose may run a service under the host user's uid (no home directory).
ENV PATH=/opt/qddhand/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    LANG=C.UTF-8 \
    MPLCONFIGDIR=/tmp/matplotlib \
    QDD_COMPOSE=/opt/qddhand/compose.yaml \
    QDD_RECORD_DIR=/recordings
# numeric, so that runAsNonRoot-style checks can verify it
USER ${QDD_USER_ID}:${QDD_USER_ID}
WORKDIR /home/qdd
LABEL org.opencontainers.image.title="qddhand" \
      org.opencontainers.image.description="Zenoh control middleware of the QDD robotic hand" \
      org.opencontainers.image.licenses="Apache-2.0"
# Every service is `qddhand service NAME` (see compose.yaml); run with an init (init: true).
CMD ["qddhand", "--help"]
