# syntax=docker/dockerfile:1
# quadgrasp grasp service (and the grasp-client CLI), built from the repository root:
#   docker build -f docker/Dockerfile -t quadgrasp:dev .
# See docker/README.md.

FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    QUADGRASP_CELL=cell0

WORKDIR /src

# The lean client first (the service depends on it), then the project.
COPY clients/python/ clients/python/
RUN pip install ./clients/python

COPY pyproject.toml README.md ./
COPY planner_core/ planner_core/
COPY service/ service/
RUN pip install .

# Demo frames for the compose camera (grasp-client publish /data/demo): the bundled demo tray
# (four parts) and single parts of several classes rendered by planner_core.scenes, 640x480.
COPY service/data/demo_tray.png /data/demo/00_tray.png
RUN python - <<'PY'
from pathlib import Path

import cv2

from planner_core.scenes import demo_scene

out = Path("/data/demo")
for i, name in enumerate(("square", "u_shape", "washer", "l_shape", "brace"), start=1):
    cv2.imwrite(str(out / f"{i:02d}_{name}.png"), demo_scene(name, angle_rad=0.2 * i, seed=i).image)
PY

RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/quadgrasp \
        --shell /usr/sbin/nologin quadgrasp
USER quadgrasp:quadgrasp
WORKDIR /home/quadgrasp

# The Zenoh port of a service run as a peer listening on tcp/0.0.0.0:7447 (see README.md).
EXPOSE 7447

# Standalone (peer listening on 7447) health probe; compose.yaml overrides it to go through
# the router.
HEALTHCHECK --interval=30s --timeout=10s --start-period=15s --retries=3 \
    CMD grasp-client health --connect tcp/127.0.0.1:7447 --cell $QUADGRASP_CELL --timeout 3 || exit 1

ENTRYPOINT ["grasp-service"]
CMD ["--config", "/etc/quadgrasp/service.toml"]
