# plumb: the two commands of the README.
#   make demo   runs the main job on the embedded default data
#   make test   installs what the tests need (idempotent), checks fmt and clippy, runs every test
#
# Build output goes outside the checkout unless CARGO_TARGET_DIR says otherwise, so CI reruns
# on one machine reuse it.

PLUMB_CACHE ?= $(HOME)/.cache/plumb
export PLUMB_CACHE
CARGO_TARGET_DIR ?= $(PLUMB_CACHE)/target
export CARGO_TARGET_DIR
CARGO ?= cargo

.PHONY: setup build test demo eval-kitchen50 eval-hall eval-hall-preset fuzz bench clean-cache help

help:
	@echo "make demo   - run the main job on the embedded default"
	@echo "make test   - set up everything the tests need, then run all tests"
	@echo "make setup  - only the set-up (apt packages, models, onnxruntime), idempotent"
	@echo "make eval-kitchen50, make eval-hall - the evaluations the READMEs quote (plumb-build eval)"
	@echo "make eval-hall-preset - the 50 x 50 m hall at the paper's ~29k reference views (hours; resumes)"
	@echo "make fuzz   - run the bundle reader fuzz target for FUZZ_SECONDS (default 60)"

setup:
	@scripts/setup.sh

build: setup
	$(CARGO) build --workspace --locked --release

# Gates first: formatting (rustfmt.toml) and clippy with warnings as errors, then every test.
test: setup
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings
	$(CARGO) test --workspace --locked --no-fail-fast

demo: setup
	@scripts/demo.sh

# The evaluations the READMEs quote (report folders in $(PLUMB_CACHE)/eval/).
eval-kitchen50: setup
	@scripts/eval.sh kitchen50
eval-hall: setup
	@scripts/eval.sh hall
eval-hall-preset: setup
	@scripts/eval.sh hall-preset

FUZZ_SECONDS ?= 60
fuzz:
	@scripts/fuzz.sh $(FUZZ_SECONDS)
