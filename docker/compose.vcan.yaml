# The rig on the host's SocketCAN vcan0 (or a real can0: change the channel): no bus
# server; host networking, because CAN interfaces live in the host's network namespace.
# On the host first:  sudo modprobe vcan && sudo ip link add dev vcan0 type vcan \
#                     && sudo ip link set up vcan0
#   docker compose -f docker/compose.vcan.yaml up   (or podman-compose, docs/deployment.md)
# The image, the ports and the secrets' folder can be changed from the environment as in
# compose.yaml (UW3HIL_IMAGE, UW3HIL_API_PORT, UW3HIL_VIDEO_PORT, UW3HIL_HARNESS_PORT,
# UW3HIL_SECRETS).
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
  emulator:
    <<: *rig
    build: { context: .., dockerfile: docker/Dockerfile }
    command: ["emulator", "--interface", "socketcan", "--channel", "vcan0"]
    # No bus server here; the token guards the camera streams and the test harness.
    environment:
      UW3HIL_BUS_TOKEN_FILE: /run/secrets/uw3hil_bus_token
      UW3HIL_EMULATOR__VIDEO__PORT: ${UW3HIL_VIDEO_PORT:-8090}
      UW3HIL_EMULATOR__HARNESS__PORT: ${UW3HIL_HARNESS_PORT:-8091}
    secrets: [uw3hil_bus_token]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:${UW3HIL_VIDEO_PORT:-8090}/cameras', timeout=3)"]
      interval: 15s
      timeout: 5s
      start_period: 30s

  backend:
    <<: *rig
    command: ["backend", "--interface", "socketcan", "--channel", "vcan0"]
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

# Readable by the image's user, uid 10001 (chown 10001, mode 0400): see docker/README.md.
secrets:
  uw3hil_tokens:
    file: ${UW3HIL_SECRETS:-./secrets}/tokens.toml
  uw3hil_bus_token:
    file: ${UW3HIL_SECRETS:-./secrets}/bus-token

volumes:
  uw3hil-data:
