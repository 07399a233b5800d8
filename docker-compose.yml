# PostgreSQL, a one-shot migration, two API replicas behind HAProxy (port 8000; each replica
# also on its own host port), one worker.
x-drift: &drift
  build: .
  image: driftcomp:latest
  environment: &drift-env
    DRIFT_DATABASE_URL: postgresql+psycopg://drift:drift@db:5432/drift
    DRIFT_ADMIN_TOKEN: ${DRIFT_ADMIN_TOKEN:-change-me}
    DRIFT_LOG_LEVEL: INFO

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: drift
      POSTGRES_PASSWORD: drift
      POSTGRES_DB: drift
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U drift -d drift"]
      interval: 5s
      timeout: 3s
      retries: 20

  migrate:
    <<: *drift
    command: ["drift", "migrate"]
    restart: "no"
    depends_on:
      db:
        condition: service_healthy

  api-a:
    <<: *drift
    command: ["drift", "serve", "--host", "0.0.0.0", "--port", "8000", "--stream-port", "8001"]
    ports:
      - "8001:8000"
      - "8011:8001"
    depends_on:
      migrate:
        condition: service_completed_successfully

  api-b:
    <<: *drift
    command: ["drift", "serve", "--host", "0.0.0.0", "--port", "8000", "--stream-port", "8001"]
    ports:
      - "8002:8000"
      - "8012:8001"
    depends_on:
      migrate:
        condition: service_completed_successfully

  worker:
    <<: *drift
    command: ["drift", "worker"]
    healthcheck:
      disable: true  # no HTTP server in a worker
    depends_on:
      migrate:
        condition: service_completed_successfully

  # WebSocket tunnels, /readyz checks, a device routed by its serial (deploy/haproxy.cfg)
  balancer:
    image: haproxy:2.6
    volumes:
      - ./deploy/haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    environment:
      LB_BIND: "*:8000"
      LB_API_A: api-a:8000
      LB_API_B: api-b:8000
      LB_STREAM_A: api-a:8001
      LB_STREAM_B: api-b:8001
    ports:
      - "8000:8000"
    depends_on:
      api-a:
        condition: service_started
      api-b:
        condition: service_started

volumes:
  pgdata:
