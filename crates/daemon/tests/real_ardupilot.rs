//! The daemon process against real ArduCopter SITL
//! (`../shared/autopilots/ardupilot`, or `$MXD_AUTOPILOTS`): killed with
//! SIGKILL mid-flight and started again, it adopts the airborne vehicle and
//! never arms or takes off again; the event queue resumes with nothing lost
//! or repeated and the audit chain verifies. Then the operator link is cut
//! for longer than `lost_after`: the daemon commands RTL. And killed
//! right after a middle-waypoint patch, the restarted daemon adopts the
//! patched mission (`common::patch_restart`, as `sigkill_patch.rs` on the
//! simulated copter).
//!
//! Built with `--features real-autopilots` (`just test-ardupilot`); fails
//! with the path it looked in when the binaries are missing, never skips.
//! Instances from `MXD_SITL_FIRST_INSTANCE` (default 20) upwards.

#![cfg(feature = "real-autopilots")]

use std::process::Command;
use std::time::Duration;

use mxd_operator::{Action, OutboundEvent};
use mxd_sitl_runner::station::{Station, accepted};

mod common;
use common::ardupilot::{ArduPilot, Vehicle};
use common::pilot::Pilot;
use common::{free_port, signer, spawn_daemon, spawn_daemon_with_health};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_arducopter_sigkill_mid_flight_restart_adopts_then_operator_link_lost_rtl() {
    let dir = std::env::temp_dir().join(format!("mxd-real-sigkill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let copter = ArduPilot::start(Vehicle::Copter, 4.0, &dir);
    let port = free_port();
    let url = format!("ws://127.0.0.1:{port}/");
    let mut first = spawn_daemon(&dir, &copter.connection(), port, 1);
    let station = loop {
        match Station::connect(&url, signer(&dir)).await {
            Ok(s) => break s,
            Err(_) => tokio::time::sleep(Duration::from_millis(300)).await,
        }
    };
    let bit = station.wait_state("BIT_OK", Duration::from_secs(240)).await;
    assert!(bit.is_ok(), "{bit:?}; see {}", dir.display());
    let r = station.launch("real sigkill").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("FLY_MISSION", Duration::from_secs(180))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_secs(3)).await;
    first.kill().unwrap();
    first.wait().unwrap();
    let before = station.log.lock().unwrap().events.len();

    let mut second = spawn_daemon(&dir, &copter.connection(), port, 2);
    let adopted = station
        .wait_for(
            "the adoption alert",
            Duration::from_secs(120),
            |e| matches!(e, OutboundEvent::Alert { alert, .. } if alert == "adopted"),
        )
        .await;
    assert!(adopted.is_ok(), "{adopted:?}; logs in {}", dir.display());
    station
        .wait_state("FLY_MISSION", Duration::from_secs(30))
        .await
        .expect("adopted into FLY_MISSION");
    // The operator goes silent for longer than lost_after (30 s): RTL.
    station.outage(Duration::from_secs(40)).await.unwrap();
    let rtl = station
        .wait_for("RTL after the operator link was lost", Duration::from_secs(30), |e| {
            matches!(e, OutboundEvent::Alert { message, .. } if message.to_lowercase().contains("lost"))
        })
        .await;
    assert!(rtl.is_ok(), "{rtl:?}");
    {
        let log = station.log.lock().unwrap();
        let after: Vec<String> = log.events[before..]
            .iter()
            .filter_map(|r| match &r.event {
                OutboundEvent::StateChanged { to, .. } => Some(to.clone()),
                _ => None,
            })
            .collect();
        assert!(
            !after.iter().any(|s| s == "ARMED" || s == "TAKE_OFF"),
            "armed or took off again after the restart: {after:?}"
        );
        assert!(
            log.gapless(),
            "{:?}",
            log.events.iter().map(|r| r.seq).collect::<Vec<_>>()
        );
        assert_eq!(log.duplicates, 0);
    }
    station.stop().await;
    let pid = second.id().to_string();
    Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert_eq!(second.wait().unwrap().code(), Some(0));
    let audit = dir.join("data/operator/audit.jsonl");
    mxd_operator::verify_audit(&audit).expect("audit chain verifies");
    common::assert_flight_safe(&dir.join("data"), &sitl_config(), 4.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_arducopter_sigkill_right_after_a_patch_adopts_the_patched_mission() {
    let dir = std::env::temp_dir().join(format!("mxd-real-patch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let copter = ArduPilot::start(Vehicle::Copter, 5.0, &dir);
    let flyer = common::patch_restart::Flyer::Real(copter, None);
    common::patch_restart::fly("real-copter", flyer, 5.0, false).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_arducopter_battery_override_moves_the_rtl_point_and_forged_is_refused() {
    let dir = std::env::temp_dir().join(format!("mxd-real-battery-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let copter = ArduPilot::start(Vehicle::Copter, 4.0, &dir);
    let port = free_port();
    let url = format!("ws://127.0.0.1:{port}/");
    let mut daemon = spawn_daemon(&dir, &copter.connection(), port, 1);
    let station = loop {
        match Station::connect(&url, signer(&dir)).await {
            Ok(s) => break s,
            Err(_) => tokio::time::sleep(Duration::from_millis(300)).await,
        }
    };
    station
        .wait_state("BIT_OK", Duration::from_secs(240))
        .await
        .unwrap();
    // A small pack: ArduPilot's remaining % falls with the mAh it counts.
    let ground = Pilot::connect(&copter.gcs_connection()).await;
    ground.set_param("BATT_CAPACITY", 1200.0).await;
    let forged = {
        let key = ed25519_dalek_key();
        mxd_operator::client::Signer::new(
            key,
            "sitl-operator",
            mxd_operator::client::CounterFile::new(dir.join("forged")),
        )
        .sign(Action::OverrideBattery { floor_pct: 5.0 }, "forged")
        .unwrap()
    };
    let r = station.send(forged).await.unwrap();
    assert!(!accepted(&r), "{r:?}");
    let r = station.launch("battery").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("FLY_MISSION", Duration::from_secs(180))
        .await
        .unwrap();
    let r = station
        .command(Action::OverrideBattery { floor_pct: 20.0 }, "nearly home")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    let rtl = station
        .wait_for("the low-battery RTL", Duration::from_secs(300), |e| {
            matches!(e, OutboundEvent::Alert { alert, message, .. }
                if alert == "failsafe" && message.contains("commanding RTL"))
        })
        .await;
    assert!(rtl.is_ok(), "{rtl:?}; logs in {}", dir.display());
    let pct = station
        .log
        .lock()
        .unwrap()
        .last_overlay
        .as_ref()
        .and_then(|o| o.battery_pct)
        .unwrap();
    // The overlay is a 5 Hz sample: it may lag the decision by a sample or two.
    assert!(
        pct <= 22.0,
        "RTL at {pct} %: the override put the RTL point at 20 %"
    );
    station.stop().await;
    Command::new("kill")
        .args(["-TERM", &daemon.id().to_string()])
        .status()
        .unwrap();
    assert_eq!(daemon.wait().unwrap().code(), Some(0));
    let audit = std::fs::read_to_string(dir.join("data/operator/audit.jsonl")).unwrap();
    // The forged one is counted in the refused-input summary, not a line of its own.
    assert!(
        audit.contains("nearly home")
            && !audit.contains("forged")
            && audit.contains("refused_summary"),
        "{audit}"
    );
    mxd_operator::verify_audit(&dir.join("data/operator/audit.jsonl")).unwrap();
}

/// A key the daemon does not know.
fn ed25519_dalek_key() -> ed25519_dalek::SigningKey {
    ed25519_dalek::SigningKey::from_bytes(&[0x66; 32])
}

/// GET `path` on loopback; the status and the body.
async fn http_get(port: u16, path: &str) -> (u16, String) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut buf = String::new();
    s.read_to_string(&mut buf).await.unwrap();
    let status = buf[9..12].parse().unwrap();
    (
        status,
        buf.split_once("\r\n\r\n")
            .map_or(String::new(), |(_, b)| b.to_string()),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_arducopter_mavlink_link_lost_turns_health_red_pauses_and_resumes() {
    let dir = std::env::temp_dir().join(format!("mxd-real-mavlost-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let copter = ArduPilot::start(Vehicle::Copter, 4.0, &dir);
    let upstream = format!("127.0.0.1:{}", 5760 + 10 * copter.instance);
    let proxy = mxd_sitl::proxy::Proxy::spawn(mxd_sitl::proxy::ProxyConfig {
        listen: mxd_sitl::proxy::ProxyEndpoint::Tcp("127.0.0.1:0".parse().unwrap()),
        upstream: mxd_sitl::proxy::ProxyEndpoint::Tcp(upstream.parse().unwrap()),
        loss_to_vehicle: 0.0,
        loss_from_vehicle: 0.0,
        seed: 1,
    })
    .await
    .unwrap();
    let port = free_port();
    let health = free_port();
    let url = format!("ws://127.0.0.1:{port}/");
    let connect = format!("tcpout:{}", proxy.local_addr());
    let mut daemon = spawn_daemon_with_health(&dir, &connect, port, health, 1);
    let station = loop {
        match Station::connect(&url, signer(&dir)).await {
            Ok(s) => break s,
            Err(_) => tokio::time::sleep(Duration::from_millis(300)).await,
        }
    };
    station
        .wait_state("BIT_OK", Duration::from_secs(240))
        .await
        .unwrap();
    let r = station.launch("link loss").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("FLY_MISSION", Duration::from_secs(180))
        .await
        .unwrap();
    proxy.set_outage(true);
    let lost = station
        .wait_for(
            "the autopilot link alert",
            Duration::from_secs(20),
            |e| matches!(e, OutboundEvent::Alert { alert, .. } if alert == "autopilot_link"),
        )
        .await;
    assert!(lost.is_ok(), "{lost:?}");
    tokio::time::sleep(Duration::from_secs(2)).await;
    let (status, body) = http_get(health, "/health").await;
    assert_eq!(status, 503, "{body}");
    assert!(
        body.contains("\"mavlink_link\",\"color\":\"red\""),
        "{body}"
    );
    let states_before = station.log.lock().unwrap().states();
    tokio::time::sleep(Duration::from_secs(6)).await;
    proxy.set_outage(false);
    let done = station.wait_state("DONE", Duration::from_secs(300)).await;
    assert!(done.is_ok(), "{done:?}; logs in {}", dir.display());
    let states = station.log.lock().unwrap().states();
    assert_eq!(
        states.iter().filter(|s| *s == "CONNECTED").count(),
        1,
        "the executor was reset: {states:?} (before the outage {states_before:?})"
    );
    station.stop().await;
    Command::new("kill")
        .args(["-TERM", &daemon.id().to_string()])
        .status()
        .unwrap();
    assert_eq!(daemon.wait().unwrap().code(), Some(0));
    proxy.shutdown().await;
    common::assert_flight_safe(&dir.join("data"), &sitl_config(), 4.0);
}

/// The configuration `spawn_daemon` flies with.
fn sitl_config() -> std::path::PathBuf {
    common::root().join("config/sitl-daemon.toml")
}
