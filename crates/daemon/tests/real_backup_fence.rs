//! The backup fence when mxd is gone: the daemon process flies real
//! ArduCopter or PX4 SIH with `executor.bit.backup_fence` on (the default),
//! is killed with SIGKILL in FLY_MISSION, and a pilot on a second ground
//! station then flies the vehicle out on the sticks
//! (`tests/interop/stick_push.py`, pymavlink). Nothing of mxd is left to
//! act: the autopilot's own fence, set and verified at the BIT with the
//! fences 100 m looser than mxd's, must switch to RTL at that line, stop the
//! vehicle within a multirotor's braking distance of it and bring it home.
//!
//! Built with `--features real-autopilots`; `just test-ardupilot` runs the
//! copter, `just test-px4` PX4. Fails with the path it looked in when the
//! binaries or pymavlink are missing, never skips.

#![cfg(feature = "real-autopilots")]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use mxd_core::geofence::FenceSet;
use mxd_core::position::LatLon;
use mxd_operator::OutboundEvent;
use mxd_sitl_runner::station::{Station, accepted};

mod common;
use common::ardupilot::{ArduPilot, Vehicle};
use common::px4::Px4;
use common::{free_port, root, signer, spawn_daemon_with_config};

/// How much looser the autopilot's fences are (the default).
const BACKUP_MARGIN_M: f64 = 100.0;
/// The pilot's stick points west, the mission's nearest fence edge.
const PUSH_BEARING_DEG: f64 = 270.0;

enum Autopilot {
    ArduCopter(ArduPilot),
    Px4(Px4),
}

impl Autopilot {
    fn connection(&self) -> String {
        match self {
            Autopilot::ArduCopter(a) => a.connection(),
            Autopilot::Px4(p) => p.connection(),
        }
    }

    /// The pilot's port, as pymavlink names it.
    fn pilot_port(&self) -> String {
        match self {
            Autopilot::ArduCopter(a) => format!("tcp:127.0.0.1:{}", 5762 + 10 * a.instance),
            Autopilot::Px4(p) => p.gcs_pymavlink(),
        }
    }

    /// How the vehicle is taken away (see the script): ArduCopter's
    /// fence avoidance stops a pilot's stick at the line in LOITER, PX4's
    /// feasibility check refuses a mission beyond its fence.
    fn push_method(&self) -> &'static str {
        match self {
            Autopilot::ArduCopter(_) => "mission",
            Autopilot::Px4(_) => "sticks",
        }
    }

    fn family(&self) -> &'static str {
        match self {
            Autopilot::ArduCopter(_) => "ardupilot",
            Autopilot::Px4(_) => "px4",
        }
    }

    fn log(&self) -> &Path {
        match self {
            Autopilot::ArduCopter(a) => a.log_path(),
            Autopilot::Px4(p) => p.log_path(),
        }
    }
}

/// The SITL daemon's configuration with the backup fence said out loud and
/// the paths made absolute, written into `dir`.
fn config(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join("config/sitl-daemon.toml")).unwrap();
    let mission = root().join("config/missions/copter-survey.json");
    let text = text
        .replace(
            "path = \"missions/copter-survey.json\"",
            &format!("path = {:?}", mission.display().to_string()),
        )
        .replace(
            "dir = \"../flights/daemon\"",
            &format!("dir = {:?}", dir.join("flights").display().to_string()),
        )
        .replace(
            "[executor.bit]\n",
            &format!(
                "[executor.bit]\nbackup_fence = true\nbackup_fence_margin_m = {BACKUP_MARGIN_M}\n"
            ),
        );
    assert!(text.contains("backup_fence = true"), "{text}");
    let path = dir.join("mxd.toml");
    std::fs::write(&path, text).unwrap();
    path
}

type Sample = (f64, f64, f64, f64, f64, Option<String>);

#[derive(serde::Deserialize, Debug)]
struct Push {
    ok: bool,
    error: Option<String>,
    rtl_at_s: Option<f64>,
    /// (wall s, lat, lon, rel alt m, ground speed m/s, mode)
    samples: Vec<Sample>,
    texts: Vec<(f64, String)>,
}

fn push_out(autopilot: &Autopilot, dir: &Path) -> Push {
    let script = root().join("tests/interop/stick_push.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(autopilot.pilot_port())
        .args(["--autopilot", autopilot.family()])
        .args(["--method", autopilot.push_method()])
        .args(["--bearing-deg", &PUSH_BEARING_DEG.to_string()])
        .args(["--push-s", "120", "--after-s", "45"])
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "running {}: {e} (python3 with pymavlink: just deps)",
                script.display()
            )
        });
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().unwrap_or_default();
    std::fs::write(dir.join("push.json"), line).unwrap();
    serde_json::from_str(line).unwrap_or_else(|e| {
        panic!(
            "{}: {e}\nstdout {stdout}\nstderr {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

async fn killed_mid_flight_and_pushed_out_turns_back_at_the_autopilots_fence(
    autopilot: Autopilot,
    dir: &Path,
) {
    let config = config(dir);
    let loaded = mxd::load::load(&config, None).expect("the test's config loads");
    assert!(loaded.config.executor.bit.backup_fence);
    let port = free_port();
    let url = format!("ws://127.0.0.1:{port}/");
    let mut daemon = spawn_daemon_with_config(dir, &config, &autopilot.connection(), port, 0, 1);
    let station = loop {
        match Station::connect(&url, signer(dir)).await {
            Ok(s) => break s,
            Err(_) => tokio::time::sleep(Duration::from_millis(300)).await,
        }
    };
    let bit = station.wait_state("BIT_OK", Duration::from_secs(240)).await;
    assert!(
        bit.is_ok(),
        "{bit:?}; logs in {}, autopilot {}",
        dir.display(),
        autopilot.log().display()
    );
    let backup_line = station
        .log
        .lock()
        .unwrap()
        .events
        .iter()
        .find_map(|r| match &r.event {
            OutboundEvent::BitReport { lines, .. } => lines
                .iter()
                .find(|l| l.reason.contains("backup fence set"))
                .map(|l| l.reason.clone()),
            _ => None,
        });
    let backup_line = backup_line.expect("the BIT reports the backup fence set and read back");
    eprintln!("BIT: {backup_line}");
    let r = station.launch("backup fence").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("FLY_MISSION", Duration::from_secs(180))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    daemon.kill().unwrap();
    daemon.wait().unwrap();
    station.stop().await;
    eprintln!("mxd killed in FLY_MISSION; the pilot pushes west");

    let push = push_out(&autopilot, dir);
    eprintln!(
        "pilot: ok {} rtl at {:?} s, {} samples; {}",
        push.ok,
        push.rtl_at_s,
        push.samples.len(),
        push.texts
            .iter()
            .map(|(_, t)| t.as_str())
            .collect::<Vec<_>>()
            .join(" | ")
    );
    assert!(
        push.ok,
        "{:?}; autopilot log {}",
        push.error,
        autopilot.log().display()
    );
    let rtl_at = push.rtl_at_s.unwrap();

    let mxds = FenceSet::new(&loaded.mission.fences);
    let backup = FenceSet::new(&mxd_core::geofence::backup::expanded(
        &loaded.mission.fences,
        BACKUP_MARGIN_M,
    ));
    let at = |s: &Sample| LatLon::new(s.1, s.2);
    let before: Vec<_> = push.samples.iter().filter(|s| s.0 <= rtl_at).collect();
    let after: Vec<_> = push.samples.iter().filter(|s| s.0 > rtl_at).collect();
    assert!(!before.is_empty() && !after.is_empty(), "{push:?}");

    // mxd's own line was crossed with nobody acting on it...
    let deepest_before = before
        .iter()
        .map(|s| mxds.distance_outside_m(at(s)))
        .fold(0.0, f64::max);
    assert!(
        deepest_before > BACKUP_MARGIN_M - 15.0,
        "the push reached only {deepest_before:.0} m past mxd's fence before the RTL: \
         something acted before the autopilot's own fence"
    );
    // ...and the autopilot's RTL came at its own copy, 100 m further out.
    let first_outside = push
        .samples
        .iter()
        .position(|s| backup.distance_outside_m(at(s)) > 0.0)
        .expect("the vehicle crossed the autopilot's fence");
    let crossing = &push.samples[first_outside];
    let vehicle_speed = crossing.4;
    let peak = push
        .samples
        .iter()
        .map(|s| backup.distance_outside_m(at(s)))
        .fold(0.0, f64::max);
    let margin = 10.0 + vehicle_speed * vehicle_speed / (2.0 * 1.25);
    eprintln!(
        "crossed the autopilot's fence at {:.1} s at about {vehicle_speed:.1} m/s; RTL at {rtl_at:.1} s; \
         at most {peak:.1} m past it (margin {margin:.0} m)",
        crossing.0
    );
    assert!(
        peak <= margin,
        "{peak:.1} m past the autopilot's fence, margin {margin:.0} m"
    );
    let rtl_outside = after
        .first()
        .map(|s| backup.distance_outside_m(at(s)))
        .unwrap();
    assert!(
        rtl_outside > -5.0,
        "the RTL came {:.0} m inside the autopilot's line: not its fence",
        -rtl_outside
    );
    // Home, inside mxd's own fence, with nobody else changing its mode.
    let last = after.last().unwrap();
    assert!(
        mxds.distance_outside_m(at(last)) == 0.0,
        "still {:.0} m outside mxd's fence {:.0} s after the RTL (mode {:?})",
        mxds.distance_outside_m(at(last)),
        last.0 - rtl_at,
        last.5
    );
    // Airborne, that is: PX4 goes back to the pilot's mode once landed.
    let mut modes: Vec<&str> = after
        .iter()
        .filter(|s| s.3 > 1.0)
        .filter_map(|s| s.5.as_deref())
        .collect();
    modes.dedup();
    assert!(
        modes.iter().all(|m| matches!(*m, "RTL" | "LAND")),
        "after the autopilot's RTL, airborne: {modes:?}"
    );
    // What mxd flew before it died holds the safety rules.
    common::assert_flight_safe(&dir.join("data"), &config, SPEEDUP);
}

const SPEEDUP: f64 = 4.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_arducopter_killed_mid_flight_is_turned_back_by_its_own_fence() {
    let dir = std::env::temp_dir().join(format!("mxd-real-backup-copter-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let copter = ArduPilot::start(Vehicle::Copter, SPEEDUP, &dir);
    killed_mid_flight_and_pushed_out_turns_back_at_the_autopilots_fence(
        Autopilot::ArduCopter(copter),
        &dir,
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_px4_killed_mid_flight_is_turned_back_by_its_own_fence() {
    let dir = std::env::temp_dir().join(format!("mxd-real-backup-px4-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let px4 = Px4::start(SPEEDUP, &dir);
    killed_mid_flight_and_pushed_out_turns_back_at_the_autopilots_fence(Autopilot::Px4(px4), &dir)
        .await;
}
