# Phalanx Case 1 swarm, one container per process, over Zenoh, in realtime mode.
#
#   docker compose up -d            # or docker-compose (v1.29+); builds phalanx:latest from python:3.11-slim
#   open http://127.0.0.1:8000      # token: $PHALANX_TOKEN (default below)
#   docker compose down             # SIGTERM: the recorder finishes /data/<run>.mcap in the `recordings` volume
#
# Every service runs the same image and differs only in command/environment. Docker networks have no
# multicast, so every process is a Zenoh client of the `zenoh` router service (tcp/zenoh:7447), which
# also starts the realtime run (the part `phalanx up` plays outside compose): once every process of
# the scenario is alive it times their short lockstep probe, picks 0.15 of its tick rate
# (PHALANX_RATE=auto, the default: a rate this machine sustains today) and publishes the epoch.
# Knobs (environment or .env): PHALANX_SCENARIO, PHALANX_RUN, PHALANX_MODE, PHALANX_RATE (Hz or auto),
# PHALANX_EPOCH, PHALANX_ZENOH_MODE, PHALANX_TOKEN, PHALANX_DASHBOARD_PORT,
# PHALANX_IMAGE, BASE_IMAGE, EXTRA_CA_CERTS. See docs/deployment.md.

x-env: &env
  PHALANX_RUN: ${PHALANX_RUN:-compose}
  PHALANX_MODE: ${PHALANX_MODE:-realtime}
  PHALANX_RATE: ${PHALANX_RATE:-auto}
  PHALANX_EPOCH: ${PHALANX_EPOCH:-auto}
  PHALANX_ZENOH_MODE: ${PHALANX_ZENOH_MODE:-client}
  PHALANX_ZENOH_CONNECT: tcp/zenoh:7447
  PHALANX_ZENOH_LISTEN: ${PHALANX_ZENOH_LISTEN:-tcp/0.0.0.0:0}

x-phalanx: &phalanx
  image: ${PHALANX_IMAGE:-phalanx:latest}
  build:
    context: .
    args:
      BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
      EXTRA_CA_CERTS: ${EXTRA_CA_CERTS:-}
  init: true                  # docker-init as PID 1 forwards SIGTERM and reaps
  restart: "no"
  environment: *env
  healthcheck: &health        # every process touches its --heartbeat file every second
    # healthy while it was touched in the last 6 s (sh + find: no Python start every 5 s in each of
    # 12 containers on a 2-core box; the image's own HEALTHCHECK, phalanx-healthcheck, is the same test)
    test: ["CMD-SHELL", "find /tmp/phalanx.heartbeat -mmin -0.1 | grep -q ."]
    interval: 5s
    timeout: 5s
    retries: 3
    start_period: 180s
  stop_grace_period: 15s
  depends_on: &after-router
    zenoh:
      condition: service_healthy

# The agents wait for the recorder, so that it hears the run from tick 0; everything else only for
# the router. The router fixes the epoch once every process is up (after their probe at --rate auto),
# and one that starts late (or is restarted) joins the running swarm at the current tick.
x-after-recorder: &after-recorder
  zenoh: {condition: service_healthy}
  recorder: {condition: service_healthy}

services:
  zenoh:
    <<: *phalanx
    command: ["phalanx-zenoh-router", "--listen", "tcp/0.0.0.0:7447", "--scenario", "${PHALANX_SCENARIO:-paper-case1}",
              "--heartbeat", "/tmp/phalanx.heartbeat"]
    environment:
      PHALANX_RUN: ${PHALANX_RUN:-compose}
      PHALANX_MODE: ${PHALANX_MODE:-realtime}
      PHALANX_RATE: ${PHALANX_RATE:-auto}
      PHALANX_EPOCH: ${PHALANX_EPOCH:-auto}
    depends_on: {}

  recorder:
    <<: *phalanx
    command: ["python", "-m", "recorder", "/data/${PHALANX_RUN:-compose}.mcap",
              "--scenario", "${PHALANX_SCENARIO:-paper-case1}", "--heartbeat", "/tmp/phalanx.heartbeat"]
    volumes:
      - recordings:/data
    stop_grace_period: 60s    # SIGTERM -> finish() writes the summary and index

  leader:
    <<: *phalanx
    command: ["python", "-m", "leader", "${PHALANX_SCENARIO:-paper-case1}", "--id", "0",
              "--heartbeat", "/tmp/phalanx.heartbeat"]

  netem:
    <<: *phalanx
    command: ["python", "-m", "netem", "${PHALANX_SCENARIO:-paper-case1}", "--heartbeat", "/tmp/phalanx.heartbeat"]

  adversary:
    <<: *phalanx
    command: ["python", "-m", "adversary", "${PHALANX_SCENARIO:-paper-case1}", "--heartbeat", "/tmp/phalanx.heartbeat"]

  dashboard:
    <<: *phalanx
    command: ["python", "-m", "dashboard", "${PHALANX_SCENARIO:-paper-case1}", "--host", "0.0.0.0", "--port", "8000",
              "--heartbeat", "/tmp/phalanx.heartbeat"]
    environment:
      <<: *env
      PHALANX_TOKEN: ${PHALANX_TOKEN:-phalanx-local}
    ports:
      - "127.0.0.1:${PHALANX_DASHBOARD_PORT:-8000}:8000"

  agent-1:
    <<: *phalanx
    command: ["python", "-m", "agents", "${PHALANX_SCENARIO:-paper-case1}", "--id", "1", "--heartbeat", "/tmp/phalanx.heartbeat"]
    depends_on: *after-recorder
  agent-2:
    <<: *phalanx
    command: ["python", "-m", "agents", "${PHALANX_SCENARIO:-paper-case1}", "--id", "2", "--heartbeat", "/tmp/phalanx.heartbeat"]
    depends_on: *after-recorder
  agent-3:
    <<: *phalanx
    command: ["python", "-m", "agents", "${PHALANX_SCENARIO:-paper-case1}", "--id", "3", "--heartbeat", "/tmp/phalanx.heartbeat"]
    depends_on: *after-recorder
  agent-4:
    <<: *phalanx
    command: ["python", "-m", "agents", "${PHALANX_SCENARIO:-paper-case1}", "--id", "4", "--heartbeat", "/tmp/phalanx.heartbeat"]
    depends_on: *after-recorder
  agent-5:
    <<: *phalanx
    command: ["python", "-m", "agents", "${PHALANX_SCENARIO:-paper-case1}", "--id", "5", "--heartbeat", "/tmp/phalanx.heartbeat"]
    depends_on: *after-recorder
  agent-6:
    <<: *phalanx
    command: ["python", "-m", "agents", "${PHALANX_SCENARIO:-paper-case1}", "--id", "6", "--heartbeat", "/tmp/phalanx.heartbeat"]
    depends_on: *after-recorder

volumes:
  recordings:
