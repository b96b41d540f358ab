#!/usr/bin/env bash
# `just deb [TARGET]`: builds the Debian package with cargo-deb, checks what is
# in it, and prints its path and the stripped size of `mxd`. A missing target
# or cross linker is an error naming the install command, never a skip.
set -euo pipefail
cd "$(dirname "$0")/.."

target="${1:-}"
host="$(rustc -vV | sed -n 's/^host: //p')"
[ -n "$target" ] || target="$host"

command -v cargo-deb >/dev/null || {
    echo "deb: cargo-deb is missing: cargo install cargo-deb --locked" >&2
    exit 1
}
command -v dpkg-deb >/dev/null || { echo "deb: dpkg-deb is missing: apt-get install dpkg" >&2; exit 1; }

strip=strip
if [ "$target" != "$host" ]; then
    case "$target" in
        *-unknown-linux-gnu) prefix="${target%%-*}-linux-gnu" ;;
        *) echo "deb: $target: only *-unknown-linux-gnu targets are set up here" >&2; exit 1 ;;
    esac
    rustup target list --installed | grep -qx "$target" || {
        echo "deb: the Rust standard library for $target is not installed: rustup target add $target" >&2
        exit 1
    }
    command -v "$prefix-gcc" >/dev/null || {
        echo "deb: the cross linker $prefix-gcc is missing: apt-get install gcc-${prefix//_/-}" >&2
        exit 1
    }
    upper="$(echo "$target" | tr 'a-z-' 'A-Z_')"
    lower="${target//-/_}"
    export "CARGO_TARGET_${upper}_LINKER=$prefix-gcc"
    export "CC_${lower}=$prefix-gcc" "AR_${lower}=$prefix-ar"
    strip="$prefix-strip"
fi

start=$SECONDS
# cargo-deb prints the package's path last.
deb="$(cargo deb -p mxd --target "$target" --locked --strip --no-dbgsym --fast \
    --output target/debian/ -- --quiet | tail -1)"
[ -f "$deb" ] || { echo "deb: cargo-deb named no package ($deb)" >&2; exit 1; }

# What the package holds: the binary for the target, stripped; the unit; the
# user; the conffile; the maintainer scripts that create the user.
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
dpkg-deb -x "$deb" "$tmp/root"
dpkg-deb -e "$deb" "$tmp/control"
for f in usr/bin/mxd usr/lib/systemd/system/mxd.service usr/lib/sysusers.d/mxd.conf etc/mxd/mxd.toml etc/mxd/missions/copter-survey.json; do
    [ -e "$tmp/root/$f" ] || [ -e "$tmp/root/lib/systemd/system/${f##*/}" ] || { echo "deb: $deb lacks /$f" >&2; exit 1; }
done
grep -qx /etc/mxd/mxd.toml "$tmp/control/conffiles" || { echo "deb: /etc/mxd/mxd.toml is not a conffile" >&2; exit 1; }
grep -q systemd-sysusers "$tmp/control/postinst" || { echo "deb: postinst does not create the mxd user" >&2; exit 1; }
grep -q 'deb-systemd-helper\|systemctl' "$tmp/control/postinst" || { echo "deb: postinst does not enable the unit" >&2; exit 1; }
if command -v file >/dev/null; then
    what="$(file -b "$tmp/root/usr/bin/mxd")"
    case "$what" in *"not stripped"*) echo "deb: /usr/bin/mxd is not stripped: $what" >&2; exit 1 ;; esac
    echo "deb: /usr/bin/mxd: $what"
fi
unit=""
for u in "$tmp"/root/usr/lib/systemd/system/mxd.service "$tmp"/root/lib/systemd/system/mxd.service; do
    [ -e "$u" ] && unit="$u"
done
if command -v systemd-analyze >/dev/null; then
    # ExecStart= must name an executable that exists: the unpacked one.
    sed "s|^ExecStart=/usr/bin/mxd |ExecStart=$tmp/root/usr/bin/mxd |" "$unit" > "$tmp/mxd.service"
    out="$(systemd-analyze verify --man=no "$tmp/mxd.service" 2>&1)" || { echo "$out" >&2; exit 1; }
    [ -z "$out" ] || { echo "deb: systemd-analyze verify: $out" >&2; exit 1; }
    echo "deb: systemd-analyze verify: the packaged unit is clean"
else
    echo "deb: systemd-analyze is not installed: the unit was not verified"
fi

size="$(stat -c %s "$tmp/root/usr/bin/mxd")"
echo "deb: $deb ($(stat -c %s "$deb") bytes, $(dpkg-deb -f "$deb" Architecture)), in $((SECONDS - start)) s"
echo "deb: stripped mxd for $target: $size bytes ($((size / 1024 / 1024)) MiB)"
