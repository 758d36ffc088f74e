# cellplace at scale on one Docker host: PostgreSQL, the migration step, the API and workers.
#
#   export POSTGRES_PASSWORD=...                 # the database's password (URL-safe characters)
#   export CELLPLACE_API_KEYS=key1,key2          # each key is a tenant
#   export CELLPLACE_SHARE_SECRET=...            # at least 16 characters (share links)
#   docker compose -f deploy/compose.yaml up -d --build
#   docker compose -f deploy/compose.yaml up -d --scale worker=4   # more (or fewer) workers
#
# The API answers on 127.0.0.1:8000 (PUBLISH=0.0.0.0:8000 to open it to the network).
# Every service of cellplace runs the one image of deploy/Dockerfile with another command.

x-cellplace: &cellplace
  image: cellplace:${IMAGE_TAG:-latest}
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  environment: &store
    CELLPLACE_DATABASE_URL: postgresql+psycopg://cellplace:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/cellplace
    CELLPLACE_QUEUE: procrastinate
    CELLPLACE_LOG_LEVEL: ${CELLPLACE_LOG_LEVEL:-info}

services:
  postgres:
    image: postgres:15-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: cellplace
      POSTGRES_DB: cellplace
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U cellplace -d cellplace"]
      interval: 2s
      timeout: 5s
      retries: 30

  # `cellplace migrate`: the schema of this image's version, once, before API and workers.
  migrate:
    <<: *cellplace
    command: ["migrate"]
    restart: "no"
    healthcheck:
      disable: true
    depends_on:
      postgres:
        condition: service_healthy

  # `cellplace serve --api-only`: API processes only (the image's HEALTHCHECK polls /healthz).
  # stop_grace_period: on SIGTERM the supervisor gives its processes DEFAULT_DRAIN_S + 5 = 15 s
  # before SIGKILL (service/supervisor.py); Docker's default of 10 s would cut that short.
  api:
    <<: *cellplace
    command: ["serve", "--api-only"]
    environment:
      <<: *store
      CELLPLACE_API_KEYS: ${CELLPLACE_API_KEYS:?set CELLPLACE_API_KEYS (comma-separated keys)}
      CELLPLACE_SHARE_SECRET: ${CELLPLACE_SHARE_SECRET:?set CELLPLACE_SHARE_SECRET (16+ characters)}
      CELLPLACE_API_PROCESSES: ${CELLPLACE_API_PROCESSES:-2}
    ports:
      - "${PUBLISH:-127.0.0.1:8000}:8000"
    stop_grace_period: 30s
    depends_on:
      migrate:
        condition: service_completed_successfully

  # `cellplace worker`: one worker process per container, `replicas` of them (or --scale).
  # SIGTERM: the job in hand runs on for 10 s, then goes back to the queue; the supervisor
  # SIGKILLs after 15 s, so 30 s of grace keeps Docker's SIGKILL from coming first.
  worker:
    <<: *cellplace
    command: ["worker"]
    environment:
      <<: *store
      CELLPLACE_WORKER_NICE: "0"
    deploy:
      replicas: 2
    stop_grace_period: 30s
    healthcheck:
      disable: true  # no HTTP port in a worker container
    depends_on:
      migrate:
        condition: service_completed_successfully

volumes:
  pgdata:
