//! The flight's tlog read by pymavlink, a MAVLink stack that shares nothing
//! with ours (`tests/interop/read_tlog.py`).
//!
//! If pymavlink decodes every frame, sees both sides of the conversation
//! (our HEARTBEAT as an onboard controller, the vehicle's, our
//! MISSION_ITEM_INT upload, the vehicle's MISSION_ITEM_REACHED) and finds
//! the timestamps in order and inside the flight's wall-clock window, the
//! file is a standard tlog other tools can replay. pymavlink is required:
//! the test fails, not skips, without it.

use std::process::Command;

use mxd_core::executor::Variant;
use mxd_core::mission::build::build_plan;
use serde_json::Value;

use crate::util::{self, copter_flight};

const INSTALL_HINT: &str =
    "pymavlink is required for this test: run `python3 -m pip install pymavlink`";

/// MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID: how a companion
/// computer announces itself.
const MAV_TYPE_ONBOARD_CONTROLLER: u64 = 18;
const MAV_AUTOPILOT_INVALID: u64 = 8;
const MAV_TYPE_QUADROTOR: u64 = 2;
const MAV_AUTOPILOT_ARDUPILOTMEGA: u64 = 3;
const OUR_COMPONENT_ID: u64 = 191;

fn read_tlog(path: &std::path::Path) -> Value {
    let probe = Command::new("python3")
        .args(["-c", "import pymavlink.mavutil"])
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 ({e}); {INSTALL_HINT}"));
    assert!(
        probe.status.success(),
        "{INSTALL_HINT}\npython3 said: {}",
        String::from_utf8_lossy(&probe.stderr)
    );
    let script = util::root().join("tests/interop/read_tlog.py");
    let output = Command::new("python3")
        .arg(&script)
        .arg(path)
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "read_tlog.py exited {:?}\nstdout: {stdout}\nstderr: {}",
        output.status.code(),
        String::from_utf8_lossy(&output.stderr)
    );
    let line = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("read_tlog.py output is not one JSON line ({e}): {stdout}"))
}

#[test]
fn pymavlink_reads_the_copter_tlog_cleanly() {
    let f = copter_flight();
    let summary = read_tlog(&f.result.report_dir.join("flight.tlog"));
    assert_eq!(summary["ok"], true, "{summary}");

    let messages = summary["messages"].as_u64().unwrap_or(0);
    assert!(
        messages >= 2_000,
        "only {messages} messages decoded: {summary}"
    );
    assert_eq!(summary["bad_data"], 0, "bad frames: {summary}");
    assert_eq!(summary["receive_errors"], 0, "receive errors: {summary}");
    // Every frame the link had logged when the runner read its counters
    // (just before shutdown, which may log a few more) is one pymavlink decoded.
    let logged = f.result.link_stats.tlog_frames;
    assert!(
        messages >= logged && messages - logged <= logged / 100,
        "pymavlink decoded {messages} frames, the link logged {logged}"
    );

    let heartbeats = summary["heartbeats"].as_array().expect("heartbeats");
    let count = |component: u64, mav_type: u64, autopilot: u64| {
        heartbeats
            .iter()
            .filter(|h| {
                h["component"] == component
                    && h["mav_type"] == mav_type
                    && h["autopilot"] == autopilot
            })
            .filter_map(|h| h["count"].as_u64())
            .sum::<u64>()
    };
    let wall_s = f.ended_unix_s - f.started_unix_s;
    let ours = count(
        OUR_COMPONENT_ID,
        MAV_TYPE_ONBOARD_CONTROLLER,
        MAV_AUTOPILOT_INVALID,
    );
    // 1 Hz of wall time from us; 1 Hz of sim time (SPEEDUP x faster) from the vehicle.
    assert!(
        ours as f64 >= wall_s - 3.0,
        "{ours} of our heartbeats in {wall_s:.1} s: {summary}"
    );
    let vehicle = count(1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert!(
        vehicle as f64 >= (wall_s - 3.0) * util::SPEEDUP * 0.5,
        "{vehicle} vehicle heartbeats in {wall_s:.1} s: {summary}"
    );

    let plan = build_plan(&f.mission(), Variant::Multirotor);
    let uploaded = summary["mission_item_int"][format!("1:{OUR_COMPONENT_ID}")]
        .as_u64()
        .unwrap_or(0);
    // Home + the mission, the fence (the autopilot's backup copy, 100 m
    // looser: the small exclusion circle is gone from it), the rally point,
    // each at least once.
    let fence_items = mxd_link::mission::encode_fences(&mxd_core::geofence::backup::expanded(
        &plan.fences,
        100.0,
    ))
    .len();
    let minimum = plan.items.len() + 1 + fence_items + plan.rally.len();
    assert!(
        uploaded as usize >= minimum,
        "{uploaded} MISSION_ITEM_INT from us, expected at least {minimum}: {summary}"
    );

    let reached: Vec<u64> = summary["mission_item_reached"]
        .as_array()
        .expect("reached")
        .iter()
        .filter_map(Value::as_u64)
        .collect();
    // ArduPilot numbers the wire mission with home at seq 0.
    let waypoint_seqs: Vec<u64> = plan
        .items
        .iter()
        .enumerate()
        .filter(|(_, item)| item.waypoint_id().is_some())
        .map(|(i, _)| i as u64 + 1)
        .collect();
    let mut last = 0;
    for seq in &waypoint_seqs {
        let at = reached
            .iter()
            .position(|r| r == seq)
            .unwrap_or_else(|| panic!("no MISSION_ITEM_REACHED for seq {seq}: {reached:?}"));
        assert!(at >= last, "seq {seq} reached out of order: {reached:?}");
        last = at;
    }

    let first = summary["first_ts"].as_f64().expect("first_ts");
    let end = summary["last_ts"].as_f64().expect("last_ts");
    assert_eq!(summary["timestamps_backwards"], 0, "{summary}");
    assert!(
        first >= f.started_unix_s - 1.0 && end <= f.ended_unix_s + 1.0 && first < end,
        "timestamps {first}..{end} outside the flight's wall window {}..{}",
        f.started_unix_s,
        f.ended_unix_s
    );
    assert!(
        end - first >= wall_s * 0.5,
        "tlog spans {:.1} s of a {wall_s:.1} s flight",
        end - first
    );
}
