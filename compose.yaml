# WAITR-KG behind PostgreSQL and a shared Oxigraph server (README "Deployment with Docker").
#   export WAITR_DB_PASSWORD=...                                   the database's password
#   docker compose build                                           both images, from ./Dockerfile
#   docker compose run --rm migrate waitr keys create --role admin  the first API key
#   docker compose up -d                                           PostgreSQL, store, migration, 2 APIs
# BASE_IMAGE (default python:3.11-slim-bookworm) is the Dockerfile's base for both images.
x-api-build: &api-build
  context: .
  target: api
  args:
    BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}

x-waitr-env: &waitr-env
  WAITR_DATABASE_URL: postgresql+psycopg://waitr:${WAITR_DB_PASSWORD:?set WAITR_DB_PASSWORD}@postgres:5432/waitr
  WAITR_STORE_URL: http://oxigraph:7878
  WAITR_LOG_LEVEL: ${WAITR_LOG_LEVEL:-INFO}

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: waitr
      POSTGRES_DB: waitr
      POSTGRES_PASSWORD: ${WAITR_DB_PASSWORD:?set WAITR_DB_PASSWORD}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "waitr", "-d", "waitr"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  oxigraph:
    build:
      context: .
      target: oxigraph
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}
    image: waitr-oxigraph
    volumes:
      - kg:/data
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:7878/query?query=ASK%7B%7D', timeout=4)"]
      interval: 10s
      timeout: 5s
      retries: 6
    restart: unless-stopped

  # One-shot: brings the schema to head, then exits; the APIs start only after it succeeded.
  migrate:
    build: *api-build
    image: waitr-kg
    command: ["waitr", "db", "upgrade"]
    environment: *waitr-env
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  api:
    build: *api-build
    image: waitr-kg
    command: ["waitr", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment: *waitr-env
    volumes:
      # An upload to POST /v1/ingest may be ingested by any replica.
      - uploads:/data/uploads
    deploy:
      replicas: 2
    # One host port per replica (up to ten); put a load balancer in front of them.
    ports:
      - "8000-8009:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
      postgres:
        condition: service_healthy
      oxigraph:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4)"]
      interval: 10s
      timeout: 5s
      start_period: 60s
      retries: 3
    restart: unless-stopped

volumes:
  pgdata:
  kg:
  uploads:
