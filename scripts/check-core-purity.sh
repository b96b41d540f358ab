#!/usr/bin/env bash
# The flight core (mxd-core) decides what the aircraft does; it must stay a
# pure function of (state, event, now). This check fails the lint step if an
# async runtime, actor system, MAVLink, networking, file system, environment
# or clock creeps into it, either as a dependency or as a use in its source.
# (geo pulls in `rand` without an OS entropy source, which is allowed.)
set -euo pipefail
cd "$(dirname "$0")/.."

status=0
forbidden_crates='^(tokio|ractor|mavlink|mio|socket2|reqwest|hyper|axum|async-std|futures|chrono|time|getrandom)( |$)'
deps=$(cargo tree -p mxd-core -e normal --prefix none --format '{p}' | sort -u)
if bad=$(grep -E "$forbidden_crates" <<<"$deps"); then
    echo "mxd-core must not depend on these crates (I/O, runtime or clock):" >&2
    echo "$bad" >&2
    status=1
fi

forbidden_uses='std::(net|fs|env|process|thread)|SystemTime|Instant::now|tokio::|ractor::|mavlink::|println!|eprintln!'
if grep -rnE "$forbidden_uses" crates/core/src; then
    echo "mxd-core source uses I/O, a clock or printing (see lines above)." >&2
    status=1
fi

if [ "$status" -eq 0 ]; then
    echo "mxd-core is pure: no runtime, I/O or clock dependencies or uses."
fi
exit "$status"
