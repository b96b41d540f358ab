# Every CI step is a recipe here; `just` alone runs the everyday check.
# Install just itself with `python3 -m pip install rust-just` (seconds) or
# `cargo install just --locked` (about two minutes).

set shell := ["bash", "-euo", "pipefail", "-c"]

# Property tests run this many sequences per property unless told otherwise.
proptest_cases := env_var_or_default("PROPTEST_CASES", "2000")

# The everyday check: formatting, lints, purity of the core, all tests.
default: fmt-check lint test

# What CI runs on a clean checkout.
ci: fmt-check lint test

# Fly a mission against the simulated vehicle: `just sitl`, `just sitl plane`,
# `just sitl --connect tcpout:127.0.0.1:5760` for an external autopilot SITL.
sitl *ARGS:
    cargo run --quiet -p mxd -- sitl {{ARGS}}

# Python peers used by the interoperability tests (pymavlink).
deps:
    python3 -m pip install --quiet --disable-pip-version-check pymavlink

# All tests; property tests run `proptest_cases` sequences per property with a
# fixed seed so a CI failure reproduces locally.
test: deps
    PROPTEST_CASES={{proptest_cases}} PROPTEST_RNG_SEED=${PROPTEST_RNG_SEED:-20261213} cargo test --workspace

# Longer property-based fuzzing of the state machines with a fresh seed.
fuzz cases="50000":
    PROPTEST_CASES={{cases}} cargo test --release -p mxd-core --test fuzz_executor

fmt:
    cargo fmt --all

fmt-check:
    cargo fmt --all -- --check

lint: purity
    cargo clippy --workspace --all-targets -- -D warnings

# The flight core must stay free of runtimes, I/O and clocks.
purity:
    scripts/check-core-purity.sh

# Benchmarks print their figures and how they were measured.
bench:
    cargo bench -p mxd-core
    cargo bench -p mxd-link
    cargo bench -p mxd

# Re-record the conformance fixtures (sitl/conformance/fixtures) from the real autopilot SITL
# binaries in /work/shared/autopilots (or $MXD_AUTOPILOTS); fails if they are missing.
# `just conformance-record --profile px4` records one.
conformance-record *ARGS:
    cargo run --quiet -p mxd-sitl --bin mxd-conformance -- record {{ARGS}}

# Run the conformance probes against the real autopilots and diff against the committed
# fixtures: catches drift of the real autopilots (about 2 minutes for all three on 2 cores).
conformance-live *ARGS:
    cargo run --quiet -p mxd-sitl --bin mxd-conformance -- live {{ARGS}}
