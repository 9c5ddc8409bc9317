# Entry points; each one runs the idempotent set-up first, so a fresh machine needs nothing else.
SHELL := /bin/bash
ENV := eval "$$(bash scripts/setup.sh)"
BUNDLE ?= target/default-bundle
PRESET ?= small

.PHONY: setup build run test bench

setup:
	@bash scripts/setup.sh >/dev/null

build:
	@$(ENV) && cargo build --release --locked

# The main job on the bundled default: an untrained `small` bundle with robomimic's two
# cameras, inspected, then scored by the benchmark.
run: build
	@$(ENV) && ./target/release/lps init --preset $(PRESET) --action-dim 7 \
	    --camera agentview_image --camera robot0_eye_in_hand_image --out $(BUNDLE)
	@$(ENV) && ./target/release/lps inspect $(BUNDLE)
	@$(ENV) && ./target/release/lps bench --presets $(PRESET) --batches 16,64,400 --threads 1 --iters 10

test:
	@$(ENV) && cargo test --release --locked

# The full benchmark table of BENCHMARKS.md.
bench: build
	@$(ENV) && ./target/release/lps bench --presets small,paper --batches 16,64,400 --threads 1,2 --precisions f32,bf16 --iters 30
