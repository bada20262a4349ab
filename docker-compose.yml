# The three-process service in containers (docs/service.md), for engines with bridge networks
# (services reach each other by name). Without bridge networks (Debian's docker.io started with
# --bridge=none, real-time rigs), use docker-compose.host.yml instead: the same services on the
# host's network, on 127.0.0.1. No service relies on multicast scouting: every zenoh session
# connects to the router by an explicit TLS endpoint, with credentials (below). The ports are published
# on the host's 127.0.0.1 only (write "0.0.0.0:9090:9090" etc. to open one to the network on purpose).
# Only the project's image is needed.
# Logs and summaries land in ./runs/compose (summary.json is the plant's, fc_summary.json the
# controller's; both are written when the stack stops, SIGTERM included).
#
#   docker compose up --build                 # fly the default scenario in real time (zenoh-keys makes the
#                                             # zenoh credentials in ./runs/compose-keys the first time)
#   HSV_FC_IMPL=c docker compose up --build   # the same with the C flight software (telemetry: the relay)
#   open http://127.0.0.1:9090/?url=rerun%2Bhttp://127.0.0.1:9876/proxy   # live viewer
#   docker compose run --rm gs hsv gs set-ref --velocity 9000 --altitude 87000
#   docker compose run --rm gs hsv gs status
#
# A stock ground station (QGroundControl, MAVProxy) on this host can connect to tcp:127.0.0.1:5760.
# The same bring-up runs without Docker as plain processes: `hsv up` (see README).

x-hsv: &hsv
  image: hsv-slpv:latest
  restart: "no"
  environment: &hsv-env
    HSV_VEHICLE: hsv1
    HSV_SCENARIO: ${HSV_SCENARIO:-paper}
    HSV_DURATION: ${HSV_DURATION:-0}
    HSV_ARTIFACT: /app/artifacts/gains-pdt.json
    HSV_FC_IMPL: ${HSV_FC_IMPL:-python}

# zenoh runs with credentials (mutual TLS, and a user/password inside it): the zenoh-keys service writes a
# set once into ${HSV_ZENOH_KEYS:-./runs/compose-keys} (`hsv keygen --zenoh DIR --if-missing`: kept, and
# checked, when it is there already; secrets mode 0600, owned by root); every zenoh session reads it
# read-only from /run/hsv-zenoh, named by the HSV_ZENOH_* variables (docs/deployment.md). A session
# without them is refused by the router. To use a set of your own, make it with
# `hsv keygen --zenoh DIR --zenoh-host zenoh --zenoh-host localhost --zenoh-host 127.0.0.1` and set
# HSV_ZENOH_KEYS=DIR.
x-zenoh-keys: &zenoh-keys ${HSV_ZENOH_KEYS:-./runs/compose-keys}:/run/hsv-zenoh:ro
x-zenoh-router: &zenoh-router
  HSV_ZENOH_CA: /run/hsv-zenoh/ca.crt
  HSV_ZENOH_CERT: /run/hsv-zenoh/server.crt
  HSV_ZENOH_KEY: /run/hsv-zenoh/server.key
  HSV_ZENOH_USERS: /run/hsv-zenoh/users
x-zenoh-client: &zenoh-client
  HSV_ZENOH_MODE: client
  HSV_ZENOH_LISTEN: ""
  HSV_ZENOH_CONNECT: tls/zenoh:7447
  HSV_ZENOH_CA: /run/hsv-zenoh/ca.crt
  HSV_ZENOH_CERT: /run/hsv-zenoh/client.crt
  HSV_ZENOH_KEY: /run/hsv-zenoh/client.key
  HSV_ZENOH_USER: hsv
  HSV_ZENOH_PASSWORD_FILE: /run/hsv-zenoh/password

services:
  zenoh-keys:
    # the zenoh credentials, made once (kept when present): a CA, the router's certificate (it names zenoh,
    # localhost and 127.0.0.1: both compose files dial one of them), the clients' one, a user and password
    <<: *hsv
    command: ["hsv", "keygen", "--zenoh", "/run/hsv-zenoh", "--zenoh-host", "zenoh", "--zenoh-host", "localhost",
              "--zenoh-host", "127.0.0.1", "--if-missing"]
    volumes:
      - ${HSV_ZENOH_KEYS:-./runs/compose-keys}:/run/hsv-zenoh

  zenoh:
    # the zenoh router, from eclipse-zenoh in the project's image (`hsv router`, multicast
    # scouting off). The official router image works too:
    #   image: eclipse/zenoh:1.10.2
    #   command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    <<: *hsv
    build: .
    command: ["hsv", "router", "--listen", "tls/0.0.0.0:7447"]
    environment:
      <<: [*hsv-env, *zenoh-router]
    volumes:
      - *zenoh-keys
    depends_on:
      zenoh-keys:
        condition: service_completed_successfully
    ports:
      - "127.0.0.1:7447:7447"
    healthcheck:
      test: ["CMD", "python", "-m", "hsv.healthcheck", "7447"]
      interval: 2s
      timeout: 2s
      retries: 30

  rerun:
    <<: *hsv
    command: ["rerun", "--serve-web", "--bind", "0.0.0.0", "--port", "9876", "--web-viewer-port", "9090"]
    ports:
      - "127.0.0.1:9876:9876"
      - "127.0.0.1:9090:9090"
    healthcheck:
      test: ["CMD", "python", "-m", "hsv.healthcheck", "9876"]
      interval: 2s
      timeout: 2s
      retries: 30

  plant:
    <<: *hsv
    command: ["hsv", "plant"]
    environment:
      <<: *hsv-env
      HSV_PLANT_HOST: 0.0.0.0
      HSV_PLANT_PORT: "4560"
      HSV_PLANT_LOG: /runs/plant_log.csv
      HSV_PLANT_SUMMARY: /runs/summary.json
    volumes:
      - ./runs/compose:/runs
    healthcheck:
      test: ["CMD", "python", "-m", "hsv.healthcheck", "4560"]
      interval: 2s
      timeout: 2s
      retries: 30

  fc:
    <<: *hsv
    command: ["hsv", "fc"]
    environment:
      <<: [*hsv-env, *zenoh-client]
      HSV_PLANT_HOST: plant
      HSV_PLANT_PORT: "4560"
      HSV_GS_HOST: 0.0.0.0
      HSV_GS_PORT: "5760"
      HSV_FC_LOG: /runs/fc_log.csv
      HSV_FC_SUMMARY: /runs/fc_summary.json
    ports:
      - "127.0.0.1:5760:5760"
    volumes:
      - ./runs/compose:/runs
      - *zenoh-keys
    depends_on:
      plant:
        condition: service_healthy
      zenoh:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-m", "hsv.healthcheck", "5760"]
      interval: 2s
      timeout: 2s
      retries: 30

  gs:
    <<: *hsv
    command: ["hsv", "gs", "bridge"]
    environment:
      <<: [*hsv-env, *zenoh-client]
      HSV_GS_HOST: fc
      HSV_GS_PORT: "5760"
      HSV_VIEWER: connect
      HSV_RERUN_URL: rerun+http://rerun:9876/proxy
      HSV_RRD: /runs/recording.rrd
    volumes:
      - ./runs/compose:/runs
      - *zenoh-keys
    depends_on:
      fc:
        condition: service_healthy
      rerun:
        condition: service_healthy

  relay:
    # the C flight software (HSV_FC_IMPL=c) has no zenoh: its MAVLink telemetry reaches the topics the
    # bridge reads through this ground station (`hsv gs relay`); with the Python controller, which
    # publishes itself, it exits at once
    <<: *hsv
    command: ["hsv", "gs", "relay", "--if-fc-impl", "c"]
    environment:
      <<: [*hsv-env, *zenoh-client]
      HSV_GS_HOST: fc
      HSV_GS_PORT: "5760"
      HSV_FC_SUMMARY: /runs/fc_summary.json
    volumes:
      - ./runs/compose:/runs
      - *zenoh-keys
    depends_on:
      fc:
        condition: service_healthy
      zenoh:
        condition: service_healthy

  operator:
    <<: *hsv
    command: ["hsv", "gs", "schedule"]
    environment:
      <<: *hsv-env
      HSV_GS_HOST: fc
      HSV_GS_PORT: "5760"
    depends_on:
      fc:
        condition: service_healthy
