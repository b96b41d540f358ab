//! Operator confirm → MISSION_CURRENT on the middle waypoint, against real
//! ArduCopter SITL at speed-up 1 (so its scheduler answers the mission
//! protocol at its own pace), for missions of 10, 50 and 200 waypoints.
//!
//! The daemon is the whole tree in-process (`mxd::daemon::start`, as
//! `mxd run` starts it) with its scan controller on a loopback detection
//! feed and a scripted ground station on the real operator link. Each
//! sample: a detection a few metres from the vehicle goes into the feed,
//! the ground station waits for its candidate, then the clock starts, the
//! signed confirm goes out, and the clock stops when the link's telemetry
//! shows MISSION_CURRENT on the index the patch set current. That is the
//! command's verification and audit, the scan controller, the executor's
//! fence checks, the full upload of the patched mission (the original
//! route plus one item) and its read-back check, and MISSION_SET_CURRENT.
//! Before the next sample the vehicle reaches the middle waypoint, so
//! MISSION_CURRENT has moved on and cannot be stale. Run by `just bench`
//! (`just bench-ardupilot`); `BENCH_MIDDLE_SAMPLES` per size (default 20).

#[path = "../tests/util.rs"]
mod util;

#[path = "../tests/autopilots.rs"]
mod autopilots;

#[path = "../tests/scenarios.rs"]
mod scenarios;

#[path = "../tests/judge.rs"]
mod judge;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use autopilots::{RealSitl, RealVehicle};
use mxd::daemon::Overrides;
use mxd_actors::executor::FlightNotice;
use mxd_actors::scan::ScanMsg;
use mxd_core::config::ScanSection;
use mxd_core::executor::{Command, FlightState, LaunchPolicy, Notice, Output};
use mxd_core::intent::Intent;
use mxd_operator::client::{CounterFile, Signer};
use mxd_operator::keys::read_key_file;
use mxd_operator::{Action, OutboundEvent};
use mxd_sitl::detector::Sighting;
use mxd_sitl_runner::station::{Station, accepted};

const HOME: (f64, f64) = (-35.363261, 149.165230);
const M_PER_DEG: f64 = 111_320.0;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn offset(from: (f64, f64), north_m: f64, east_m: f64) -> (f64, f64) {
    (
        from.0 + north_m / M_PER_DEG,
        from.1 + east_m / (M_PER_DEG * from.0.to_radians().cos()),
    )
}

/// `n` waypoints around a 150 m square north of home, in a 1 km fence.
fn mission(n: usize) -> serde_json::Value {
    let corners = [(60.0, -75.0), (60.0, 75.0), (210.0, 75.0), (210.0, -75.0)];
    let waypoints: Vec<_> = (0..n)
        .map(|i| {
            let (lat, lon) = offset(HOME, corners[i % 4].0, corners[i % 4].1);
            serde_json::json!({"id": i + 1, "lat": lat, "lon": lon, "alt_m": 20, "frame": "relative"})
        })
        .collect();
    let fence: Vec<_> = [
        (-500.0, -500.0),
        (-500.0, 500.0),
        (500.0, 500.0),
        (500.0, -500.0),
    ]
    .iter()
    .map(|&(n, e)| {
        let (lat, lon) = offset(HOME, n, e);
        serde_json::json!([lat, lon])
    })
    .collect();
    serde_json::json!({
        "format": "mxd-mission", "version": 1, "id": format!("bench-{n}"),
        "takeoff_alt_m": 20,
        "return_point": {"lat": HOME.0, "lon": HOME.1, "alt_m": 20, "frame": "relative"},
        "waypoints": waypoints,
        "geofences": [{"kind": "inclusion", "polygon": fence}],
    })
}

async fn until<T>(what: &str, within: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + within;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

/// One flight: `samples` confirm → MISSION_CURRENT latencies, and the
/// number of items the patched mission had.
async fn fly(waypoints: usize, samples: usize) -> (Vec<Duration>, usize) {
    let dir = std::env::temp_dir().join(format!(
        "mxd-bench-middle-{waypoints}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mission_path = dir.join("mission.json");
    std::fs::write(&mission_path, mission(waypoints).to_string()).unwrap();
    let sitl = RealSitl::start(RealVehicle::ArduCopter, 1.0);
    let mut loaded = mxd::load::load(&root().join("config/sitl-daemon.toml"), Some(&mission_path))
        .expect("config and mission load");
    loaded.config.executor.launch = LaunchPolicy::Auto;
    let mut scan = ScanSection {
        feed: "127.0.0.1:0".into(),
        ..ScanSection::default()
    };
    // Each sample's target is a few metres from the last.
    scan.rules.dedup_radius_m = 1.0;
    loaded.config.scan = Some(scan);
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let overrides = Overrides {
        connect: Some(sitl.connection()),
        health_listen: Some("127.0.0.1:0".into()),
        operator_listen: Some(format!("127.0.0.1:{port}")),
        data_dir: Some(dir.join("data")),
        map_objects: Some(root().join("config/map-objects.json")),
        sitl: true,
        ..Overrides::default()
    };
    let mut daemon = mxd::daemon::start(loaded, overrides)
        .await
        .expect("daemon starts");
    let notices: Arc<Mutex<Vec<FlightNotice>>> = Arc::default();
    let mut rx = std::mem::replace(
        &mut daemon.tree.notices,
        tokio::sync::mpsc::unbounded_channel().1,
    );
    let collector = tokio::spawn({
        let notices = Arc::clone(&notices);
        async move {
            while let Some(n) = rx.recv().await {
                notices.lock().unwrap().push(n);
            }
        }
    });
    let key =
        read_key_file(&mxd_sitl_runner::sitl_daemon::sitl_operator_key(&root()).unwrap()).unwrap();
    let signer = Signer::new(key, "sitl-operator", CounterFile::new(dir.join("counter")));
    let station = Station::connect(daemon.operator_url.as_deref().unwrap(), signer)
        .await
        .expect("ground station connects");
    station
        .wait_state("FLY_MISSION", Duration::from_secs(240))
        .await
        .expect("the flight starts");
    let scan = daemon.tree.peers.scan().expect("scan controller");
    let feed = ractor::call_t!(scan, ScanMsg::FeedAddr, 2_000)
        .unwrap()
        .expect("feed bound");
    let link = daemon.tree.peers.link_handle().expect("link");
    let telemetry = link.telemetry();
    let udp = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let set_currents = |n: &Mutex<Vec<FlightNotice>>| {
        n.lock()
            .unwrap()
            .iter()
            .filter_map(|n| match n.output.intent() {
                Some(Intent::SetCurrent { plan_index }) => Some(*plan_index),
                _ => None,
            })
            .collect::<Vec<_>>()
    };
    let mut latencies = Vec::new();
    let mut items = 0;
    for sample in 0..samples {
        let here = until("a position", Duration::from_secs(10), || {
            telemetry.borrow().position
        })
        .await;
        // 8 m to the side of the vehicle, alternately east and west.
        let side = if sample % 2 == 0 { 8.0 } else { -8.0 };
        let at = offset((here.lat_deg, here.lon_deg), 3.0, side);
        let line = Sighting {
            track_id: 100 + sample as u64,
            class: "vehicle".into(),
            confidence: 0.9,
            lat_deg: at.0,
            lon_deg: at.1,
        }
        .feed_line(mxd_actors::clock::unix_now_ms());
        udp.send_to(line.as_bytes(), feed).await.unwrap();
        let shown = station
            .wait_for("the candidate", Duration::from_secs(10), |e| {
                matches!(e, OutboundEvent::TargetCandidate(c)
                    if (c.lat_deg - at.0).abs() < 1e-7 && c.status == "candidate")
            })
            .await
            .expect("the candidate is shown");
        let OutboundEvent::TargetCandidate(c) = shown.event else {
            unreachable!()
        };
        let before = set_currents(&notices).len();
        let started = Instant::now();
        let r = station
            .command(
                Action::ConfirmTarget {
                    candidate_id: c.candidate_id,
                },
                "bench",
            )
            .await
            .unwrap();
        assert!(accepted(&r), "{r:?}");
        let index = until("the patch's set-current", Duration::from_secs(20), || {
            set_currents(&notices).get(before).copied()
        })
        .await;
        until(
            "MISSION_CURRENT on the middle waypoint",
            Duration::from_secs(20),
            || (telemetry.borrow().mission_current == Some(index)).then_some(()),
        )
        .await;
        latencies.push(started.elapsed());
        items = notices
            .lock()
            .unwrap()
            .iter()
            .rev()
            .find_map(|n| match &n.output {
                Output::Command(Command::UploadMission { plan, .. }) => Some(plan.items.len()),
                _ => None,
            })
            .unwrap_or(0);
        // The vehicle reaches it and goes on: MISSION_CURRENT moves past.
        until(
            "the middle waypoint reached",
            Duration::from_secs(60),
            || (telemetry.borrow().mission_current != Some(index)).then_some(()),
        )
        .await;
        let states: Vec<FlightState> = notices
            .lock()
            .unwrap()
            .iter()
            .filter_map(|n| match n.output {
                Output::Notice(Notice::StateChanged { to, .. }) => Some(to),
                _ => None,
            })
            .collect();
        assert_eq!(states.last(), Some(&FlightState::FlyMission), "{states:?}");
    }
    station.stop().await;
    daemon.tree.stop().await;
    collector.abort();
    drop(sitl);
    let _ = std::fs::remove_dir_all(&dir);
    (latencies, items)
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn main() {
    let samples: usize = std::env::var("BENCH_MIDDLE_SAMPLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a tokio runtime");
    let mut rows = Vec::new();
    for waypoints in [10, 50, 200] {
        let (mut l, items) = runtime.block_on(fly(waypoints, samples));
        l.sort();
        let row = format!(
            "{waypoints:>4} waypoints ({items:>3} items uploaded): p50 {:>7.1} ms, p99 {:>7.1} ms, min {:>7.1} ms, max {:>7.1} ms",
            percentile(&l, 50.0).as_secs_f64() * 1e3,
            percentile(&l, 99.0).as_secs_f64() * 1e3,
            l[0].as_secs_f64() * 1e3,
            l[l.len() - 1].as_secs_f64() * 1e3,
        );
        println!("{row}");
        rows.push(row);
    }
    println!(
        "operator confirm -> MISSION_CURRENT on the middle waypoint, real ArduCopter SITL at speed-up 1, \
         in-process daemon tree, {samples} confirms per mission (p99 by nearest rank; seed limit 2 s, aim 150 ms):"
    );
    for row in rows {
        println!("  {row}");
    }
}
