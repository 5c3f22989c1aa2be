# The production stack of PhenoMVS.
# Today it holds the infrastructure the service will run on; the HTTP API
# (services/api) and the Celery workers (services/worker) join it with the
# service issue. Start with: docker compose up -d
name: phenomvs

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: phenomvs
      POSTGRES_PASSWORD: phenomvs
      POSTGRES_DB: phenomvs
    volumes:
      - pgdata:/var/lib/postgresql/data
    ports:
      - "127.0.0.1:5432:5432"
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U phenomvs"]
      interval: 5s
      retries: 10

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    ports:
      - "127.0.0.1:6379:6379"
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10

volumes:
  pgdata:
  redisdata:
