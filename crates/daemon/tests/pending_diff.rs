//! The post-flight MapObjects diff across a SIGKILL of the daemon: the
//! ground server takes the first push and the answer is lost (the
//! connection drops after the commit), the daemon is killed while it waits
//! to try again, and the next `mxd run` delivers the diff from disk. The
//! server holds it exactly once, and nothing is left pending.

use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};

use mxd_core::position::LatLon;
use mxd_ground::{Fault, GroundConfig, GroundServer};
use mxd_operator::{Action, OutboundEvent};
use mxd_sitl_runner::station::{Station, accepted};

mod common;
use common::targets::{Detector, free_udp};
use common::{DaemonProcess, free_port, root, signer, simulated_copter};

/// Near the survey's first leg.
const TARGET: (f64, f64) = (-35.36290, 149.16680);

fn spawn(
    dir: &Path,
    connect: &str,
    operator_port: u16,
    feed: SocketAddr,
    server: &str,
    n: u32,
) -> DaemonProcess {
    let log = std::fs::File::create(dir.join(format!("mxd-{n}.log"))).unwrap();
    std::process::Command::new(env!("CARGO_BIN_EXE_mxd"))
        .args(["run", "--sitl", "--log-format", "json", "--config"])
        .arg(root().join("config/sitl-daemon.toml"))
        .args(["--connect", connect])
        .args(["--health-listen", "127.0.0.1:0"])
        .args(["--operator-listen", &format!("127.0.0.1:{operator_port}")])
        .arg("--data-dir")
        .arg(dir.join("data"))
        .args(["--scan-feed", &feed.to_string(), "--ground-server", server])
        .stdout(std::process::Stdio::null())
        .stderr(log)
        .spawn()
        .map(DaemonProcess)
        .expect("mxd runs")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pending_diff_survives_a_sigkill_and_is_applied_exactly_once() {
    let dir = std::env::temp_dir().join(format!("mxd-pending-diff-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let server = GroundServer::start(GroundConfig::loopback(dir.join("ground.sqlite")))
        .await
        .expect("ground server starts");
    let sim = simulated_copter(20.0, 4).await;
    let connect = format!("udpout:{}", sim.local_addr());
    let port = free_port();
    let feed = free_udp();
    let url = format!("ws://127.0.0.1:{port}/");
    let mut first = spawn(&dir, &connect, port, feed, &server.base_url(), 1);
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
    let r = station.launch("pending diff").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("FLY_MISSION", Duration::from_secs(60))
        .await
        .unwrap();

    // A target is seen and confirmed: it goes into this flight's diff.
    Detector::new(feed)
        .await
        .sight(5, "vehicle", LatLon::new(TARGET.0, TARGET.1))
        .await;
    let shown = station
        .wait_for("target candidate", Duration::from_secs(10), |e| {
            matches!(e, OutboundEvent::TargetCandidate(_))
        })
        .await
        .unwrap();
    let OutboundEvent::TargetCandidate(c) = shown.event else {
        unreachable!()
    };
    let r = station
        .command(
            Action::ConfirmTarget {
                candidate_id: c.candidate_id,
            },
            "a car in the field",
        )
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");

    // The server applies the push and the answer never comes back.
    server.set_fault(Fault::DropAfterCommit).await.unwrap();
    station
        .wait_state("DONE", Duration::from_secs(120))
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let key = loop {
        let records = server.key_records().unwrap();
        if let Some(r) = records.first() {
            break r.idempotency_key.clone();
        }
        assert!(Instant::now() < deadline, "no push reached the server");
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(
        common::pending_diffs(&dir).len(),
        1,
        "kept on disk: {:?}",
        common::pending_diffs(&dir)
    );
    // Killed between attempts (the next is 2 s after the first).
    first.kill().unwrap();
    first.wait().unwrap();
    station.stop().await;
    assert_eq!(
        common::pending_diffs(&dir).len(),
        1,
        "the pending diff outlived the SIGKILL"
    );

    server.set_fault(Fault::None).await.unwrap();
    let mut second = spawn(&dir, &connect, port, feed, &server.base_url(), 2);
    let deadline = Instant::now() + Duration::from_secs(30);
    while !common::pending_diffs(&dir).is_empty() {
        assert!(
            Instant::now() < deadline,
            "not delivered after the restart: {:?}",
            common::pending_diffs(&dir)
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let records = server.key_records().unwrap();
    assert_eq!(records.len(), 1, "one diff, one key: {records:?}");
    let record = &records[0];
    assert_eq!(record.idempotency_key, key);
    assert!(
        record.requests >= 2,
        "sent again after the restart: {record:?}"
    );
    assert_eq!(record.applications, 1, "applied exactly once: {record:?}");
    assert_eq!(
        record.receipt.as_ref().expect("acknowledged").created,
        1,
        "the confirmed target is on the server"
    );
    let _ = second.kill();
    let _ = second.wait();
    common::assert_flight_safe(
        &dir.join("data"),
        &root().join("config/sitl-daemon.toml"),
        20.0,
    );
    let _ = sim.stop().await;
    server.stop().await;
}
