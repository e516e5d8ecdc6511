# One image for both services of docker-compose.yml: the backend (`forbal serve`) and the
# operator console (`forbal console`). No browser or build step is needed: viser ships its web
# client in the wheel. Every package comes from uv.lock (exact versions and hashes), as with
# `make run`; the uv version is the Makefile's UV_VERSION.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    UV_PROJECT_ENVIRONMENT=/opt/venv \
    UV_PYTHON_DOWNLOADS=never \
    UV_COMPILE_BYTECODE=1 \
    UV_LINK_MODE=copy \
    PATH=/opt/venv/bin:$PATH \
    FORBAL_DATA=/data

WORKDIR /app
RUN pip install "uv==0.13.15"

# Dependencies first (their layer is reused while only our code changes), then the package itself.
COPY pyproject.toml uv.lock README.md ./
RUN uv sync --frozen --no-install-project --no-cache
COPY forbal_core ./forbal_core
COPY backend ./backend
COPY frontend ./frontend
RUN uv sync --frozen --no-editable --no-cache \
    && useradd --create-home --uid 1000 --groups dialout forbal \
    && mkdir -p /data && chown forbal /data

# dialout: access to the U2D2's /dev/ttyUSB0 when the hardware variant maps it.
USER forbal
VOLUME ["/data"]
EXPOSE 8000 8080
CMD ["forbal", "serve", "--host", "0.0.0.0", "--port", "8000", "--data", "/data"]
