# One image for every ARCAS service; docker-compose.yml picks the service by command.
FROM python:3.11-slim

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
