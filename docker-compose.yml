# SwarmVLM's distributed stack in containers: one Zenoh router, the perception service and its
# bridge, the PyBullet world and its camera, the drone and robot agents, each a `swarmvlm`
# sub-command joined to the router as a Zenoh client. docs/DEPLOY.md tells the whole story.
#
#   docker compose up                                            # the whole stack, case4
#   docker compose up --abort-on-container-exit --exit-code-from world   # one run, then stop
#   docker compose --profile gpu up -d perception-gpu            # the VLM backend (NVIDIA GPU)
#   SWARMVLM_PERCEPTION_URL=http://perception-gpu:8080 docker compose --profile gpu up
#   curl -s -F image=@docs/frames/case2_good.png http://127.0.0.1:8080/v1/perceive
#
# Variables read from the shell or a .env file beside this file (all optional):
#   SWARMVLM_FLEET (default), SWARMVLM_TIMING (lockstep), SWARMVLM_ZENOH_LEASE_MS (2000),
#   SWARMVLM_STALE_S (0.3), SWARMVLM_SCENARIO (case4), SWARMVLM_PERCEPTION_URL
#   (http://perception:8080), SWARMVLM_BRIDGE_TIMEOUT_S (5.0), SWARMVLM_PERCEPTION_ADMIN_TOKEN
#   (unset: case changes disabled), SWARMVLM_VLM_MODEL (allenai/Molmo2-8B).
#
# Timing: lockstep by default. On one host the stack is a demonstration and an integration
# check, and lockstep makes it one: the world advances only when every agent (and, on frame
# ticks, the camera and the perception bridge) has answered, so the run is deterministic and
# identical to `swarmvlm sim` and `swarmvlm up` whatever the containers' scheduling, and its
# summary can be compared with theirs. Real vehicles run realtime (SWARMVLM_TIMING=realtime).
#
# Checked statically only (tests/test_deploy.py: `docker-compose config`, every command and
# flag against `swarmvlm <cmd> --help`, every variable against what the code reads); the images
# have never been built here.

x-bus-env: &bus-env
  # how every swarmvlm process joins the bus (shared/bus BusConfig.from_env, swarmvlm/cli)
  SWARMVLM_ZENOH_MODE: client
  SWARMVLM_ZENOH_CONNECT: tcp/router:7447
  SWARMVLM_ZENOH_MULTICAST: "0"
  # transport lease [ms]: a frozen process is dropped, and its liveliness token gone, this late
  SWARMVLM_ZENOH_LEASE_MS: ${SWARMVLM_ZENOH_LEASE_MS:-2000}
  SWARMVLM_FLEET: ${SWARMVLM_FLEET:-default}
  SWARMVLM_TIMING: ${SWARMVLM_TIMING:-lockstep}

x-agents-build: &agents-build
  context: .
  dockerfile: docker/agents.Dockerfile

x-sim-build: &sim-build
  context: .
  dockerfile: docker/sim.Dockerfile

x-perception-build: &perception-build
  context: .
  dockerfile: docker/perception.Dockerfile

x-router-healthy: &router-healthy
  router:
    condition: service_healthy

services:
  router:
    # the Zenoh router; its tag is the eclipse-zenoh version pinned in pyproject.toml
    image: eclipse/zenoh:1.10.2
    # the image's entrypoint runs zenohd with these arguments
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh:/etc/zenoh:ro
    ports:
      # boards on the LAN connect here
      - "7447:7447"
      # the REST API (enabled by router.json5), on the host's loopback only
      - "127.0.0.1:8000:8000"
    healthcheck:
      # busybox wget (the image is Alpine): the router answers for its own admin space
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/*/router"]
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 5s
    restart: unless-stopped

  perception:
    # the perception service, detector backend (CPU)
    build: *perception-build
    image: swarmvlm/perception:0.1.0
    command: ["swarmvlm", "serve", "--backend", "detector", "--host", "0.0.0.0", "--port", "8080"]
    environment:
      SWARMVLM_PERCEPTION_CASES_PATH: /var/lib/swarmvlm/cases.json
      # unset or empty: PUT/DELETE /v1/cases are disabled
      SWARMVLM_PERCEPTION_ADMIN_TOKEN: ${SWARMVLM_PERCEPTION_ADMIN_TOKEN:-}
    volumes:
      - perception-state:/var/lib/swarmvlm
    ports:
      - "127.0.0.1:8080:8080"
    healthcheck:
      # ready: backend, MiniLM and the index loaded (503 until then)
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=3)"
      interval: 5s
      timeout: 5s
      retries: 12
      start_period: 60s
    restart: unless-stopped

  perception-gpu:
    # the VLM backend on an NVIDIA GPU (4-bit where bitsandbytes can); only with --profile gpu
    profiles: ["gpu"]
    build:
      context: .
      dockerfile: docker/perception-gpu.Dockerfile
    image: swarmvlm/perception-gpu:0.1.0
    command: ["swarmvlm", "serve", "--backend", "vlm", "--host", "0.0.0.0", "--port", "8080"]
    environment:
      # the model is loaded from this cache only (never downloaded by the service)
      HF_HOME: /models/hf
      SWARMVLM_VLM_MODEL: ${SWARMVLM_VLM_MODEL:-allenai/Molmo2-8B}
      SWARMVLM_PERCEPTION_CASES_PATH: /var/lib/swarmvlm/cases.json
      SWARMVLM_PERCEPTION_ADMIN_TOKEN: ${SWARMVLM_PERCEPTION_ADMIN_TOKEN:-}
    volumes:
      - hf-cache:/models/hf
      - perception-gpu-state:/var/lib/swarmvlm
    ports:
      - "127.0.0.1:8081:8080"
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/readyz', timeout=3)"
      interval: 10s
      timeout: 5s
      retries: 30
      # loading an 8B model from disk takes minutes
      start_period: 600s
    restart: unless-stopped

  bridge:
    # camera frames to the perception service, its answers back as parameters. It needs the
    # bus and httpx, which only the perception extra brings: it runs from that image.
    build: *perception-build
    image: swarmvlm/perception:0.1.0
    command:
      - swarmvlm
      - perception-bridge
      - --period-s
      - "1.0"
      - --min-gap-s
      - "0.5"
      - --timeout-s
      - "${SWARMVLM_BRIDGE_TIMEOUT_S:-5.0}"
    environment:
      <<: *bus-env
      # the CPU service by default; http://perception-gpu:8080 for the VLM (--profile gpu)
      SWARMVLM_PERCEPTION_URL: ${SWARMVLM_PERCEPTION_URL:-http://perception:8080}
    depends_on:
      <<: *router-healthy
      perception:
        condition: service_healthy
    restart: unless-stopped

  world:
    # the PyBullet world (headless: DIRECT mode); one run, then it exits
    build: *sim-build
    image: swarmvlm/sim:0.1.0
    command:
      - swarmvlm
      - world
      - --scenario
      - "${SWARMVLM_SCENARIO:-case4}"
      - --camera-hz
      - "1"
      # in lockstep these answer its ticks; it starts once all four are alive
      - --wait-for
      - drone,robot,camera,perception
      - --record
      - /runs/run.mcap
    environment:
      <<: *bus-env
    volumes:
      - runs:/runs
    depends_on:
      <<: *router-healthy
      # the bridge declares itself alive once perception is ready; the world waits 60 s for it
      perception:
        condition: service_healthy
      camera:
        condition: service_started
      bridge:
        condition: service_started
      drone:
        condition: service_started
      robot:
        condition: service_started
    restart: "no"

  camera:
    # renders frames from a mirror of the world kept from the bus
    build: *sim-build
    image: swarmvlm/sim:0.1.0
    # --rate-hz counts in realtime only (lockstep follows the world's frame ticks)
    command: ["swarmvlm", "camera", "--rate-hz", "1", "--encoding", "jpeg", "--lighting", "good"]
    environment:
      <<: *bus-env
    depends_on: *router-healthy
    restart: unless-stopped

  drone:
    build: *agents-build
    image: swarmvlm/agents:0.1.0
    command: ["swarmvlm", "drone", "--stale-s", "${SWARMVLM_STALE_S:-0.3}"]
    environment:
      <<: *bus-env
    depends_on: *router-healthy
    restart: unless-stopped

  robot:
    build: *agents-build
    image: swarmvlm/agents:0.1.0
    command: ["swarmvlm", "robot", "--fallback", "III", "--stale-s", "${SWARMVLM_STALE_S:-0.3}"]
    environment:
      <<: *bus-env
    depends_on: *router-healthy
    restart: unless-stopped

volumes:
  # the perception services' case databases (PUT /v1/cases survives a restart)
  perception-state:
  perception-gpu-state:
  # the Hugging Face cache of perception-gpu (HF_HOME): fill it once, see docs/DEPLOY.md
  hf-cache:
  # the world's MCAP record of the last run
  runs:
