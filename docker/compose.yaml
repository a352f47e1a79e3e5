# The whole rig without SocketCAN: the loopback bus server, the emulator and the backend
# in the host's network namespace (every server listens on 127.0.0.1 only).
#   docker compose -f docker/compose.yaml up
# The page is then at http://127.0.0.1:8080/ with a token from ./secrets/tokens.toml.
x-rig: &rig
  image: uw3-hil:0.1.0
  network_mode: host
  restart: unless-stopped

services:
  bus:
    <<: *rig
    build: { context: .., dockerfile: docker/Dockerfile }
    command: ["bus", "--host", "127.0.0.1", "--port", "54701"]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 54701), 2)"]
      interval: 10s
      timeout: 5s

  emulator:
    <<: *rig
    command: ["emulator", "--interface", "remote", "--channel", "ws://127.0.0.1:54701/"]
    depends_on: { bus: { condition: service_healthy } }
    healthcheck:
      # Healthy while its camera streams answer (the process is up and rendering).
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8090/cameras/left.jpg', timeout=3)"]
      interval: 15s
      timeout: 5s
      start_period: 30s

  backend:
    <<: *rig
    command: ["backend", "--interface", "remote", "--channel", "ws://127.0.0.1:54701/"]
    depends_on: { emulator: { condition: service_healthy } }
    environment:
      UW3HIL_BACKEND__API__TOKENS_FILE: '"/run/secrets/uw3hil_tokens"'
    secrets: [uw3hil_tokens]
    volumes: ["uw3hil-data:/var/lib/uw3hil"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8080/api/v1/health', timeout=3)"]
      interval: 10s
      timeout: 5s
      start_period: 20s

secrets:
  uw3hil_tokens:
    file: ./secrets/tokens.toml   # not in the repository: see docker/README.md

volumes:
  uw3hil-data:
