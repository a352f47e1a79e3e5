# One image for every program of the rig (bus server, emulator; the backend later).
# Build from the repository root:  docker build -f docker/Dockerfile -t uw3-hil .
FROM python:3.11.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /opt/uw3-hil
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY emulator ./emulator
COPY backend ./backend
COPY rig ./rig
RUN pip install --no-compile . \
 && useradd --system --uid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin uw3

USER uw3
ENTRYPOINT ["uw3hil"]
CMD ["--help"]
