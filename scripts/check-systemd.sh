#!/usr/bin/env bash
# The systemd unit as the drone gets it, verified: `mxd systemd-drop-in`
# writes the drop-ins for the drone's configuration (with a ground network)
# and for the SITL one, and `systemd-analyze verify` must pass the unit with
# each and say nothing (it only warns on a bad assignment and still exits 0).
# Usage: scripts/check-systemd.sh MXD_BINARY [UNIT]; seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
mxd="$(realpath "$1")"
unit="${2:-config/systemd/mxd.service}"
command -v systemd-analyze >/dev/null || {
    echo "check-systemd: systemd-analyze is missing (apt-get install systemd): the unit is not verified" >&2
    exit 1
}
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
# ExecStart= must name an executable that exists: the one under test.
mkdir -p "$tmp/mxd.service.d"
sed "s|^ExecStart=/usr/bin/mxd |ExecStart=$mxd |" "$unit" > "$tmp/mxd.service"
grep -q "^ExecStart=$mxd " "$tmp/mxd.service" || { echo "check-systemd: $unit has no ExecStart=/usr/bin/mxd" >&2; exit 1; }
if "$mxd" systemd-drop-in --config config/mxd.toml > "$tmp/refused.conf" 2> "$tmp/refused.err"; then
    echo "check-systemd: the drone's wildcard operator link was not refused without --allow" >&2
    exit 1
fi
for case in drone sitl; do
    case $case in
        drone) "$mxd" systemd-drop-in --config config/mxd.toml --allow 192.168.144.0/24 --out "$tmp/mxd.service.d/network.conf" ;;
        sitl) "$mxd" systemd-drop-in --config config/sitl-daemon.toml --out "$tmp/mxd.service.d/network.conf" ;;
    esac
    out="$(systemd-analyze verify --man=no "$tmp/mxd.service" 2>&1)" || { echo "$out" >&2; exit 1; }
    [ -z "$out" ] || { echo "check-systemd: systemd-analyze verify ($case drop-in): $out" >&2; exit 1; }
    echo "check-systemd: $unit with the $case drop-in: systemd-analyze verify is clean"
done
