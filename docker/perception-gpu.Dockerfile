# syntax=docker/dockerfile:1
#
# The perception service on an NVIDIA GPU: `swarmvlm serve --backend vlm`, a Hugging Face
# image-text-to-text model (Molmo2 by default) in 4-bit through bitsandbytes. The base install
# and the `perception` and `gpu` extras.
#
#   docker build -f docker/perception-gpu.Dockerfile -t swarmvlm/perception-gpu:0.1.0 .
#
# CUDA: torch==2.13.0 from PyPI is built for CUDA 13 and brings its own CUDA libraries (the
# nvidia-*-cu13 wheels); the base image matches that major version, and the host needs an
# NVIDIA driver for CUDA 13 (580 or newer) and the NVIDIA Container Toolkit. Ubuntu 24.04's
# Python is 3.12, which the project supports (requires-python >= 3.11).
#
# The model is not in the image: the service loads it from HF_HOME only (a named volume in
# docker-compose.yml; docs/DEPLOY.md shows how to fill it once).
#
# Multi-arch: linux/amd64 only (arm64 GPU boards such as Jetson need NVIDIA's L4T images).

FROM nvidia/cuda:13.0.2-runtime-ubuntu24.04 AS build
ENV DEBIAN_FRONTEND=noninteractive \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-venv \
    && rm -rf /var/lib/apt/lists/*
RUN python3 -m venv /opt/venv
WORKDIR /src
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY agents ./agents
COPY sim ./sim
COPY services ./services
COPY evaluation ./evaluation
COPY swarmvlm ./swarmvlm
RUN /opt/venv/bin/pip install ".[perception,gpu]"

FROM nvidia/cuda:13.0.2-runtime-ubuntu24.04
ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 swarmvlm \
    && useradd --system --uid 10001 --gid 10001 --create-home --home-dir /home/swarmvlm \
       --shell /usr/sbin/nologin swarmvlm \
    && install -d -o 10001 -g 10001 /var/lib/swarmvlm /models/hf
COPY --from=build /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HF_HOME=/models/hf \
    HF_HUB_OFFLINE=1 \
    SWARMVLM_PERCEPTION_CASES_PATH=/var/lib/swarmvlm/cases.json
USER 10001:10001
WORKDIR /home/swarmvlm
EXPOSE 8080
CMD ["swarmvlm", "serve", "--backend", "vlm", "--host", "0.0.0.0", "--port", "8080"]
