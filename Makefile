# The README's commands. Each does its own set-up (tools/setup_env.sh, idempotent).
SHELL := /bin/bash
RUN := tools/shell

.PHONY: setup test bench shell

setup:
	tools/setup_env.sh

test:
	$(RUN) python -m pytest tests

bench:
	$(RUN) python tests/benchmarks/bench_sim.py

shell:
	$(RUN)
