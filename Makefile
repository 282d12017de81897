# bpp cell. `make demo` runs the main job, `make test` passes the tests; both set up first.
SHELL := /bin/bash
.DEFAULT_GOAL := help

# Network rule: every DDS participant stays on loopback.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

DEMO_OUT ?= out/demo

.PHONY: help setup test demo bench faults clean

help:
	@echo "make setup   create .venv, install pinned requirements, build ros2_ws (idempotent)"
	@echo "make demo    run the main job: the packing cell end to end (writes $(DEMO_OUT))"
	@echo "make test    colcon test of every package + cross-package tests in tests/"
	@echo "make bench   print speed and quality figures (bpp bench)"
	@echo "make faults  run the fault-injection matrix over the graph (bpp faults)"
	@echo "make clean   remove build outputs (keeps .venv)"

setup:
	@scripts/setup.sh

test: setup
	@scripts/test.sh

demo: setup
	./bpp demo --out $(DEMO_OUT)

bench: setup
	./bpp bench

faults: setup
	./bpp faults --out out/faults

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log
