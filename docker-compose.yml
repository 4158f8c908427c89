# A lab server: PostgreSQL plus the TidySim study server (REST API on 8000, 3D simulator on 8080).
#   docker compose up -d
#   docker compose exec app tidysim admin create-key alice
# Put a TLS-terminating reverse proxy in front and set TIDYSIM_PUBLIC_URL / TIDYSIM_UI_PUBLIC_URL
# to the addresses participants reach.
services:
  db:
    image: postgres:16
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

  app:
    image: python:3.11-slim
    working_dir: /app
    volumes:
      - .:/app
      - appdata:/app/.tidysim
    environment:
      TIDYSIM_DATABASE_URL: postgresql+psycopg://tidysim:${TIDYSIM_DB_PASSWORD:-change-me}@db:5432/tidysim
      TIDYSIM_HOST: 0.0.0.0
      TIDYSIM_PUBLIC_URL: ${TIDYSIM_PUBLIC_URL:-http://localhost:8000}
      # Point this at PyTorch's CPU wheel index to avoid the multi-GB CUDA build on a GPU-less server.
      TORCH_INDEX_URL: ${TORCH_INDEX_URL:-}
    # Pinned torch first (an unpinned torch pulls whatever build is newest), then the package,
    # then migrate (PostgreSQL is never upgraded implicitly) and serve.
    command: >
      sh -c "pip install --quiet torch==2.13.0 $${TORCH_INDEX_URL:+--index-url $$TORCH_INDEX_URL} &&
             pip install --quiet -e . &&
             tidysim db upgrade &&
             tidysim serve"
    ports:
      - "8000:8000"
      - "8080:8080"
    depends_on:
      db:
        condition: service_healthy
    restart: unless-stopped

volumes:
  pgdata:
  appdata:
