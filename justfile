# Every CI step is a recipe here; `just` alone runs the everyday check.
# Install just itself with `python3 -m pip install rust-just` (seconds) or
# `cargo install just --locked` (about two minutes).

set shell := ["bash", "-euo", "pipefail", "-c"]

# Property tests run this many sequences per property unless told otherwise.
proptest_cases := env_var_or_default("PROPTEST_CASES", "2000")

# Real autopilot SITL builds (ardupilot/, px4/), next to the checkout by default.
autopilots := env_var_or_default("MXD_AUTOPILOTS", justfile_directory() / ".." / "shared" / "autopilots")

# The real-autopilot tests select the whole workspace, as `just test` does, so cargo resolves
# the dependencies' features the same way and reuses that build (only two crates' own feature
# differs). Selecting one package resolves them anew and builds tokio and all above it again.
real := "--workspace --features mxd-tests/real-autopilots,mxd/real-autopilots"

# The everyday check: formatting, lints, purity of the core, all tests.
default: fmt-check lint test

# What CI runs on a clean checkout: the everyday check, the unit check, the
# attack suite and the browser console, then every whole flight again against
# the real autopilots. The two builds that fly nothing (the fuzz targets'
# instrumented build with their short runs, and the drone's arm64 package) run
# at the lowest priority beside the real-autopilot flights, which wait on
# SITL's real-time clock: they take the CPU those leave idle, and a failure of
# either fails the run (their output: target/ci/beside-flights.log).
ci: fmt-check lint test systemd-check attack browser
    #!/usr/bin/env bash
    set -euo pipefail
    mkdir -p target/ci
    log=target/ci/beside-flights.log
    (
        nice -n 19 just fuzz-short
        command -v cargo-deb >/dev/null || nice -n 19 cargo install --quiet --locked cargo-deb
        nice -n 19 just deb "${MXD_DEB_TARGET:-aarch64-unknown-linux-gnu}"
    ) > "$log" 2>&1 &
    beside=$!
    trap 'pkill -P $beside 2>/dev/null; kill $beside 2>/dev/null || true' EXIT
    start=$SECONDS
    just test-ardupilot test-px4
    echo "ci: real-autopilot flights done in $((SECONDS - start)) s; waiting for the fuzz runs and the arm64 package"
    if ! wait $beside; then
        cat "$log"
        echo "ci: fuzz-short or the arm64 package failed (above)" >&2
        exit 1
    fi
    trap - EXIT
    grep -E '^(fuzz|deb)' "$log" | tail -n 30 || tail -n 30 "$log"
    echo "ci: everything beside the flights done $((SECONDS - start)) s after they started"

# `just sitl`: the daemon process (`mxd run`) against the simulated vehicle
# and the reference ground server, with a scripted operator on the operator
# link (signed launch, an 8 s operator-link outage, DONE); watch it with
# `mxd-operator watch` and `curl 127.0.0.1:9464/metrics` while it flies.
# `just sitl --scenario target-follow` / `--scenario inspect-target`: the
# same daemon with a scripted detector and the operator's target decisions
# (sitl/targets/NAME.toml), judged at the end. `just sitl --console` (any of
# these, e.g. `just sitl --scenario console --console`): also serves the
# browser console on http://127.0.0.1:8700/ and leaves the operator's part
# (BIT acknowledgement, launch, targets, RTL) to whoever clicks.
# With other arguments, the in-process flight runner and its judgement:
# `just sitl plane`, `just sitl copter --scenario sitl/scenarios/lossy_link.toml`
# (a fault scenario), `just sitl --connect tcpout:127.0.0.1:5760` for an
# external autopilot SITL. Both are `mxd-sitl` (sitl/runner), the tooling
# kept out of the flight binary; `mxd-sitl daemon` runs the `mxd` beside it.
# `just sitl --signing` signs the autopilot link (MAVLink 2, a fresh key set
# on the vehicle first); `--link-udpin` has the daemon listen on UDP for the
# vehicle (the link attacks use both).
sitl *ARGS:
    cargo build --quiet -p mxd -p mxd-operator -p mxd-sitl-runner
    args=" {{ARGS}} "; if [ -z "{{ARGS}}" ] || { [[ "$args" =~ \ (--scenario|--console|--signing|--link-udpin)\  ]] && ! [[ "$args" =~ \ (copter|plane|px4|--connect)\  ]]; }; then cargo run --quiet -p mxd-sitl-runner -- daemon {{ARGS}}; else cargo run --quiet -p mxd-sitl-runner -- fly {{ARGS}}; fi

# The browser console (`mxd-operator console`) in a real browser: Debian's
# Chromium, headless, driven by Playwright for Python, clicks through
# `mxd-sitl daemon --scenario console --console` (acknowledge a DEGRADED BIT,
# launch, confirm a target and see the route change, RTL); screenshots in
# flights/console/. Installs chromium (apt) and playwright (pip) when
# missing; reuses the debug build `just test` made (same selection).
browser:
    command -v chromium >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium fonts-liberation >/dev/null; }
    python3 -c "import playwright" 2>/dev/null || python3 -m pip install --quiet --disable-pip-version-check playwright
    cargo test --workspace --no-run --quiet --test operator --test operator_cli --test sitl_flags
    python3 tests/browser/console_test.py --mxd target/debug/mxd --sitl target/debug/mxd-sitl --out flights/console

# The attack suite (tests/attack/, contract in tests/attack/README.md): every
# attack_*.py at once against the daemon as `just sitl` runs it (`mxd
# sitl-daemon` on free ports), each held to its verdict: a keyless session
# gets nothing and cannot keep LinkOk; a flood of connections and refused
# commands leaves a signed RTL on time (p99 quiet vs under flood printed).
# Builds with `cargo test {{real}} --no-run`: the build `just test-ardupilot` needs
# anyway (bins and examples included), so in `ci` it costs the run alone.
attack:
    python3 -m pip install --quiet --disable-pip-version-check pymavlink websockets cryptography
    cargo test --quiet {{real}} --no-run
    python3 tests/attack/run.py

# Python peers used by the interoperability tests (pymavlink).
deps:
    python3 -m pip install --quiet --disable-pip-version-check pymavlink

# All tests; property tests run `proptest_cases` sequences per property with a
# fixed seed so a CI failure reproduces locally. Four at a time: the
# whole-flight tests mostly wait on the simulated vehicle's clock, so two
# cores keep up with four.
test: deps
    PROPTEST_CASES={{proptest_cases}} PROPTEST_RNG_SEED=${PROPTEST_RNG_SEED:-20261213} cargo test --workspace --no-fail-fast -- --test-threads 4

# Seeded chaos flights on the simulated vehicle, each held to the safety judge: a plan
# and faults drawn from each seed (`just chaos 17` replays one, `just chaos 1-500` flies
# more). `just test` flies 1-50; a failing seed prints the command that flies it again.
chaos seeds="1-50":
    MXD_CHAOS_SEEDS={{seeds}} PROPTEST_CASES={{proptest_cases}} cargo test --workspace --test flights -- chaos_sim:: --nocapture

# Seeded chaos of the whole daemon process on the simulated copter: SIGKILL at take-off,
# upload, route or landing with a restart, operator-link and ground-server outages, each
# flight held to DONE, gapless events, the audit chain and the safety judge (`just test`
# flies 1-4, for CI time; `just chaos-daemon 7` replays one).
chaos-daemon seeds="1-8":
    MXD_DAEMON_CHAOS_SEEDS={{seeds}} cargo test --workspace --test chaos_daemon -- --nocapture

# The same draws on real ArduCopter, ArduPlane and PX4 (what their SITL can stage);
# `just test-ardupilot` and `just test-px4` fly seeds 1-2 on each.
chaos-real seeds="1-2": (need-autopilot "ardupilot") (need-autopilot "px4")
    MXD_CHAOS_REAL_SEEDS={{seeds}} MXD_AUTOPILOTS={{autopilots}} cargo test {{real}} --test ardupilot --test px4 -- chaos_seeds --test-threads 3 --nocapture

# Longer property-based fuzzing of the state machines with a fresh seed.
fuzz cases="50000":
    PROPTEST_CASES={{cases}} cargo test --release -p mxd-core --test fuzz_executor

# The cargo-fuzz targets (tests/fuzz: frame ingest, the mission protocol machines,
# the mission importers, the operator decoder and verification, the config loader,
# the detection feed, the queue and audit readers), built as `cargo fuzz build -s none
# --codegen-units 16` builds them, on the stable toolchain and without cargo-fuzz
# installed (`cargo fuzz run -s none --codegen-units 16 --fuzz-dir tests/fuzz TARGET`
# reuses the build). A separate instrumented build: about 3 minutes of 2 cores cold.
fuzz_flags := "-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 -Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table -Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cllvm-args=-simplifycfg-branch-fold-threshold=0 -Cllvm-args=-sanitizer-coverage-stack-depth -Cdebug-assertions -Ccodegen-units=16"

[private]
fuzz-build:
    RUSTFLAGS="{{fuzz_flags}}" cargo build --quiet --manifest-path tests/fuzz/Cargo.toml --target "$(rustc -vV | sed -n 's/^host: //p')" --release --config 'profile.release.debug="line-tables-only"' --bins

# Each fuzz target for `seconds` from its seeds (CI); a finding fails with its input
# in tests/fuzz/artifacts/TARGET/ (`just fuzz-short 60 frame_ingest` runs one longer).
fuzz-short seconds="8" *TARGETS: fuzz-build
    scripts/fuzz.sh {{seconds}} {{TARGETS}}

# Hours of fuzzing: each target for `hours`, one after the other, growing its corpus
# in tests/fuzz/target/corpus (kept between runs, never committed).
fuzz-long hours="1" *TARGETS: fuzz-build
    scripts/fuzz.sh $(( {{hours}} * 3600 )) {{TARGETS}}

fmt:
    cargo fmt --all

fmt-check:
    cargo fmt --all -- --check

lint: purity
    cargo clippy {{real}} --all-targets -- -D warnings

# The flight core must stay free of runtimes, I/O and clocks, the files of
# every crate free of import circles (the core's shared words live in
# `mxd_core::vocab`; the actors reach their siblings through `peers`), and
# no production function over 150 lines.
purity:
    scripts/check-core-purity.sh
    scripts/check-function-length.py
    scripts/check-core-imports.py
    for src in actors/src crates/link/src crates/operator/src crates/daemon/src crates/mission-client/src sitl/src sitl/runner/src sitl/ground/src; do scripts/check-core-imports.py $src || exit 1; done

# Benchmarks print their figures and how they were measured.
bench: bench-ardupilot
    cargo bench -p mxd-core
    cargo bench -p mxd-link
    cargo bench -p mxd
    cargo bench -p mxd-operator

# Mission upload to real ArduCopter SITL, mxd / pymavlink / MAVSDK side by side, then
# the same through a proxy dropping 20 % of frames each way, then fence crossing -> RTL on
# real ArduCopter, through the daemon (30 flights, 3 at a time) beside ArduPilot's own fence
# on the same polygon (30 crossings), p50/p99 (BENCH_BREACH_FLIGHTS, BENCH_BREACH_PARALLEL,
# BENCH_FENCE_CROSSINGS; about 15 minutes), then operator confirm -> MISSION_CURRENT on the
# middle waypoint for 10/50/200-waypoint missions (speed-up 1). Needs ../shared/autopilots.
bench-ardupilot *ARGS: (need-autopilot "ardupilot")
    python3 -m pip install --quiet --disable-pip-version-check pymavlink mavsdk
    cargo build --quiet --release -p mxd-link --example upload_client
    cargo build --quiet --release -p mxd-sitl --bin mxd-proxy
    python3 scripts/bench/ardupilot_upload.py {{ARGS}}
    python3 scripts/bench/ardupilot_upload.py --loss 0.2 --sizes 10 --rounds 8 --runs 2 --clients mxd,mxd-noverify,mavsdk
    MXD_AUTOPILOTS={{autopilots}} cargo bench -p mxd-tests --features real-autopilots --bench ardupilot_breach
    MXD_AUTOPILOTS={{autopilots}} cargo bench -p mxd-tests --features real-autopilots --bench middle_waypoint

# Whole flights against real ArduPilot SITL (arducopter, arduplane), each
# flown on the simulated vehicle too and held to the same judgement.
# Starts with the conformance probes against both (drift of the fixtures).
# Then the daemon process against real ArduCopter (kill -9 and adopt, links
# lost) and, on both, a confirmed target's middle waypoint and a follow that
# resumes the route (real_targets).
test-ardupilot: (need-autopilot "ardupilot") (conformance-live "--profile arducopter --profile arduplane")
    MXD_AUTOPILOTS={{autopilots}} cargo test {{real}} --test ardupilot -- --test-threads 2 --nocapture
    MXD_AUTOPILOTS={{autopilots}} cargo test {{real}} --test real_ardupilot -- --nocapture
    MXD_AUTOPILOTS={{autopilots}} cargo test {{real}} --test real_targets -- --test-threads 2 --nocapture
    MXD_AUTOPILOTS={{autopilots}} cargo test {{real}} --test real_backup_fence -- arducopter --nocapture

# QGroundControl's own ArduPilot SITL test plans on real ArduCopter and
# ArduPlane (and the simulated vehicle): 5-10 minutes each, so not in `ci`.
test-ardupilot-qgc: (need-autopilot "ardupilot")
    MXD_AUTOPILOTS={{autopilots}} cargo test {{real}} --test ardupilot qgroundcontrols_own_sitl_test_plan -- --ignored --test-threads 2 --nocapture

# Whole flights against real PX4 SITL (SIH quadrotor), likewise.
test-px4: (need-autopilot "px4")
    @command -v bc >/dev/null || { echo "test-px4: PX4's start-up scripts need bc for --speedup (apt-get install bc)" >&2; exit 1; }
    just conformance-live --profile px4
    MXD_AUTOPILOTS={{autopilots}} cargo test {{real}} --test px4 -- --test-threads 2 --nocapture
    MXD_AUTOPILOTS={{autopilots}} cargo test {{real}} --test real_backup_fence -- px4 --nocapture

# Fails with the path it looked in when a real autopilot build is missing.
[private]
need-autopilot which:
    @test -x "{{autopilots}}/{{which}}/start.sh" || { echo "{{autopilots}}/{{which}}/start.sh is missing: this recipe flies real {{which}} SITL (set MXD_AUTOPILOTS to the folder holding ardupilot/ and px4/)" >&2; exit 1; }

# Re-record the conformance fixtures (sitl/conformance/fixtures) from the real autopilot SITL
# binaries in /work/shared/autopilots (or $MXD_AUTOPILOTS); fails if they are missing.
# `just conformance-record --profile px4` records one.
conformance-record *ARGS:
    MXD_AUTOPILOTS={{autopilots}} cargo run --quiet -p mxd-sitl --bin mxd-conformance -- record {{ARGS}}

# Run the conformance probes against the real autopilots and diff against the committed
# fixtures: catches drift of the real autopilots (about 2 minutes for all three on 2 cores).
conformance-live *ARGS:
    MXD_AUTOPILOTS={{autopilots}} cargo run --quiet -p mxd-sitl --bin mxd-conformance -- live {{ARGS}}

# The reference ground server (missions, MapObjects, fault switches):
# `just ground --missions config/missions --admin 127.0.0.1:8701`.
ground *ARGS:
    cargo run --quiet -p mxd-ground -- {{ARGS}}

# The mission client's crash test with more kills and a fresh seed
# (MXD_CRASH_SEED=N replays one).
crash-test rounds="200":
    MXD_CRASH_ROUNDS={{rounds}} cargo test -p mxd-mission-client --test crash -- --nocapture

# The systemd unit verified by `systemd-analyze` with the drop-ins `mxd systemd-drop-in`
# writes for the drone's and the SITL configuration (seconds: the debug `mxd` of `just test`).
systemd-check:
    cargo test --quiet --workspace --no-run
    scripts/check-systemd.sh target/debug/mxd

# The drone's Debian package (cargo-deb: `cargo install cargo-deb --locked`): the
# release `mxd`, stripped, the systemd unit (config/systemd), the `mxd` user
# (config/debian) and /etc/mxd/mxd.toml as a conffile. `just deb` builds for this
# machine, `just deb aarch64-unknown-linux-gnu` for the drone's Pi, which needs
# rustup's target and Debian's cross linker (gcc-aarch64-linux-gnu); either missing
# fails naming the command that installs it. A release build: minutes.
deb target="":
    scripts/deb.sh {{target}}
