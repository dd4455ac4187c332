# SwarmVLM: `make run` runs a whole scenario, `make test` runs the test suite.
# Both create .venv and install the project into it on first use.

PY      := .venv/bin/python
STAMP   := .venv/.installed
EXTRAS  := sim,agents,perception,mavlink,eval,ray,live,dev
RUN_DIR := runs

.PHONY: run test lint bench clean compose-client

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $(STAMP)

## run: the case4 scenario end to end on the whole stack (router, world, camera and
##      both agents as separate processes over Zenoh on loopback), then its figure
run: $(STAMP)
	mkdir -p $(RUN_DIR)
	.venv/bin/swarmvlm up --scenario case4 --camera-hz 1 --record $(RUN_DIR)/case4.mcap
	.venv/bin/swarmvlm plot $(RUN_DIR)/case4.mcap --out $(RUN_DIR)/case4.png --velocity

## test: the whole test suite (what CI runs)
test: $(STAMP) compose-client
	$(PY) -m pytest -q

# The compose checks need Debian's docker-compose client (no Docker engine): install it where
# apt-get can (as root), else say that tests/test_deploy.py will skip that one check.
compose-client:
	@command -v docker-compose >/dev/null 2>&1 || { \
	  [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  { apt-get install -y -q docker-compose >/dev/null 2>&1 || \
	    { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q docker-compose >/dev/null 2>&1; }; }; \
	} || echo "note: no docker-compose client; tests/test_deploy.py skips 'docker-compose config'"

## lint: ruff and mypy
lint: $(STAMP)
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/mypy shared agents sim services evaluation swarmvlm

## bench: the benchmarks under bench/ (not part of the tests)
bench: $(STAMP)
	$(PY) bench/replicas.py
	$(PY) bench/families.py --seeds 100 --workers 2

clean:
	rm -rf .venv $(RUN_DIR) .pytest_cache .ruff_cache .mypy_cache
