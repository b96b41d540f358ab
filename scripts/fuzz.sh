#!/usr/bin/env bash
# Runs the cargo-fuzz targets of tests/fuzz (already built by `just fuzz-build`)
# for SECONDS each, one after the other, and prints executions and findings
# per target. `scripts/fuzz.sh 10` is `just fuzz-short`; `just fuzz-long`
# gives each target hours. Pass target names after SECONDS to run only those.
#
# Each run starts from the committed seeds (tests/fuzz/seeds/TARGET, read
# only) and the corpus earlier runs grew (tests/fuzz/target/corpus/TARGET,
# not committed). Limits: 1 GiB of RSS, no single allocation over 256 MiB,
# 10 s per input. A crash, a leak of those limits or a timeout fails the run
# and leaves the input in tests/fuzz/artifacts/TARGET/.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:?usage: scripts/fuzz.sh SECONDS [TARGET...]}
shift
bin=tests/fuzz/target/$(rustc -vV | sed -n 's/^host: //p')/release
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(ls tests/fuzz/fuzz_targets | sed 's/\.rs$//')
fi
status=0
summary=()
for t in "${targets[@]}"; do
    corpus=tests/fuzz/target/corpus/$t
    artifacts=tests/fuzz/artifacts/$t
    mkdir -p "$corpus" "$artifacts" "tests/fuzz/seeds/$t"
    log=tests/fuzz/target/fuzz-$t.log
    if "$bin/$t" "$corpus" "tests/fuzz/seeds/$t" \
        -max_total_time="$seconds" -rss_limit_mb=1024 -malloc_limit_mb=256 -timeout=10 \
        -max_len=65536 -print_final_stats=1 -artifact_prefix="$artifacts/" >"$log" 2>&1; then
        result=ok
    else
        result="FAILED (see $log and $artifacts)"
        status=1
        tail -40 "$log" >&2
    fi
    runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | cut -d' ' -f2)
    summary+=("$(printf '%-18s %10s runs %8s exec/s  cov %6s  %s' "$t" "${runs:-?}" "${rate:-?}" "${cov:-?}" "$result")")
done
printf '%s\n' "${summary[@]}"
exit $status
