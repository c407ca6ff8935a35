# trajlib: two commands for a fresh machine, `make demo` and `make test`.
# Both create (or reuse) .venv from the project's own files and, when run as root,
# route the multicast groups through loopback so nothing leaves this machine.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test venv net lcmtypes bench libraries clean

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c requirements.lock -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

net:
	@scripts/route-multicast.sh

demo: venv net
	$(BIN)/trajlib demo

test: venv net
	$(BIN)/python -m pytest -q

bench: venv net
	$(BIN)/trajlib bench

# Record the shipped demonstrations again (data/libraries; a few minutes, not part of `make test`).
libraries: venv
	$(BIN)/python -m tools.demonstrator build data/libraries

# Regenerate the committed Python from lcmtypes/*.lcm (tests check they agree).
lcmtypes: venv
	$(BIN)/python -m tools.lcmgen lcmtypes

clean:
	rm -rf $(VENV) build *.egg-info
