# Three afdi replicas on one PostgreSQL, behind nginx (`docker compose up --build`; the page and
# the API on http://localhost:8080). Every replica gets the same store URL and the same token;
# any of them answers any request (README, "Several replicas on PostgreSQL").
#
#   AFDI_TOKEN=$(openssl rand -hex 24) docker compose up --build
#
# The database's password and the token come from the environment (with a development default
# for the password only): set both for anything but a trial on one machine.
name: afdi

x-afdi: &afdi
  build: .
  image: afdi:latest
  command: ["serve", "--max-running-jobs", "1"]
  environment:
    AFDI_STORE: postgres://afdi:${AFDI_DB_PASSWORD:-afdi-dev-only}@db:5432/afdi
    AFDI_TOKEN: ${AFDI_TOKEN:?set AFDI_TOKEN (at least 16 visible characters)}
    AFDI_ADDR: 0.0.0.0:8080
    RUST_LOG: info
  depends_on:
    db:
      condition: service_healthy
  restart: unless-stopped

services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: afdi
      POSTGRES_PASSWORD: ${AFDI_DB_PASSWORD:-afdi-dev-only}
      POSTGRES_DB: afdi
    volumes:
      - db-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "afdi", "-d", "afdi"]
      interval: 2s
      timeout: 3s
      retries: 30
    restart: unless-stopped

  afdi-a: *afdi
  afdi-b: *afdi
  afdi-c: *afdi

  lb:
    image: nginx:1.27
    volumes:
      - ./deploy/nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8080:8080"
    depends_on:
      - afdi-a
      - afdi-b
      - afdi-c
    restart: unless-stopped

volumes:
  db-data:
