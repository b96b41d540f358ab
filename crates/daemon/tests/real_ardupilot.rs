//! The daemon process against real ArduCopter SITL
//! (`../shared/autopilots/ardupilot`, or `$MXD_AUTOPILOTS`): killed with
//! SIGKILL mid-flight and started again, it adopts the airborne vehicle and
//! never arms or takes off again; the event queue resumes with nothing lost
//! or repeated and the audit chain verifies. Then the operator link is cut
//! for longer than `lost_after`: the daemon commands RTL.
//!
//! Built with `--features real-autopilots` (`just test-ardupilot`); fails
//! with the path it looked in when the binaries are missing, never skips.
//! Instances from `MXD_SITL_FIRST_INSTANCE` (default 20) upwards.

#![cfg(feature = "real-autopilots")]

use std::fs::File;
use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use mxd::station::{Station, accepted};
use mxd_operator::{Action, OutboundEvent};

mod common;
use common::{free_port, root, signer, spawn_daemon};

fn autopilots() -> PathBuf {
    std::env::var_os("MXD_AUTOPILOTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared/autopilots"))
}

/// Real ArduCopter SITL on the first free instance; killed on drop.
struct Copter {
    child: Child,
    instance: u16,
    _claim: File,
}

impl Drop for Copter {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Copter {
    fn start(speedup: f64, run: &std::path::Path) -> Copter {
        let script = autopilots().join("ardupilot/start.sh");
        assert!(
            script.is_file(),
            "real ArduPilot SITL not found: {} must exist (set MXD_AUTOPILOTS)",
            script.display()
        );
        let first: u16 = std::env::var("MXD_SITL_FIRST_INSTANCE")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(20);
        for n in first..first + 10 {
            let claim =
                File::create(std::env::temp_dir().join(format!("mxd-sitl-ardupilot-{n}.claim")))
                    .unwrap();
            let base = 5760 + 10 * n;
            if claim.try_lock().is_err()
                || ![base, base + 2, base + 3]
                    .iter()
                    .all(|p| TcpListener::bind(("127.0.0.1", *p)).is_ok())
            {
                continue;
            }
            let log = File::create(run.join("sitl.log")).unwrap();
            let child = Command::new("bash")
                .arg(&script)
                .args(["copter", &n.to_string(), &speedup.to_string()])
                .env("ARDUPILOT_RUN_DIR", run.join("vehicle"))
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log)
                .spawn()
                .unwrap();
            eprintln!("real ArduCopter instance {n}, pid {}", child.id());
            return Copter {
                child,
                instance: n,
                _claim: claim,
            };
        }
        panic!(
            "no free ArduCopter SITL instance in {first}..{}",
            first + 10
        );
    }

    fn connection(&self) -> String {
        format!("tcpout:127.0.0.1:{}", 5760 + 10 * self.instance)
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_arducopter_sigkill_mid_flight_restart_adopts_then_operator_link_lost_rtl() {
    let dir = std::env::temp_dir().join(format!("mxd-real-sigkill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let copter = Copter::start(4.0, &dir);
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
    assert!(accepted(
        &station
            .command(Action::Launch, "real sigkill")
            .await
            .unwrap()
    ));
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
}
