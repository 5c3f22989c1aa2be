# One image for the API and the workers; the command chooses the role (see docker-compose.yml).
FROM python:3.11-slim

RUN apt-get update \
    && apt-get install -y --no-install-recommends libusb-1.0-0 libgl1 libglib2.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml constraints.txt README.md alembic.ini ./
COPY shared ./shared
COPY services ./services
COPY migrations ./migrations
# Editable: migrations/ and alembic.ini stay where the code looks for them.
RUN pip install --no-cache-dir -c constraints.txt -e .

# Never run the service as root.
RUN useradd --create-home --uid 1000 phenomvs && mkdir -p /data && chown phenomvs /data
USER phenomvs
ENV PHENOMVS_STATE_DIR=/data STORAGE_DIR=/data/storage
EXPOSE 8000
CMD ["phenomvs", "serve", "--host", "0.0.0.0", "--no-worker"]
