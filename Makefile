# fluctlb: one command per task, the same locally and in CI.
#   make run    build (release) and run the flagship example
#   make test   build, then every test and the lint checks
#   make bench  MLUPS table against the measured copy-bandwidth bound
#   make lint   rustfmt, clippy and rustdoc, all with warnings as errors

CARGO ?= cargo
BIN   := target/release/fluctlb

.PHONY: all build run test test-rust test-long lint bench clean

all: build

build:
	$(CARGO) build --release --locked

run: build
	$(BIN) run examples/fluid_demo.toml --out out/demo

test: build test-rust lint

test-rust:
	$(CARGO) test --release --locked

# Long statistical runs (marked #[ignore] in the test sources).
test-long: build
	$(CARGO) test --release --locked -- --ignored

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --release --locked --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --release --locked --no-deps

bench: build
	$(BIN) bench --size 32 --size 64 --size 128 --threads 1 --threads 2

clean:
	$(CARGO) clean
	rm -rf out
