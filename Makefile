# The README's commands. Each does its own set-up (tools/setup_env.sh, idempotent).
SHELL := /bin/bash
RUN := tools/shell

.PHONY: setup test bench bench-ros shell

setup:
	tools/setup_env.sh

test:
	$(RUN) python -m pytest tests

bench:
	$(RUN) python tests/benchmarks/bench_sim.py

bench-ros:
	$(RUN) python tests/benchmarks/bench_ros_graph.py

shell:
	$(RUN)
