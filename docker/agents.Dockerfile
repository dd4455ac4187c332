# syntax=docker/dockerfile:1
#
# The agents' image: `swarmvlm drone` and `swarmvlm robot`, what goes on a board. The base
# install (numpy, pydantic, PyYAML, Typer) and the `agents` extra (the bus, eclipse-zenoh)
# only: no PyTorch, no PyBullet, no web stack (tests/test_deploy.py keeps it so).
#
#   docker build -f docker/agents.Dockerfile -t swarmvlm/agents:0.1.0 .
#   docker run --rm swarmvlm/agents:0.1.0 swarmvlm drone --connect tcp/ROUTER:7447
#
# Multi-arch: python:3.11.7-slim-bookworm is published for linux/amd64 and linux/arm64, and
# every package this image installs has wheels for both, so one command builds both:
#
#   docker buildx build --platform linux/amd64,linux/arm64 \
#       -f docker/agents.Dockerfile -t REGISTRY/swarmvlm/agents:0.1.0 --push .
#
# The base tag is exact (the interpreter the project is tested on); pin its digest too
# (python:3.11.7-slim-bookworm@sha256:...) where builds must be bit-for-bit repeatable.

FROM python:3.11.7-slim-bookworm AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/venv
WORKDIR /src
# the project's metadata and its packages (the command line registers every group's commands
# at start, so every package is installed; only the extras decide what is heavy)
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY agents ./agents
COPY sim ./sim
COPY services ./services
COPY evaluation ./evaluation
COPY swarmvlm ./swarmvlm
RUN /opt/venv/bin/pip install ".[agents]"

FROM python:3.11.7-slim-bookworm
RUN groupadd --system --gid 10001 swarmvlm \
    && useradd --system --uid 10001 --gid 10001 --create-home --home-dir /home/swarmvlm \
       --shell /usr/sbin/nologin swarmvlm
COPY --from=build /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1
USER 10001:10001
WORKDIR /home/swarmvlm
CMD ["swarmvlm", "--help"]
