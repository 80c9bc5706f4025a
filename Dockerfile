# Talus: the dashboard's assets are built from the npm registry in a node stage, then the
# Python service is installed with them. The image runs `talus serve` (API + dashboard +
# 3D view); add `--simulate` for the one-machine demo with a simulated robot.
#
#   docker build -t talus .                  # podman: podman build --format docker -t talus .
#   docker run --rm -p 8000:8000 -v talus-data:/data \
#       -e TALUS_SECRET_KEY="$(python3 -c 'import secrets; print(secrets.token_urlsafe(48))')" \
#       -e TALUS_ADMIN_PASSWORD=change-me-please talus
#   docker run --rm -it -p 8000:8000 -v talus-demo:/data talus serve --simulate \
#       --host 0.0.0.0 --port 8000 --data-dir /data
#
# Inside the container the service binds 0.0.0.0 so that the published port reaches it;
# the viser servers of the 3D view stay on 127.0.0.1 and are only reached through the
# service's authenticated /viewer/ proxy. Put TLS in front (a reverse proxy that passes
# WebSocket upgrades) for anything but a local demo.
#
# podman builds OCI images by default, and the OCI format has no HEALTHCHECK: podman drops
# it with a warning. `--format docker` keeps it.

# --- stage 1: front-end assets (uPlot bundle, page scripts) -------------------------------
FROM node:20-bookworm-slim AS web
WORKDIR /src/web
COPY web/package.json web/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY web/build.mjs ./
COPY web/src ./src
COPY web/static ./static
RUN npm run build

# --- stage 2: the Python service ----------------------------------------------------------
FROM python:3.11-slim-bookworm
# The compiled kernels live in the image (the warm-up step below), not in /tmp: a new
# container loads them (0.6 s) instead of compiling them (about 11 s). numba files them
# under their source's path, so every process must import the installed package:
# PYTHONSAFEPATH keeps the working directory's copy of the sources (/app) off sys.path of
# the `python -m server.cli` children of `serve --simulate`, which would compile their
# own. TALUS_RUNTIME_DIR holds the record of where `talus serve` listens, which the
# HEALTHCHECK (`talus health`) reads.
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PYTHONSAFEPATH=1 PIP_NO_CACHE_DIR=1 \
    TALUS_DATA_DIR=/data TALUS_RUNTIME_DIR=/run/talus \
    NUMBA_CACHE_DIR=/opt/talus/cache/numba TALUS_CACHE_DIR=/opt/talus/cache/talus
WORKDIR /app
COPY requirements/runtime.lock ./requirements/runtime.lock
# The locked tree first, every download checked against its hash (the versions the suite
# passed with, not whatever is newest on the day of the build), in a layer of its own
# that a change of the code does not rebuild.
RUN pip install --disable-pip-version-check --require-hashes -r requirements/runtime.lock
COPY pyproject.toml README.md ./
COPY estimation ./estimation
COPY server ./server
COPY sessions ./sessions
COPY web/__init__.py ./web/__init__.py
COPY web/templates ./web/templates
COPY web/static ./web/static
COPY --from=web /src/web/static/vendor ./web/static/vendor
# ... then the project itself, nothing more resolved (its build backend is the locked one).
# /data is the service user's (uid 10001): a named volume takes that owner from the image;
# a bind-mounted host folder must be given to it (README, "Container"). Where /run/talus
# cannot be written (`--read-only`, another `--user`), serve records where it listens in the
# data folder instead. The cache is group 0's too (setgid: what the warm-up writes stays
# so), so that a container run with `--user UID` (whose group is 0) still reads the
# kernels and can add to numba's index.
RUN pip install --disable-pip-version-check --no-deps --no-build-isolation . \
    && useradd --create-home --uid 10001 talus \
    && mkdir -p /data /run/talus /opt/talus/cache \
    && chown talus:talus /data /run/talus \
    && chown talus:0 /opt/talus/cache && chmod 2775 /opt/talus/cache
USER talus
# Every cached numba kernel compiled once, as the service user, into NUMBA_CACHE_DIR (and
# the worker's generated fused steps into TALUS_CACHE_DIR). numba keys a cache entry by its
# source file's contents, the argument types and the CPU; no later step changes a source,
# so the entries stay valid. `--check`, a second process, proves they are hit. A container
# on a CPU of another model than the build machine's compiles at its first start as
# before: build where it runs.
RUN talus warmup && chmod -R g=u /opt/talus/cache && talus warmup --check
VOLUME ["/data"]
EXPOSE 8000
# `talus health` asks the port `talus serve` recorded it listens on, whatever --port or
# --host the container was started with (exit 0 ok, 1 not, with the reason).
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s CMD ["talus", "health"]
ENTRYPOINT ["talus"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
