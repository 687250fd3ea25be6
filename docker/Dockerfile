# The rover image: one rover daemon per container (entrypoint `rover-agent run`), configured
# by ROVER_AGENT_* environment variables. The same image runs the MAVLink vehicle simulator
# with `--entrypoint rover-agent` and the command `vehicle-sim ...`.
#
#   docker build -f docker/Dockerfile -t rover-agent .
#
# Two stages: the first builds the package's wheel, the second installs that wheel (not the
# source tree), so the image holds exactly what `pip install rover-agent` gives a user, the
# operator app included (package data). tests/install/test_image_files.py stages the files the
# COPY lines below take and checks that a wheel built from them serves the app.
FROM python:3.11-slim AS build

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
COPY pyproject.toml README.md ./
COPY rover_agent ./rover_agent
RUN pip wheel --no-deps --wheel-dir /wheels .

FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/rover-agent
COPY --from=build /wheels /tmp/wheels
COPY scenarios ./scenarios
COPY examples ./examples
RUN pip install /tmp/wheels/rover_agent-*.whl \
    && rm -rf /tmp/wheels \
    && useradd --system --uid 10001 --home-dir /var/lib/rover-agent --create-home rover

USER rover
ENV ROVER_AGENT_STATE_DIR=/var/lib/rover-agent \
    ROVER_AGENT_HTTP_HOST=0.0.0.0 \
    ROVER_AGENT_HTTP_PORT=8000
VOLUME ["/var/lib/rover-agent"]
EXPOSE 8000

HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD python -c "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status != 200)"

ENTRYPOINT ["rover-agent", "run"]
