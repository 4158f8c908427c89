# A study server for many participants: PostgreSQL, N app hosts (replicas) and nginx in front.
#   docker compose up -d --build                   # 2 app hosts; TIDYSIM_REPLICAS=4 for four
#   docker compose exec app tidysim admin create-key alice
#   docker compose exec app tidysim hosts          # the live hosts
# Participants reach the proxy: port 8000 (landing pages, REST API) and 8080 (3D app, websockets).
# Put TLS in front of both (docs/running-a-study.md, "Several hosts") and set TIDYSIM_PUBLIC_URL /
# TIDYSIM_UI_PUBLIC_URL to the addresses participants reach.
x-app-environment: &app-environment
  TIDYSIM_DATABASE_URL: postgresql+psycopg://tidysim:${TIDYSIM_DB_PASSWORD:-change-me}@db:5432/tidysim
  TIDYSIM_HOST: 0.0.0.0
  TIDYSIM_PUBLIC_URL: ${TIDYSIM_PUBLIC_URL:-http://localhost:8000}
  TIDYSIM_UI_PUBLIC_URL: ${TIDYSIM_UI_PUBLIC_URL:-http://localhost:8080}
  TIDYSIM_WORKERS: ${TIDYSIM_WORKERS:-1}
  # The enrolment limit counts the client address nginx passes on (X-Forwarded-For, set by
  # the proxy, never the client's own): trust it from the proxy. The app ports are not published.
  FORWARDED_ALLOW_IPS: "*"

services:
  db:
    image: postgres:16
    # each app host keeps up to 40 connections (server/db.py): room for 7 hosts, not the default 100's 2
    command: postgres -c max_connections=300
    environment:
      POSTGRES_USER: tidysim
      POSTGRES_PASSWORD: ${TIDYSIM_DB_PASSWORD:-change-me}
      POSTGRES_DB: tidysim
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U tidysim -d tidysim"]
      interval: 5s
      retries: 10
    restart: unless-stopped

  # Migrates once before any app host starts (PostgreSQL is never upgraded implicitly, and N
  # hosts must not race to do it).
  migrate:
    build:
      context: .
      dockerfile: deploy/Dockerfile
    image: tidysim-app
    environment: *app-environment
    command: tidysim db upgrade
    depends_on:
      db:
        condition: service_healthy
    restart: "no"

  # Each replica is a host (TIDYSIM_HOST_ID defaults to the container's name); model versions,
  # hand-off tickets, rate counts and every participant's work are in PostgreSQL, so any host
  # serves any request and a replica can be replaced at any time.
  app:
    image: tidysim-app
    environment: *app-environment
    command: tidysim serve
    deploy:
      replicas: ${TIDYSIM_REPLICAS:-2}
    depends_on:
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

  # The configuration tested by tests/reliability/test_hosts.py with Debian's nginx 1.22.
  proxy:
    image: nginx:1.22
    volumes:
      - ./deploy/nginx.conf:/etc/nginx/conf.d/default.conf:ro
    ports:
      - "8000:8000"
      - "8080:8080"
    depends_on:
      - app
    restart: unless-stopped

volumes:
  pgdata:
