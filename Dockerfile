# One image for every Phalanx process role (leader, agents, netem, adversary, recorder, dashboard,
# Zenoh router); docker-compose.yml runs it once per role with a different command.
#
#   docker build -t phalanx .                                     # python:3.11-slim from a registry
#   docker build --build-arg BASE_IMAGE=phalanx-base:bookworm -t phalanx .   # a local base image
#
# Any Debian-like base with python3 >= 3.11 and its venv module works: tests/docker/build_base_image.sh
# makes one with debootstrap for machines that have no registry.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PHALANX_HEARTBEAT_FILE=/tmp/phalanx.heartbeat \
    PHALANX_DATA=/data

# Where the build's network intercepts TLS, pass the extra CA certificates (PEM text) that pip must
# trust: --build-arg EXTRA_CA_CERTS="$(cat /usr/local/share/ca-certificates/*.crt)". They are used by
# the pip steps only and are not installed in the image.
ARG EXTRA_CA_CERTS=""

# Dependencies first, in their own layer, read from pyproject.toml (only a change there rebuilds it).
COPY pyproject.toml /src/pyproject.toml
RUN set -e; \
    if [ -n "$EXTRA_CA_CERTS" ]; then \
        cat /etc/ssl/certs/ca-certificates.crt > /tmp/build-ca.pem; \
        printf '%s\n' "$EXTRA_CA_CERTS" >> /tmp/build-ca.pem; \
        export PIP_CERT=/tmp/build-ca.pem; \
    fi; \
    python3 -m venv /opt/venv; \
    python -c 'import tomllib; print("\n".join(tomllib.load(open("/src/pyproject.toml","rb"))["project"]["dependencies"]))' \
        > /tmp/requirements.txt; \
    pip install --quiet "setuptools>=77" wheel -r /tmp/requirements.txt; \
    rm -f /tmp/requirements.txt /tmp/build-ca.pem; \
    rm -rf /root/.cache

# The project itself, without dev extras and without the source tree left behind.
COPY . /src
RUN (test -f /src/README.md || echo 'Phalanx' > /src/README.md) \
 && pip install --quiet --no-deps --no-build-isolation /src \
 && rm -rf /src /root/.cache \
 && python -c 'import phalanx, zenoh, numpy, scipy, cvxpy, mcap, fastapi, uvicorn; print("phalanx", phalanx.__version__ if hasattr(phalanx, "__version__") else "")'

# Healthcheck: the process passes --heartbeat $PHALANX_HEARTBEAT_FILE and touches it every second.
# A Zenoh router for deployments without multicast (the compose file's `zenoh` service).
COPY docker/healthcheck.py /usr/local/bin/phalanx-healthcheck
COPY docker/zenoh_router.py /usr/local/bin/phalanx-zenoh-router
RUN chmod 0755 /usr/local/bin/phalanx-healthcheck /usr/local/bin/phalanx-zenoh-router \
 && sed -i '1s|.*|#!/opt/venv/bin/python|' /usr/local/bin/phalanx-healthcheck /usr/local/bin/phalanx-zenoh-router \
 && (getent passwd phalanx >/dev/null || useradd --uid 10001 --home-dir /data --no-create-home --shell /usr/sbin/nologin phalanx) \
 && mkdir -p /data \
 && chown phalanx /data

USER phalanx
WORKDIR /data
VOLUME ["/data"]
EXPOSE 7447 8000
HEALTHCHECK --interval=3s --timeout=3s --start-period=90s --retries=3 CMD ["phalanx-healthcheck"]
CMD ["phalanx", "--help"]
