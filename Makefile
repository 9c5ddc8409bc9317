# Entry points; each one runs the idempotent set-up first, so a fresh machine needs nothing else.
SHELL := /bin/bash
ENV := eval "$$(bash scripts/setup.sh)"

.PHONY: setup build run test lint bench image smoke

setup:
	@bash scripts/setup.sh >/dev/null

build:
	@$(ENV) && cargo build --release --locked

# The main job on the bundled default: serve the trained `small` Panda Lift bundle
# (bundles/lift-panda-small) and steer with it from a client loop on the shared Panda demos'
# frames; see scripts/run-demo.sh.
run: build
	@$(ENV) && bash scripts/run-demo.sh

# The kernel and fused-rollout tests also run once in the dev profile, with debug assertions on
# (the release run compiles them out).
test:
	@$(ENV) && cargo test --release --locked
	@$(ENV) && cargo test --locked --lib -- steer::kernels:: steer::tests::rollouts::
	@eval "$$(bash scripts/setup.sh --lerobot)" && "$$LPS_PYTHON" -m pytest -q clients/python/tests tests/deploy tests/bench tests/packaging tests/layout

# rustfmt and clippy, warnings as errors (CI runs it after `make test`).
lint:
	@$(ENV) && cargo fmt --check && cargo clippy --release --locked --all-targets -- -D warnings

# The container image, built and checked with podman (see deploy/build-image.sh).
image:
	@bash deploy/build-image.sh

# The full benchmark table of BENCHMARKS.md.
bench: build
	@$(ENV) && ./target/release/lps bench --presets small,paper --batches 16,64,400 --threads 1,2 --precisions f32,bf16 --iters 30

# The robosuite benchmark at smoke scale (CI runs it after `make test`); --scale cpu|full too.
smoke:
	@bash bench/robosuite/run.sh --scale smoke
