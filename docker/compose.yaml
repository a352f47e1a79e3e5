# The rig without SocketCAN: the loopback bus server and the emulator in one network
# namespace (the bus server listens on 127.0.0.1 only, so the two share one).
#   docker compose -f docker/compose.yaml up
services:
  bus:
    build: { context: .., dockerfile: docker/Dockerfile }
    image: uw3-hil:0.1.0
    command: ["bus", "--host", "127.0.0.1", "--port", "54701"]
    network_mode: host
    restart: unless-stopped
  emulator:
    image: uw3-hil:0.1.0
    command: ["emulator", "--interface", "remote", "--channel", "ws://127.0.0.1:54701/"]
    network_mode: host
    depends_on: [bus]
    restart: unless-stopped
    healthcheck:
      # Healthy while the controller's heartbeat is on the bus.
      test: ["CMD", "uw3hil", "-q", "can", "monitor", "-i", "remote",
             "-c", "ws://127.0.0.1:54701/", "--duration", "1"]
      interval: 30s
      timeout: 10s
