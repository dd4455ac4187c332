# syntax=docker/dockerfile:1
#
# The simulator's image: `swarmvlm world` (PyBullet, headless: DIRECT mode, the CPU renderer)
# and `swarmvlm camera`. The base install and the `sim` extra (the bus, PyBullet, MCAP,
# matplotlib, Pillow); no PyTorch.
#
#   docker build -f docker/sim.Dockerfile -t swarmvlm/sim:0.1.0 .
#
# Multi-arch: the base is published for linux/amd64 and linux/arm64. PyBullet has wheels for
# amd64 only; on arm64 pip compiles it from its source, which is why the build stage has a
# compiler (it takes several minutes under emulation, and never reaches the final image):
#
#   docker buildx build --platform linux/amd64,linux/arm64 \
#       -f docker/sim.Dockerfile -t REGISTRY/swarmvlm/sim:0.1.0 --push .

FROM python:3.11.7-slim-bookworm AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN apt-get update \
    && apt-get install -y --no-install-recommends build-essential \
    && rm -rf /var/lib/apt/lists/*
RUN python -m venv /opt/venv
WORKDIR /src
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY agents ./agents
COPY sim ./sim
COPY services ./services
COPY evaluation ./evaluation
COPY swarmvlm ./swarmvlm
RUN /opt/venv/bin/pip install ".[sim]"

FROM python:3.11.7-slim-bookworm
RUN groupadd --system --gid 10001 swarmvlm \
    && useradd --system --uid 10001 --gid 10001 --create-home --home-dir /home/swarmvlm \
       --shell /usr/sbin/nologin swarmvlm \
    && install -d -o 10001 -g 10001 /runs
COPY --from=build /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    MPLBACKEND=Agg
USER 10001:10001
WORKDIR /home/swarmvlm
CMD ["swarmvlm", "--help"]
