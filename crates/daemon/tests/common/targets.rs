//! What the target tests add to a daemon process: a configuration with a
//! scan controller and a mission client (written next to the test's data),
//! `mxd run` with `--scan-feed` and `--ground-server`, and a detector that
//! sends sightings over the real detection feed.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use mxd_actors::clock::unix_now_ms;
use mxd_core::position::LatLon;
use mxd_sitl::detector::Sighting;

use super::ardupilot::Vehicle;
use super::{DaemonProcess, root};

/// `config/sitl-daemon.toml` with the vehicle's mission and variant, a
/// `[scan]` section (follow updates as often as `follow_update`, a target
/// lost after `lost_after` unseen) and a `[mission_client]`; written to
/// `dir/mxd.toml`.
pub fn write_config(
    dir: &Path,
    vehicle: Vehicle,
    follow_update: &str,
    lost_after: &str,
) -> PathBuf {
    let text = std::fs::read_to_string(root().join("config/sitl-daemon.toml")).unwrap();
    let mut config: toml::Table = text.parse().unwrap();
    let table = |c: &mut toml::Table, k: &str| -> toml::Table {
        c.get(k)
            .and_then(|v| v.as_table())
            .cloned()
            .unwrap_or_default()
    };
    let mission = match vehicle {
        Vehicle::Copter => "config/missions/copter-survey.json",
        Vehicle::Plane => "config/missions/plane-survey.json",
    };
    let mut m = table(&mut config, "mission");
    m.insert(
        "path".into(),
        root().join(mission).display().to_string().into(),
    );
    config.insert("mission".into(), m.into());

    let mut executor = table(&mut config, "executor");
    if vehicle == Vehicle::Plane {
        // A fixed-wing is armed and launched by its pilot: the upload
        // follows BIT_OK, then WAIT_AUTO.
        executor.insert("variant".into(), "fixed_wing".into());
        executor.insert("launch".into(), "auto".into());
        executor.insert("takeoff_timeout".into(), "2m".into());
    }
    let mut bit = executor
        .get("bit")
        .and_then(|v| v.as_table())
        .cloned()
        .unwrap_or_default();
    bit.insert("require_scan_controller".into(), true.into());
    executor.insert("bit".into(), bit.into());
    config.insert("executor".into(), executor.into());

    let mut rules = toml::Table::new();
    rules.insert("follow_update_interval".into(), follow_update.into());
    rules.insert("lost_after".into(), lost_after.into());
    let mut scan = toml::Table::new();
    scan.insert("feed".into(), "127.0.0.1:0".into());
    scan.insert("rules".into(), rules.into());
    config.insert("scan".into(), scan.into());

    let mut mc = toml::Table::new();
    mc.insert("server".into(), "http://127.0.0.1:9".into());
    mc.insert("connect_timeout".into(), "500ms".into());
    mc.insert("request_timeout".into(), "2s".into());
    let mut retry = toml::Table::new();
    retry.insert("base".into(), "200ms".into());
    retry.insert("cap".into(), "1s".into());
    retry.insert("max_attempts".into(), 30.into());
    mc.insert("push_retry".into(), retry.into());
    config.insert("mission_client".into(), mc.into());

    let path = dir.join("mxd.toml");
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    path
}

/// `mxd run` with `config`, its detection feed on `feed` and its mission
/// client talking to `ground`; the log goes to `dir/mxd.log`.
pub fn spawn(
    dir: &Path,
    config: &Path,
    connect: &str,
    operator_port: u16,
    feed: SocketAddr,
    ground: &str,
) -> DaemonProcess {
    let log = std::fs::File::create(dir.join("mxd.log")).unwrap();
    Command::new(env!("CARGO_BIN_EXE_mxd"))
        .args(["run", "--sitl", "--log-format", "json", "--config"])
        .arg(config)
        .args(["--connect", connect])
        .args(["--health-listen", "127.0.0.1:0"])
        .args(["--operator-listen", &format!("127.0.0.1:{operator_port}")])
        .args(["--scan-feed", &feed.to_string()])
        .args(["--ground-server", ground])
        .arg("--data-dir")
        .arg(dir.join("data"))
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .map(DaemonProcess)
        .expect("mxd runs")
}

/// A free loopback UDP port's address (for the detection feed).
pub fn free_udp() -> SocketAddr {
    mxd_sitl_runner::ports::addr()
}

/// The camera side: sightings sent as the detector's feed lines.
#[derive(Debug)]
pub struct Detector {
    socket: tokio::net::UdpSocket,
    feed: SocketAddr,
}

impl Detector {
    pub async fn new(feed: SocketAddr) -> Detector {
        Detector {
            socket: tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap(),
            feed,
        }
    }

    pub async fn sight(&self, track: u64, class: &str, at: LatLon) {
        let line = Sighting {
            track_id: track,
            class: class.into(),
            confidence: 0.9,
            lat_deg: at.lat_deg,
            lon_deg: at.lon_deg,
        }
        .feed_line(unix_now_ms());
        self.socket
            .send_to(line.as_bytes(), self.feed)
            .await
            .unwrap();
    }
}
