//! Interop with an independent MAVLink stack: pymavlink uploads a mission to the
//! simulated copter over real loopback UDP, downloads it back and compares it
//! (`tests/interop/pymavlink_mission.py`). A second implementation agreeing with
//! the sim's mission protocol is evidence that the sim, not just our own
//! client, speaks MAVLink correctly. pymavlink is required: CI installs it.

use std::process::Command;
use std::time::Duration;

use mxd_sitl::{Endpoint, Profile, SimConfig};

const INSTALL_HINT: &str =
    "pymavlink is required for this test: run `python3 -m pip install pymavlink`";

fn script_path() -> String {
    format!(
        "{}/../tests/interop/pymavlink_mission.py",
        env!("CARGO_MANIFEST_DIR")
    )
}

fn require_pymavlink() {
    let probe = Command::new("python3")
        .args(["-c", "import pymavlink.mavutil"])
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 ({e}); {INSTALL_HINT}"));
    assert!(
        probe.status.success(),
        "{INSTALL_HINT}\npython3 said: {}",
        String::from_utf8_lossy(&probe.stderr)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pymavlink_uploads_and_downloads_a_mission() {
    require_pymavlink();
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    cfg.speedup = 10.0;
    let handle = mxd_sitl::spawn(cfg, Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()))
        .await
        .expect("sim spawns");
    let addr = handle.local_addr();
    let script = script_path();
    let child = tokio::task::spawn_blocking(move || {
        Command::new("python3")
            .arg(&script)
            .arg(format!("udpout:{addr}"))
            .output()
    });
    let output = tokio::time::timeout(Duration::from_secs(60), child)
        .await
        .expect("pymavlink script still running after 60 s")
        .expect("join")
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "pymavlink_mission.py exited {:?}\nstdout: {stdout}\nstderr: {stderr}",
        output.status.code()
    );
    let line = stdout.lines().last().unwrap_or_default();
    let result: serde_json::Value = serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("script output is not one JSON line ({e}): {stdout}"));
    assert_eq!(result["ok"], true, "{result}");
    assert_eq!(result["uploaded"], 5, "{result}");
    assert_eq!(result["downloaded"], 5, "{result}");
    let home = handle.snapshot().home;
    assert_eq!(
        result["items"][0]["x"].as_i64(),
        Some(mxd_sitl::geo::deg_to_e7(home.lat_deg) as i64),
        "seq 0 is not the sim's home: {result}"
    );

    let mut state = handle.state();
    let held = tokio::time::timeout(
        Duration::from_secs(5),
        state.wait_for(|s| s.mission_count == 5),
    )
    .await
    .is_ok_and(|r| r.is_ok());
    assert!(
        held,
        "sim holds {} mission items, pymavlink uploaded 5",
        handle.snapshot().mission_count
    );
    drop(state);
    let summary = handle.stop().await.expect("sim stops cleanly");
    assert!(summary.rx_messages > 0);
}
