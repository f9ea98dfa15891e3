# APG-RSU on one host: a Zenoh router, Redis, the RSU daemon, a virtual fleet and an OBU
# example. From the repository root (docs/deploy.md):
#   docker compose -f deploy/docker-compose.yml up --build
# Every image is pinned to an exact version; tests/test_deploy.py checks this file.
name: apg-rsu

# The project's image (deploy/Dockerfile). Each service that runs it names the build too:
# Compose does not build an image for a service that only names it, it tries to pull it.
x-apg: &apg
  image: apg-rsu:0.1.0
  build:
    context: ..
    dockerfile: deploy/Dockerfile

services:
  zenoh:
    # The Zenoh router, the version of the eclipse-zenoh Python binding the project runs.
    # The image's entrypoint is `/entrypoint.sh` (`exec /zenohd $*`): the command is
    # zenohd's arguments only.
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      # Published on every host interface: a real vehicle's OBU on the same network
      # connects to tcp/<host>:7447.
      - "7447:7447/tcp"
    environment:
      RUST_LOG: info
    healthcheck:
      # The image is Alpine with BusyBox: no curl and no Zenoh client, but grep and /proc.
      # Healthy once a socket listens (state 0A) on port 7447 (hex 1D17).
      test: ["CMD-SHELL", "cat /proc/net/tcp /proc/net/tcp6 2>/dev/null | grep -q ':1D17 [0-9A-F]*:0000 0A'"]
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 10s
    restart: unless-stopped

  redis:
    image: redis:7.2.12-alpine
    # no value over 1 MB (Redis's least bound; a state is at most 8 KB, a plan ~100 KB):
    # the one entry the RSU's reader may take unbounded, on waking, is bounded here
    command: ["redis-server", "--proto-max-bulk-len", "1mb"]
    ports:
      # Loopback only: Redis has no password here. To let vehicles use Redis over the
      # network, add ACLs or requirepass and TLS first (docs/deploy.md).
      - "127.0.0.1:6379:6379/tcp"
    healthcheck:
      test: ["CMD-SHELL", "redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 12
    restart: unless-stopped

  rsu:
    <<: *apg
    # The daemon: states in over Zenoh (through the router) and Redis, a plan every tick,
    # advisories out, the REST/WebSocket API on 8000.
    command:
      - rsu
      - --rsu-id
      - rsu1
      - --zenoh-connect
      - tcp/zenoh:7447
      - --redis-url
      - redis://redis:6379/0
      - --http-host
      - 0.0.0.0
      - --http-port
      - "8000"
    environment:
      # Settings without a flag above (service/config.py: APG_ + the setting's section and
      # name, e.g. APG_TICK_HZ; docs/service.md lists them all).
      APG_MAP: /app/deploy/maps/default.json
      APG_LOG_INTERVAL_S: "5"
      # The one-host trial runs open: its router, Redis and API take anyone who reaches
      # them, and /v1/health lists each in open_ingresses. Without this the RSU refuses
      # to start until each has its credentials (docs/security.md).
      APG_INSECURE: "1"
    ports:
      - "8000:8000/tcp"
    depends_on:
      zenoh:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck:
      # The slim image has no curl; httpx is a dependency of the project.
      test:
        - CMD
        - python
        - -c
        - "import httpx,sys; sys.exit(httpx.get('http://127.0.0.1:8000/v1/health').status_code != 200)"
      interval: 5s
      timeout: 3s
      retries: 6
      # The planner's worker process compiles its kernels before the API comes up.
      start_period: 60s
    stop_grace_period: 10s
    restart: unless-stopped

  fleet:
    <<: *apg
    # Eight virtual vehicles (half CAVs) over Zenoh for ten minutes; the id cav-real is
    # left to a real vehicle (docs/deploy.md).
    command:
      - fleet
      - --rsu-id
      - rsu1
      - --bus
      - zenoh
      - --zenoh-connect
      - tcp/zenoh:7447
      - --map
      - /app/deploy/maps/default.json
      - --vehicles
      - "8"
      - --penetration
      - "0.5"
      - --seed
      - "0"
      - --duration
      - "600"
      - --leave-id
      - cav-real
    depends_on:
      rsu:
        condition: service_healthy
    restart: "no"

  obu:
    <<: *apg
    # An on-board unit example: prints the advisories of vehicle v0, read from the API's
    # WebSocket.
    command: ["obu", "--vehicle-id", "v0", "--via", "ws", "--url", "http://rsu:8000"]
    depends_on:
      rsu:
        condition: service_healthy
    restart: "no"
