# The production stack of PhenoMVS: the HTTP API, one worker per queue, Redis and Postgres.
# Start with: docker compose up -d   (then: docker compose logs api | grep "admin API key")
# The api and workers share the artifact volume; for workers on other machines use shared storage.
name: phenomvs

x-service-env: &service-env
  DATABASE_URL: postgresql+psycopg://phenomvs:phenomvs@postgres:5432/phenomvs
  BROKER_URL: redis://redis:6379/0
  PHENOMVS_STATE_DIR: /data
  STORAGE_DIR: /data/storage

services:
  api:
    build: .
    command: ["phenomvs", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker", "--api-processes", "2"]
    environment: *service-env
    volumes:
      - artifacts:/data
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      postgres: {condition: service_healthy}
      redis: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz')"]
      interval: 10s
      timeout: 5s
      retries: 6
    restart: unless-stopped

  worker-reconstruct:
    build: .
    command: ["celery", "-A", "phenomvs_worker.app", "worker", "-Q", "reconstruct", "--concurrency", "1",
              "--without-gossip", "--without-mingle"]
    environment: *service-env
    volumes:
      - artifacts:/data
    depends_on:
      api: {condition: service_healthy}
    healthcheck:
      test: ["CMD-SHELL", "celery -A phenomvs_worker.app inspect ping -d celery@$$HOSTNAME --timeout 10"]
      interval: 30s
      timeout: 20s
      retries: 3
    stop_grace_period: 2m
    restart: unless-stopped

  worker-traits:
    build: .
    command: ["celery", "-A", "phenomvs_worker.app", "worker", "-Q", "traits", "--concurrency", "2",
              "--without-gossip", "--without-mingle"]
    environment: *service-env
    volumes:
      - artifacts:/data
    depends_on:
      api: {condition: service_healthy}
    healthcheck:
      test: ["CMD-SHELL", "celery -A phenomvs_worker.app inspect ping -d celery@$$HOSTNAME --timeout 10"]
      interval: 30s
      timeout: 20s
      retries: 3
    stop_grace_period: 2m
    restart: unless-stopped

  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: phenomvs
      POSTGRES_PASSWORD: phenomvs
      POSTGRES_DB: phenomvs
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U phenomvs"]
      interval: 5s
      retries: 10
    restart: unless-stopped

  redis:
    image: redis:7
    # Append-only file: queued jobs survive a Redis restart.
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10
    restart: unless-stopped

volumes:
  artifacts:
  pgdata:
  redisdata:
