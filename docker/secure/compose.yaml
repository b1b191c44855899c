# A secured quadgrasp cell: TLS only, a login for every session, and the router's access
# control deciding who may publish frames, plan, read results or serve. First:
#   sh docker/secure/make-certs.sh
#   docker compose -f docker/secure/compose.yaml up --build
# See docker/README.md ("A secured cell") and docs/security.md.
name: quadgrasp-secure

x-quadgrasp-build: &quadgrasp-build
  context: ../..
  dockerfile: docker/Dockerfile

# Docker keeps a container's output forever by default (json-file, no rotation); the service
# logs a line per plan, so a cell left running for months would fill the disk: each
# container keeps its newest 5 x 10 MB.
x-logging: &logging
  driver: json-file
  options:
    max-size: "10m"
    max-file: "5"

services:
  zenohd:
    image: eclipse/zenoh:1.10.0
    init: true
    restart: unless-stopped
    logging: *logging
    command: ["-c", "/etc/zenoh/zenohd.json5"]
    volumes:
      - ./zenohd.json5:/etc/zenoh/zenohd.json5:ro
      - ./certs/zenohd:/etc/zenoh/certs:ro
    ports:
      - "7447:7447/tcp"   # clients on the host connect to tls/localhost:7447

  grasp-service-a:
    build: *quadgrasp-build
    image: quadgrasp:dev
    restart: unless-stopped
    logging: *logging
    depends_on:
      - zenohd
    command: ["--config", "/etc/quadgrasp/service.toml"]
    volumes:
      - ./service-a.toml:/etc/quadgrasp/service.toml:ro
      - ./certs/svc-a:/etc/quadgrasp/certs:ro
    environment:
      QUADGRASP_CELL: cell0
    healthcheck:
      test: ["CMD-SHELL", "grasp-client health --connect tls/zenohd:7447 --cell $${QUADGRASP_CELL} --service-id svc-a --tls-root-ca /etc/quadgrasp/certs/ca.pem --user svc-a --password-file /etc/quadgrasp/certs/password --timeout 3"]
      interval: 30s
      timeout: 10s
      start_period: 15s
      retries: 3

  grasp-service-b:
    build: *quadgrasp-build
    image: quadgrasp:dev
    restart: unless-stopped
    logging: *logging
    depends_on:
      - zenohd
    command: ["--config", "/etc/quadgrasp/service.toml"]
    volumes:
      - ./service-b.toml:/etc/quadgrasp/service.toml:ro
      - ./certs/svc-b:/etc/quadgrasp/certs:ro
    environment:
      QUADGRASP_CELL: cell0
    healthcheck:
      test: ["CMD-SHELL", "grasp-client health --connect tls/zenohd:7447 --cell $${QUADGRASP_CELL} --service-id svc-b --tls-root-ca /etc/quadgrasp/certs/ca.pem --user svc-b --password-file /etc/quadgrasp/certs/password --timeout 3"]
      interval: 30s
      timeout: 10s
      start_period: 15s
      retries: 3

  camera:
    build: *quadgrasp-build
    image: quadgrasp:dev
    restart: unless-stopped
    logging: *logging
    depends_on:
      - zenohd
    entrypoint: ["grasp-client"]
    command: ["publish", "/data/demo", "--camera", "cam0", "--fps", "10",
              "--connect", "tls/zenohd:7447", "--cell", "cell0", "--loop",
              "--tls-root-ca", "/etc/quadgrasp/certs/ca.pem",
              "--user", "cam0", "--password-file", "/etc/quadgrasp/certs/password"]
    volumes:
      - ./certs/cam0:/etc/quadgrasp/certs:ro
    healthcheck:
      disable: true
