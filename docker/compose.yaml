# quadgrasp demo cell: a Zenoh router, two grasp service replicas (svc-a, svc-b) sharing the
# cell's queries, and one camera replaying demo frames.
#   docker compose -f docker/compose.yaml up --build
# See docker/README.md.
name: quadgrasp

# One image for the service and the camera (the camera overrides the entrypoint).
x-quadgrasp-build: &quadgrasp-build
  context: ..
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
    ports:
      - "7447:7447/tcp"   # clients on the host connect to tcp/127.0.0.1:7447

  grasp-service:
    build: *quadgrasp-build
    image: quadgrasp:dev
    restart: unless-stopped
    logging: *logging
    depends_on:
      - zenohd
    command: ["--config", "/etc/quadgrasp/service.toml"]
    volumes:
      - ./service.toml:/etc/quadgrasp/service.toml:ro
    environment:
      QUADGRASP_CELL: cell0
    # The image's probe expects a peer listening on 127.0.0.1:7447; this service is a client
    # of zenohd, so ask through the router instead, and ask this replica (--service-id).
    healthcheck:
      test: ["CMD-SHELL", "grasp-client health --connect tcp/zenohd:7447 --cell $${QUADGRASP_CELL} --service-id svc-a --timeout 3"]
      interval: 30s
      timeout: 10s
      start_period: 15s
      retries: 3

  # A second replica of the same cell: its own service_id (service-b.toml), same router.
  # Clients spread queries over the live replicas (docs/protocol.md, "Discovery").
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
    environment:
      QUADGRASP_CELL: cell0
    healthcheck:
      test: ["CMD-SHELL", "grasp-client health --connect tcp/zenohd:7447 --cell $${QUADGRASP_CELL} --service-id svc-b --timeout 3"]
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
    # --loop: replay the demo frames forever (without it publish exits after one pass).
    command: ["publish", "/data/demo", "--camera", "cam0", "--fps", "10",
              "--connect", "tcp/zenohd:7447", "--cell", "cell0", "--loop"]
    healthcheck:
      disable: true
