# One image for every program of the rig: bus server, emulator, backend (with the page).
# Build from the repository root:  docker build -f docker/Dockerfile -t uw3-hil:0.1.0 .
# No secrets are baked in: API tokens come from a mounted file at run time (README.md).
#
# Build arguments:
#   PYTHON_IMAGE  the base. Release builds pin it by digest:
#                   python:3.11.11-slim-bookworm@sha256:<digest>
#                 Where no registry serves it, a plain Debian bookworm image will do (one
#                 made with debootstrap, docs/deployment.md): Debian's python3 is then
#                 installed, CPython 3.11 as the lock expects.
#   EGL           true (default): Mesa's EGL and CPU rasteriser for the emulator's cameras
#                 (about 210 MB). false: without them the emulator renders with its NumPy
#                 renderer, much slower; for a deployment on the real arm, which runs no
#                 emulator.
#   PIP_CERT      a CA bundle for pip where TLS to the package index goes through a CA of
#                 the site's own, mounted into the build only (not in the image):
#                   podman build -v /path/to/ca.crt:/run/build-ca.crt:ro \
#                     --build-arg PIP_CERT=/run/build-ca.crt ...
ARG PYTHON_IMAGE=python:3.11.11-slim-bookworm

# Python, on either base. Documentation, manuals and translations are never read here.
FROM ${PYTHON_IMAGE} AS python
ARG DEBIAN_FRONTEND=noninteractive
RUN printf '%s\n' 'path-exclude /usr/share/doc/*' 'path-include /usr/share/doc/*/copyright' \
        'path-exclude /usr/share/man/*' 'path-exclude /usr/share/info/*' \
        'path-exclude /usr/share/locale/*' 'path-exclude /usr/share/lintian/*' \
        > /etc/dpkg/dpkg.cfg.d/uw3hil-slim \
 && if ! command -v python3 >/dev/null; then \
        apt-get update \
        && apt-get install -y --no-install-recommends python3 \
        && apt-get clean \
        && rm -rf /var/lib/apt/lists/* /var/log/apt /var/log/dpkg.log; \
    fi

# The build stage: the locked dependencies and the project into a virtual environment,
# then trimmed of what only building needs.
FROM python AS build
ARG DEBIAN_FRONTEND=noninteractive
# pip reads PIP_CERT from the environment: an extra CA bundle for this stage only.
ARG PIP_CERT
# binutils to strip the wheels' libraries; Debian's python3 makes virtual environments
# only with python3-venv.
RUN packages=binutils \
 && if ! python3 -m venv /tmp/probe >/dev/null 2>&1; then packages="$packages python3-venv"; fi \
 && rm -rf /tmp/probe \
 && apt-get update \
 && apt-get install -y --no-install-recommends $packages \
 && python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
# Dependencies only from the hash-pinned lock (pip refuses any file whose SHA-256 differs);
# then the project itself from the build context, which cannot be hash-checked. It builds
# with the locked setuptools (--no-build-isolation), so no unhashed build backend is fetched.
COPY docker/requirements.lock /tmp/requirements.lock
RUN pip install --no-compile --require-hashes --no-deps -r /tmp/requirements.lock
WORKDIR /src
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY emulator ./emulator
COPY backend ./backend
COPY rig ./rig
RUN pip install --no-compile --no-deps --no-build-isolation .
# Not needed to run: the installers, the packages' own test suites, what the collision
# library's wheels carry for building against them, the copies of a library that wheels
# hold once per name, symbols and debug information (docker/trim_venv.py). Then every
# compiled module is imported once, so that a library the trimming broke fails the build,
# and the bytecode is compiled here because the root is read-only at run time
# (unchecked: the sources never change in the image).
COPY docker/trim_venv.py /tmp/trim_venv.py
RUN pip uninstall --yes --quiet setuptools pip \
 && python3 /tmp/trim_venv.py --strip /opt/venv \
 && cd / && PYTHONDONTWRITEBYTECODE=1 python3 -c "import coal, cv2, eigenpy, glcontext.egl, \
        fontTools.misc.bezierTools, kiwisolver, matplotlib.backends.backend_agg, moderngl, \
        numpy, PIL.Image, pydantic_core, scipy.linalg, scipy.optimize, scipy.special, \
        scipy.spatial.transform, scipy.stats, backend.app, emulator.app, rig.cli" \
 && python3 -m compileall -q -j 0 --invalidation-mode unchecked-hash /opt/venv/lib

# The image: Python, the EGL libraries (the list the `uw3hil` script installs on a host),
# the environment and the page; no build tools.
FROM python
ARG DEBIAN_FRONTEND=noninteractive
ARG EGL=true
RUN if [ "$EGL" = true ]; then \
        apt-get update \
        && apt-get install -y --no-install-recommends \
            libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libgbm1 \
        && apt-get clean \
        && rm -rf /var/lib/apt/lists/* /var/log/apt /var/log/dpkg.log; \
    fi \
 && useradd --system --uid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin uw3 \
 && mkdir -p /var/lib/uw3hil && chown uw3 /var/lib/uw3hil
COPY --from=build /opt/venv /opt/venv
WORKDIR /opt/uw3-hil
COPY frontend ./frontend
COPY scenarios ./scenarios

# The page's files and the databases live outside site-packages; state on a volume.
# What programs would write under the (absent) home goes to /tmp, the one tmpfs: caches,
# and the bus token that `uw3hil sim` makes where no secret names one.
ENV PATH=/opt/venv/bin:$PATH PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    UW3HIL_BACKEND__API__FRONTEND_DIR='"/opt/uw3-hil/frontend"' \
    UW3HIL_BACKEND__API__AUDIT_DB='"/var/lib/uw3hil/audit.sqlite3"' \
    UW3HIL_BACKEND__TRIALS__DB='"/var/lib/uw3hil/trials.sqlite3"' \
    MPLCONFIGDIR=/tmp/matplotlib XDG_CACHE_HOME=/tmp/cache XDG_RUNTIME_DIR=/tmp
VOLUME ["/var/lib/uw3hil"]

USER uw3
ENTRYPOINT ["uw3hil"]
CMD ["--help"]
