# The Case 1 swarm of docker-compose.yml under --secure: Zenoh over mutual TLS with per-identity
# access control (docs/security.md). An override: give both files.
#
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml run --rm certs   # once: ./certs
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up -d
#   sudo cat certs/ca.pem > ca.pem   # the CA certificate is public; the directory is the containers' (uid 10001)
#   curl --cacert ca.pem https://127.0.0.1:8000/api/health   # the dashboard serves HTTPS from the same CA
#
# `certs` (a one-shot service, profile "certs") runs `phalanx certs` as root inside the image and hands
# the files to the image's user (uid 10001, mode 0600, directory 0700): bind mounts keep the host's
# owner and mode, and the processes refuse a key that others can read. Each service then mounts only
# the CA, the identity list and its own certificate and key, read-only: a container holds no other
# identity's key. Every process gets PHALANX_SECURE=/certs and connects to tls/zenoh:7447; the router
# listens on TLS only. Knobs as in docker-compose.yml, plus PHALANX_CERTS (default ./certs) and
# PHALANX_CERTS_ARGS (extra arguments of `phalanx certs`, e.g. "--force --days 30").
# A different PHALANX_SCENARIO needs its own set (one identity per follower and leader) and its own
# agent-<i>/leader-<k> services.

x-secure-env: &secure-env
  PHALANX_SECURE: /certs
  PHALANX_ZENOH_CONNECT: tls/zenoh:7447
  PHALANX_ZENOH_LISTEN: ${PHALANX_ZENOH_LISTEN:-tls/0.0.0.0:0}

services:
  certs:
    image: ${PHALANX_IMAGE:-phalanx:latest}
    profiles: ["certs"]
    user: "0"
    entrypoint: ["sh", "-c"]
    command:
      - phalanx certs /certs --scenario "${PHALANX_SCENARIO:-paper-case1}" ${PHALANX_CERTS_ARGS:-} && chown -R 10001:10001 /certs
    volumes:
      - ${PHALANX_CERTS:-./certs}:/certs
    depends_on: {}
    healthcheck: {disable: true}

  zenoh:
    command: ["phalanx-zenoh-router", "--listen", "tls/0.0.0.0:7447", "--scenario", "${PHALANX_SCENARIO:-paper-case1}",
              "--heartbeat", "/tmp/phalanx.heartbeat"]
    environment:
      PHALANX_SECURE: /certs
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/router.pem:/certs/router.pem:ro
      - ${PHALANX_CERTS:-./certs}/router.key:/certs/router.key:ro

  recorder:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/recorder.pem:/certs/recorder.pem:ro
      - ${PHALANX_CERTS:-./certs}/recorder.key:/certs/recorder.key:ro

  leader:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/leader-0.pem:/certs/leader-0.pem:ro
      - ${PHALANX_CERTS:-./certs}/leader-0.key:/certs/leader-0.key:ro

  netem:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/netem.pem:/certs/netem.pem:ro
      - ${PHALANX_CERTS:-./certs}/netem.key:/certs/netem.key:ro

  adversary:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/adversary.pem:/certs/adversary.pem:ro
      - ${PHALANX_CERTS:-./certs}/adversary.key:/certs/adversary.key:ro

  dashboard:
    # 0.0.0.0 inside the container (published on the host's 127.0.0.1 only): under --secure that
    # is not loopback, so HTTPS, with the dashboard certificate (it names localhost and 127.0.0.1)
    command: ["python", "-m", "dashboard", "${PHALANX_SCENARIO:-paper-case1}", "--host", "0.0.0.0", "--port", "8000",
              "--https", "--heartbeat", "/tmp/phalanx.heartbeat"]
    environment:
      <<: *secure-env
      PHALANX_TOKEN: ${PHALANX_TOKEN:-phalanx-local}
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/dashboard.pem:/certs/dashboard.pem:ro
      - ${PHALANX_CERTS:-./certs}/dashboard.key:/certs/dashboard.key:ro

  agent-1:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/agent-1.pem:/certs/agent-1.pem:ro
      - ${PHALANX_CERTS:-./certs}/agent-1.key:/certs/agent-1.key:ro
  agent-2:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/agent-2.pem:/certs/agent-2.pem:ro
      - ${PHALANX_CERTS:-./certs}/agent-2.key:/certs/agent-2.key:ro
  agent-3:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/agent-3.pem:/certs/agent-3.pem:ro
      - ${PHALANX_CERTS:-./certs}/agent-3.key:/certs/agent-3.key:ro
  agent-4:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/agent-4.pem:/certs/agent-4.pem:ro
      - ${PHALANX_CERTS:-./certs}/agent-4.key:/certs/agent-4.key:ro
  agent-5:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/agent-5.pem:/certs/agent-5.pem:ro
      - ${PHALANX_CERTS:-./certs}/agent-5.key:/certs/agent-5.key:ro
  agent-6:
    environment: *secure-env
    volumes:
      - ${PHALANX_CERTS:-./certs}/ca.pem:/certs/ca.pem:ro
      - ${PHALANX_CERTS:-./certs}/identities.json:/certs/identities.json:ro
      - ${PHALANX_CERTS:-./certs}/agent-6.pem:/certs/agent-6.pem:ro
      - ${PHALANX_CERTS:-./certs}/agent-6.key:/certs/agent-6.key:ro
