# Talus: the dashboard's assets are built from the npm registry in a node stage, then the
# Python service is installed with them. The image runs `talus serve` (API + dashboard +
# 3D view); add `--simulate` for the one-machine demo with a simulated robot.
#
#   docker build -t talus .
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
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    TALUS_DATA_DIR=/data NUMBA_CACHE_DIR=/tmp/numba TALUS_CACHE_DIR=/tmp/talus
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
# ... then the project itself, nothing more resolved (its build backend is the locked one)
RUN pip install --disable-pip-version-check --no-deps --no-build-isolation . \
    && useradd --create-home --uid 10001 talus \
    && mkdir -p /data && chown talus:talus /data
USER talus
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health', timeout=4)"
ENTRYPOINT ["talus"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
