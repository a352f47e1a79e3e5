# The whole rig without SocketCAN: the loopback bus server, the emulator and the backend
# in the host's network namespace (every server listens on 127.0.0.1 only).
#   docker compose -f docker/compose.yaml up        (or podman-compose, docs/deployment.md)
# The page is then at http://127.0.0.1:8080/ with a token from ./secrets/tokens.toml.
# The image, the ports and the secrets' folder can be changed from the environment
# (UW3HIL_IMAGE, UW3HIL_BUS_PORT, UW3HIL_API_PORT, UW3HIL_VIDEO_PORT,
# UW3HIL_HARNESS_PORT, UW3HIL_SECRETS): docker/verify runs a second rig beside the
# default ports that way.
x-rig: &rig
  image: ${UW3HIL_IMAGE:-uw3-hil:0.1.0}
  network_mode: host
  restart: unless-stopped
  # Least privilege: no capabilities, no privilege gain, a read-only root; state only on
  # the data volume and /tmp. Logs rotate, so a chatty fault cannot fill the disk.
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  read_only: true
  tmpfs: ["/tmp"]
  mem_limit: 1g
  pids_limit: 256
  logging:
    driver: json-file
    options: { max-size: "10m", max-file: "5" }

services:
  bus:
    <<: *rig
    build: { context: .., dockerfile: docker/Dockerfile }
    command: ["bus", "--host", "127.0.0.1", "--port", "${UW3HIL_BUS_PORT:-54701}"]
    mem_limit: 256m
    environment: &bus-token
      UW3HIL_BUS_TOKEN_FILE: /run/secrets/uw3hil_bus_token
    secrets: [uw3hil_bus_token]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', ${UW3HIL_BUS_PORT:-54701}), 2)"]
      interval: 10s
      timeout: 5s

  emulator:
    <<: *rig
    command: ["emulator", "--interface", "remote", "--channel", "ws://127.0.0.1:${UW3HIL_BUS_PORT:-54701}/"]
    depends_on: { bus: { condition: service_healthy } }
    environment:
      UW3HIL_BUS_TOKEN_FILE: /run/secrets/uw3hil_bus_token
      UW3HIL_EMULATOR__VIDEO__PORT: ${UW3HIL_VIDEO_PORT:-8090}
      UW3HIL_EMULATOR__HARNESS__PORT: ${UW3HIL_HARNESS_PORT:-8091}
    secrets: [uw3hil_bus_token]
    healthcheck:
      # Healthy while its camera server answers (the listing needs no token).
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:${UW3HIL_VIDEO_PORT:-8090}/cameras', timeout=3)"]
      interval: 15s
      timeout: 5s
      start_period: 30s

  backend:
    <<: *rig
    command: ["backend", "--interface", "remote", "--channel", "ws://127.0.0.1:${UW3HIL_BUS_PORT:-54701}/"]
    depends_on: { emulator: { condition: service_healthy } }
    environment:
      UW3HIL_BACKEND__API__TOKENS_FILE: '"/run/secrets/uw3hil_tokens"'
      UW3HIL_BUS_TOKEN_FILE: /run/secrets/uw3hil_bus_token
      UW3HIL_BACKEND__API__PORT: ${UW3HIL_API_PORT:-8080}
      UW3HIL_BACKEND__STREAMS__LEFT: '"http://127.0.0.1:${UW3HIL_VIDEO_PORT:-8090}/cameras/left.mjpg"'
      UW3HIL_BACKEND__STREAMS__RIGHT: '"http://127.0.0.1:${UW3HIL_VIDEO_PORT:-8090}/cameras/right.mjpg"'
    secrets: [uw3hil_tokens, uw3hil_bus_token]
    volumes: ["uw3hil-data:/var/lib/uw3hil"]
    # Two processes to end (the station, then the loop, which stops the arm): on a loaded
    # machine that took more than the default 10 s, and the engine then kills them.
    stop_grace_period: 30s
    healthcheck:
      # 503 (unhealthy) while the CAN link or the control loop is down, not only when
      # the server does not answer.
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:${UW3HIL_API_PORT:-8080}/api/v1/health', timeout=3)"]
      interval: 10s
      timeout: 5s
      start_period: 20s

# Not in the repository (docker/README.md). Bind-mounted as they are on the host: make
# them readable by the image's user, uid 10001 (chown 10001, mode 0400).
secrets:
  uw3hil_tokens:
    file: ${UW3HIL_SECRETS:-./secrets}/tokens.toml
  uw3hil_bus_token:
    file: ${UW3HIL_SECRETS:-./secrets}/bus-token

volumes:
  uw3hil-data:
