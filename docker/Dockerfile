# One image for every program of the rig: bus server, emulator, backend (with the page).
# Build from the repository root:  docker build -f docker/Dockerfile -t uw3-hil:0.1.0 .
# No secrets are baked in: API tokens come from a mounted file at run time (README.md).
# Release builds pin the base image by digest:
#   --build-arg PYTHON_IMAGE=python:3.11.11-slim-bookworm@sha256:<digest>
ARG PYTHON_IMAGE=python:3.11.11-slim-bookworm
FROM ${PYTHON_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /opt/uw3-hil
COPY pyproject.toml README.md ./
COPY docker/requirements.lock ./docker/requirements.lock
COPY protocol ./protocol
COPY emulator ./emulator
COPY backend ./backend
COPY rig ./rig
COPY frontend ./frontend
COPY scenarios ./scenarios
# Dependencies only from the hash-pinned lock (pip refuses any file whose SHA-256 differs);
# then the project itself from the build context, which cannot be hash-checked. It builds
# with the locked setuptools (--no-build-isolation), so no unhashed build backend is fetched.
RUN pip install --no-compile --require-hashes --no-deps -r docker/requirements.lock \
 && pip install --no-compile --no-deps --no-build-isolation . \
 && useradd --system --uid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin uw3 \
 && mkdir -p /var/lib/uw3hil && chown uw3 /var/lib/uw3hil

# The page's files and the databases live outside site-packages; state on a volume.
ENV UW3HIL_BACKEND__API__FRONTEND_DIR='"/opt/uw3-hil/frontend"' \
    UW3HIL_BACKEND__API__AUDIT_DB='"/var/lib/uw3hil/audit.sqlite3"' \
    UW3HIL_BACKEND__TRIALS__DB='"/var/lib/uw3hil/trials.sqlite3"'
VOLUME ["/var/lib/uw3hil"]

USER uw3
ENTRYPOINT ["uw3hil"]
CMD ["--help"]
