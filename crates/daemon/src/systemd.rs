//! `mxd systemd-drop-in`: the unit's network and file-system openings,
//! derived from the configuration so they cannot drift from it.
//!
//! The unit (`config/systemd/mxd.service`) denies every IP peer but
//! loopback and makes the file system read-only but `/var/lib/mxd`. The
//! drop-in allows each peer address the configuration names (`[link]`'s
//! autopilot, `[mission_client]`'s server) and each state folder outside
//! `/var/lib/mxd`. A listener on a wildcard or a host name is not an
//! address the filter can take: those are refused by name unless the
//! operator names the networks with `--allow`, so nothing is opened that
//! nobody wrote down.

use std::fmt::Write as _;
use std::net::IpAddr;
use std::path::{Path, PathBuf};

use mxd_core::config::Config;
use mxd_link::ConnectionSpec;

/// Why no drop-in was written; each names the configuration entry.
#[derive(Debug, thiserror::Error)]
pub enum DropInError {
    #[error("{0}")]
    Config(String),
    #[error(
        "these peers are not addresses the configuration names, so IPAddressAllow= cannot be \
         derived for them:\n  {}\nname IP addresses there, or the networks they come from with \
         `--allow CIDR` (repeatable, e.g. --allow 192.168.144.0/24)",
        .0.join("\n  ")
    )]
    Unpinned(Vec<String>),
    #[error(
        "--allow {0:?}: expected an address or CIDR (192.168.144.0/24, fd00::/8) or one of any, localhost, link-local, multicast"
    )]
    BadAllow(String),
}

/// One `IPAddressAllow=` value: an address, a CIDR or a systemd keyword.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Allow(String);

impl std::str::FromStr for Allow {
    type Err = DropInError;
    fn from_str(s: &str) -> Result<Allow, DropInError> {
        let s = s.trim();
        if matches!(s, "any" | "localhost" | "link-local" | "multicast") {
            return Ok(Allow(s.into()));
        }
        let (addr, prefix) = match s.split_once('/') {
            Some((a, p)) => (a, Some(p)),
            None => (s, None),
        };
        let ip: IpAddr = addr.parse().map_err(|_| DropInError::BadAllow(s.into()))?;
        let max = if ip.is_ipv4() { 32 } else { 128 };
        if let Some(p) = prefix
            && !p.parse::<u8>().is_ok_and(|p| p <= max)
        {
            return Err(DropInError::BadAllow(s.into()));
        }
        Ok(Allow(s.into()))
    }
}

/// The state folders `mxd run` writes, resolved as the daemon resolves
/// them (relative to the configuration's folder; the operator's and the
/// mission client's default under the flight-log folder).
pub fn state_dirs(config: &Config, config_dir: &Path) -> Vec<(String, PathBuf)> {
    let at = |p: &Path| lexical(&config_dir.join(p));
    let flights = at(&config.flight_log.dir);
    let mut dirs = vec![("[flight_log] dir".to_string(), flights.clone())];
    let table_dir = |table: &Option<toml::Table>, default: &str| {
        table
            .as_ref()
            .map(|t| match t.get("state_dir").and_then(|v| v.as_str()) {
                Some(dir) => at(Path::new(dir)),
                None => flights.join(default),
            })
    };
    if let Some(dir) = table_dir(&config.operator, "operator") {
        dirs.push(("[operator] state_dir".into(), dir));
    }
    if let Some(dir) = table_dir(&config.mission_client, "mission-client") {
        dirs.push(("[mission_client] state_dir".into(), dir));
    }
    if let Some(key) = &config.link.signing_key_file
        && let Some(parent) = at(&config.link.signing_timestamp_file(key)).parent()
    {
        dirs.push(("[link] signing_timestamps".into(), parent.to_path_buf()));
    }
    dirs
}

/// `a/b/../c` as `a/c`, `.` dropped: systemd refuses paths that are not
/// normalized.
fn lexical(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

/// A peer the filter must allow, or `None` for loopback (always allowed).
enum Peer {
    Loopback,
    Addr(IpAddr),
    /// A listener on a non-loopback address or a host name: who talks to
    /// it is not written in the configuration.
    Unpinned(String),
}

fn host_peer(host: &str) -> Option<IpAddr> {
    host.trim_matches(['[', ']']).parse().ok()
}

fn remote(entry: &str, host: &str) -> Peer {
    match host_peer(host) {
        Some(ip) if ip.is_loopback() => Peer::Loopback,
        Some(ip) if ip.is_unspecified() => {
            Peer::Unpinned(format!("{entry}: {host} is not a peer address"))
        }
        Some(ip) => Peer::Addr(ip),
        None if host == "localhost" => Peer::Loopback,
        None => Peer::Unpinned(format!(
            "{entry}: host name {host:?} (the filter takes addresses, not names)"
        )),
    }
}

fn listener(entry: &str, bind: &str) -> Peer {
    let host = bind.rsplit_once(':').map_or(bind, |(h, _)| h);
    match host_peer(host) {
        Some(ip) if ip.is_loopback() => Peer::Loopback,
        None if host == "localhost" => Peer::Loopback,
        _ => Peer::Unpinned(format!(
            "{entry}: listens on {bind}; who connects is not named"
        )),
    }
}

/// The drop-in for `config` (read from `config_path`), with `allow` for
/// the peers the configuration cannot name.
pub fn drop_in(
    config: &Config,
    config_path: &Path,
    allow: &[Allow],
) -> Result<String, DropInError> {
    // systemd takes absolute paths only.
    let config_path = &std::path::absolute(config_path)
        .map_err(|e| DropInError::Config(format!("{}: {e}", config_path.display())))?;
    let mut peers: Vec<(String, Peer)> = Vec::new();
    let link = &config.link.connection;
    let entry = format!("[link] connection = {link:?}");
    let spec =
        ConnectionSpec::parse(link).map_err(|e| DropInError::Config(format!("{entry}: {e}")))?;
    match spec {
        ConnectionSpec::Serial { .. } => {}
        ConnectionSpec::UdpOut { remote: r } | ConnectionSpec::TcpOut { remote: r } => {
            peers.push((entry.clone(), remote(&entry, &r.host)))
        }
        ConnectionSpec::UdpIn { bind } | ConnectionSpec::TcpIn { bind } => {
            peers.push((entry.clone(), listener(&entry, &bind.to_string())))
        }
    }
    if let Some(op) = &config.operator {
        let listen = op
            .get("listen")
            .and_then(|v| v.as_str())
            .unwrap_or("127.0.0.1:7700");
        let entry = format!("[operator] listen = {listen:?}");
        peers.push((entry.clone(), listener(&entry, listen)));
    }
    if let Some(server) = config
        .mission_client
        .as_ref()
        .and_then(|t| t.get("server"))
        .and_then(|v| v.as_str())
    {
        let entry = format!("[mission_client] server = {server:?}");
        let url =
            url::Url::parse(server).map_err(|e| DropInError::Config(format!("{entry}: {e}")))?;
        let host = url.host_str().unwrap_or_default().to_string();
        peers.push((entry.clone(), remote(&entry, &host)));
    }
    if let Some(scan) = &config.scan
        && !scan.feed.trim().is_empty()
    {
        let entry = format!("[scan] feed = {:?}", scan.feed);
        peers.push((entry.clone(), listener(&entry, &scan.feed)));
    }
    if !config.health.listen.trim().is_empty() {
        let entry = format!("[health] listen = {:?}", config.health.listen);
        peers.push((entry.clone(), listener(&entry, &config.health.listen)));
    }
    let unpinned: Vec<String> = peers
        .iter()
        .filter_map(|(_, p)| match p {
            Peer::Unpinned(why) => Some(why.clone()),
            _ => None,
        })
        .collect();
    if !unpinned.is_empty() && allow.is_empty() {
        return Err(DropInError::Unpinned(unpinned));
    }

    let mut out = String::new();
    let _ = writeln!(
        out,
        "# Written by `mxd systemd-drop-in` from {}; write it again after editing that file,\n\
         # then `systemctl daemon-reload`.",
        config_path.display()
    );
    out.push_str("[Service]\nIPAddressDeny=any\n# Reset, then the whole list.\nIPAddressAllow=\nIPAddressAllow=localhost\n");
    let mut written: Vec<String> = vec!["localhost".into()];
    for (entry, peer) in &peers {
        match peer {
            Peer::Loopback => {
                let _ = writeln!(out, "# {entry}: loopback");
            }
            Peer::Addr(ip) => {
                let _ = writeln!(out, "# {entry}");
                let value = ip.to_string();
                if !written.contains(&value) {
                    let _ = writeln!(out, "IPAddressAllow={value}");
                    written.push(value);
                }
            }
            Peer::Unpinned(why) => {
                let _ = writeln!(out, "# {why}: covered by --allow");
            }
        }
    }
    for Allow(value) in allow {
        if !written.contains(value) {
            let _ = writeln!(out, "# --allow\nIPAddressAllow={value}");
            written.push(value.clone());
        }
    }
    let outside: Vec<(String, PathBuf)> =
        state_dirs(config, config_path.parent().unwrap_or(Path::new(".")))
            .into_iter()
            .filter(|(_, dir)| !dir.starts_with("/var/lib/mxd"))
            .collect();
    for (entry, dir) in outside {
        let _ = writeln!(out, "# {entry}\nReadWritePaths={}", dir.display());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(text: &str) -> Config {
        Config::from_toml_str(text).unwrap()
    }

    fn allow_lines(dropin: &str) -> Vec<&str> {
        dropin
            .lines()
            .filter_map(|l| l.strip_prefix("IPAddressAllow="))
            .collect()
    }

    #[test]
    fn the_drones_config_names_no_ground_address_so_it_needs_allow() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/mxd.toml"
        ));
        let c = config(&std::fs::read_to_string(path).unwrap());
        let err = drop_in(&c, path, &[]).unwrap_err().to_string();
        assert!(
            err.contains("[operator] listen = \"0.0.0.0:7700\""),
            "{err}"
        );
        assert!(err.contains("\"ground.example.net\""), "{err}");
        assert!(err.contains("--allow"), "{err}");
        let allow: Allow = "192.168.144.0/24".parse().unwrap();
        let d = drop_in(&c, path, &[allow]).unwrap();
        assert_eq!(allow_lines(&d), ["", "localhost", "192.168.144.0/24"]);
        assert!(d.contains("IPAddressDeny=any"));
        // Every state folder is under /var/lib/mxd, which the unit opens.
        assert!(!d.contains("ReadWritePaths"), "{d}");
    }

    #[test]
    fn the_sitl_config_is_loopback_only() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/sitl-daemon.toml"
        ));
        let c = config(&std::fs::read_to_string(path).unwrap());
        let d = drop_in(&c, path, &[]).unwrap();
        assert_eq!(allow_lines(&d), ["", "localhost"]);
        // Its flight folder is outside /var/lib/mxd, and systemd takes it
        // only absolute, whatever folder the command ran in.
        let d = drop_in(&c, Path::new("config/sitl-daemon.toml"), &[]).unwrap();
        let rw: Vec<&str> = d
            .lines()
            .filter_map(|l| l.strip_prefix("ReadWritePaths="))
            .collect();
        assert!(
            !rw.is_empty() && rw.iter().all(|p| p.starts_with('/')),
            "{rw:?}"
        );
    }

    #[test]
    fn named_peers_are_allowed_and_outside_state_folders_opened() {
        let c = config(
            r#"
[mission]
path = "m.json"
[link]
connection = "udpout:192.168.144.10:14550"
[flight_log]
dir = "/srv/mxd/flights"
[operator]
listen = "127.0.0.1:7700"
[mission_client]
server = "http://[fd00::5]:8700/"
state_dir = "mc"
"#,
        );
        let d = drop_in(&c, Path::new("/etc/mxd/mxd.toml"), &[]).unwrap();
        assert_eq!(
            allow_lines(&d),
            ["", "localhost", "192.168.144.10", "fd00::5"]
        );
        let rw: Vec<&str> = d
            .lines()
            .filter_map(|l| l.strip_prefix("ReadWritePaths="))
            .collect();
        assert_eq!(
            rw,
            [
                "/srv/mxd/flights",
                "/srv/mxd/flights/operator",
                "/etc/mxd/mc"
            ]
        );
    }

    #[test]
    fn a_wildcard_autopilot_listener_is_refused_without_allow() {
        let c =
            config("[mission]\npath = \"m.json\"\n[link]\nconnection = \"udpin:0.0.0.0:14550\"\n");
        let err = drop_in(&c, Path::new("/etc/mxd/mxd.toml"), &[])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("[link] connection = \"udpin:0.0.0.0:14550\": listens on"),
            "{err}"
        );
    }

    #[test]
    fn allow_values_are_checked() {
        for good in ["10.0.0.0/8", "fd00::/8", "192.168.1.7", "link-local"] {
            assert!(good.parse::<Allow>().is_ok(), "{good}");
        }
        for bad in ["10.0.0.0/33", "ground", "", "fd00::/129", "10.0.0.0/x"] {
            assert!(bad.parse::<Allow>().is_err(), "{bad}");
        }
    }
}
