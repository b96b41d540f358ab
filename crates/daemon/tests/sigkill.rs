//! The daemon process (`mxd run`) killed with SIGKILL mid-flight and
//! started again: it adopts the airborne vehicle (never re-arms or takes
//! off again), the operator's event queue resumes with nothing lost or
//! repeated, and the audit chain verifies. Against the simulated vehicle
//! here; `tests/tests/ardupilot.rs` flies the same against real ArduCopter.

use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use mxd_operator::OutboundEvent;
use mxd_sitl_runner::station::{Station, accepted};

mod common;
use common::{free_port, signer, simulated_copter, spawn_daemon};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_mid_flight_then_restart_adopts_and_the_queue_and_audit_survive() {
    let dir = std::env::temp_dir().join(format!("mxd-sigkill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let sim = simulated_copter(10.0, 3).await;
    // Count every disarmed → armed edge of the vehicle itself.
    let arms = Arc::new(AtomicU32::new(0));
    let mut state = sim.state();
    let counter = Arc::clone(&arms);
    let watcher = tokio::spawn(async move {
        let mut armed = false;
        while state.changed().await.is_ok() {
            let now = state.borrow_and_update().armed;
            if now && !armed {
                counter.fetch_add(1, Ordering::SeqCst);
            }
            armed = now;
        }
    });
    let connect = format!("udpout:{}", sim.local_addr());
    let port = free_port();
    let url = format!("ws://127.0.0.1:{port}/");
    let mut first = spawn_daemon(&dir, &connect, port, 1);
    let station = loop {
        match Station::connect(&url, signer(&dir)).await {
            Ok(s) => break s,
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    };
    station
        .wait_state("BIT_OK", Duration::from_secs(90))
        .await
        .unwrap();
    let r = station.launch("sigkill test").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("FLY_MISSION", Duration::from_secs(60))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    first.kill().unwrap(); // SIGKILL
    first.wait().unwrap();
    let events_before = station.log.lock().unwrap().events.len();
    assert!(sim.snapshot().armed, "still flying when the daemon died");

    let mut second = spawn_daemon(&dir, &connect, port, 2);
    let adopted = station
        .wait_for(
            "the adoption alert",
            Duration::from_secs(60),
            |e| matches!(e, OutboundEvent::Alert { alert, .. } if alert == "adopted"),
        )
        .await;
    assert!(adopted.is_ok(), "{adopted:?}");
    let done = station.wait_state("DONE", Duration::from_secs(120)).await;
    assert!(done.is_ok(), "{done:?}");
    assert_eq!(
        arms.load(Ordering::SeqCst),
        1,
        "the vehicle was armed again"
    );
    {
        let log = station.log.lock().unwrap();
        assert!(log.events.len() > events_before);
        assert!(
            log.gapless(),
            "{:?}",
            log.events.iter().map(|r| r.seq).collect::<Vec<_>>()
        );
        assert_eq!(log.duplicates, 0);
        let after: Vec<String> = log.events[events_before..]
            .iter()
            .filter_map(|r| match &r.event {
                OutboundEvent::StateChanged { to, .. } => Some(to.clone()),
                _ => None,
            })
            .collect();
        assert!(
            !after.iter().any(|s| s == "ARMED" || s == "TAKE_OFF"),
            "re-armed or took off again: {after:?}"
        );
    }
    station.stop().await;
    // SIGTERM: a clean stop, exit 0.
    let pid = second.id().to_string();
    Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    let status = second.wait().unwrap();
    assert_eq!(status.code(), Some(0), "SIGTERM exit");
    watcher.abort();
    let _ = sim.stop().await;
    let summary = mxd_operator::verify_audit(&dir.join("data/operator/audit.jsonl"))
        .expect("the audit chain verifies after SIGKILL");
    assert!(summary.accepted >= 1, "{summary:?}");
    // Both starts' tlogs, judged as one flight.
    common::assert_flight_safe(
        &dir.join("data"),
        &common::root().join("config/sitl-daemon.toml"),
        10.0,
    );
}
