//! One flipped bit in the operator's event queue (a middle record, as
//! SD-card rot leaves it) no longer grounds the drone: `mxd run` starts,
//! the ground station hears a critical `state_file` alert naming the file,
//! numbering stays above every event the old file held, and the mission
//! flies to DONE. Against the simulated vehicle.

use std::process::Command;
use std::time::Duration;

use mxd_operator::OutboundEvent;
use mxd_operator::events::Severity;
use mxd_operator::queue::EventQueue;
use mxd_sitl_runner::station::{Station, accepted};

mod common;
use common::{free_port, signer, simulated_copter, spawn_daemon};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flipped_bit_in_the_event_queue_is_quarantined_and_the_drone_flies() {
    let dir = std::env::temp_dir().join(format!("mxd-state-files-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let queue_dir = dir.join("data/operator/queue");
    {
        let mut q = EventQueue::open(&queue_dir, Default::default()).unwrap();
        for n in 1..=40 {
            q.publish(
                n,
                OutboundEvent::Alert {
                    severity: Severity::Info,
                    alert: "earlier_run".into(),
                    message: format!("event {n} of an earlier run"),
                },
            )
            .unwrap();
        }
    }
    let path = queue_dir.join("events.jsonl");
    let mut bytes = std::fs::read(&path).unwrap();
    let line_28: usize = bytes
        .split(|&b| b == b'\n')
        .take(27)
        .map(|l| l.len() + 1)
        .sum();
    bytes[line_28 + 4] ^= 0x01; // `"t":` → `"t";`
    std::fs::write(&path, bytes).unwrap();

    let sim = simulated_copter(10.0, 5).await;
    let connect = format!("udpout:{}", sim.local_addr());
    let port = free_port();
    let url = format!("ws://127.0.0.1:{port}/");
    let mut daemon = spawn_daemon(&dir, &connect, port, 1);
    let station = loop {
        if let Some(status) = daemon.try_wait().unwrap() {
            panic!(
                "mxd run exited with {status}: {}",
                std::fs::read_to_string(dir.join("mxd-1.log")).unwrap_or_default()
            );
        }
        match Station::connect(&url, signer(&dir)).await {
            Ok(s) => break s,
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    };
    let alert = station
        .wait_for("the state_file alert", Duration::from_secs(30), |e| {
            matches!(e, OutboundEvent::Alert { severity: Severity::Critical, alert, .. } if alert == "state_file")
        })
        .await
        .unwrap();
    let OutboundEvent::Alert { message, .. } = &alert.event else {
        unreachable!()
    };
    assert!(
        message.contains("events.jsonl") && message.contains("line 28"),
        "{message}"
    );
    assert!(
        alert.seq > 40,
        "seq {} reused a number of the old file",
        alert.seq
    );
    assert!(
        std::fs::read_dir(&queue_dir).unwrap().any(|e| e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with("events.corrupt-")),
        "the damaged file is kept"
    );

    station
        .wait_state("BIT_OK", Duration::from_secs(90))
        .await
        .unwrap();
    let r = station.launch("state files test").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    let done = station.wait_state("DONE", Duration::from_secs(120)).await;
    assert!(done.is_ok(), "{done:?}");
    {
        let log = station.log.lock().unwrap();
        assert!(log.events.iter().all(|r| r.seq > 40), "a number was reused");
        assert_eq!(log.duplicates, 0);
    }
    station.stop().await;
    let pid = daemon.id().to_string();
    Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert_eq!(daemon.wait().unwrap().code(), Some(0), "SIGTERM exit");
    let _ = sim.stop().await;
    common::assert_flight_safe(
        &dir.join("data"),
        &common::root().join("config/sitl-daemon.toml"),
        10.0,
    );
    let _ = std::fs::remove_dir_all(&dir);
}
