# The README's commands. Each does its own set-up (tools/setup_env.sh, idempotent).
SHELL := /bin/bash
RUN := tools/shell

.PHONY: setup test lint bench bench-ros shell

setup:
	tools/setup_env.sh

test:
	$(RUN) python -m pytest tests

lint:
	$(RUN) ruff check --select F,E501,B007,B023,UP017 training ros_ws/src tests

bench:
	$(RUN) python tests/benchmarks/bench_sim.py

bench-ros:
	$(RUN) python tests/benchmarks/bench_ros_graph.py

shell:
	$(RUN)
