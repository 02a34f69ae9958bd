# One image for every ARCAS service; docker-compose.yml picks the service by command.
FROM python:3.11-slim

# libusb is needed by open3d at import time (used by the detector).
RUN apt-get update \
    && apt-get install -y --no-install-recommends libusb-1.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/arcas
COPY pyproject.toml README.md ./
COPY arcas arcas
COPY shared shared
COPY services services
COPY simulator simulator
COPY config config
RUN pip install --no-cache-dir .

# Services are stopped with SIGTERM and exit 0 within 2 s.
STOPSIGNAL SIGTERM
CMD ["arcas", "--help"]
