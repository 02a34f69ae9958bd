# One image for every ARCAS service; docker-compose.yml picks the service by command.
FROM python:3.11-slim

WORKDIR /opt/arcas
COPY pyproject.toml README.md ./
COPY arcas arcas
COPY shared shared
COPY services services
COPY simulator simulator
COPY evaluation evaluation
COPY config config
RUN pip install --no-cache-dir .
# The tracker's kernels are compiled when imported (numba): compile them into the installed package's
# cache now, not at every container start. From /, so that the installed copy is the one imported.
RUN cd / && python -c "import services.tracker.association"

# Services are stopped with SIGTERM and exit 0 within 2 s.
STOPSIGNAL SIGTERM
CMD ["arcas", "--help"]
