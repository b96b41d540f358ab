//! Upload verification held to the real autopilots: every item the
//! conformance probes uploaded to real ArduCopter, ArduPlane and PX4 SITL,
//! with what each vehicle handed back (`sitl/conformance/fixtures`), must
//! verify, and the same read-back with a field changed that the vehicle
//! does store must not.

#![allow(deprecated)]

use std::path::Path;

use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame};
use mxd_core::telemetry::AutopilotKind;
use mxd_link::VehicleClass;
use mxd_link::stored::{StorageModel, item_mismatch};
use num_traits::FromPrimitive;
use serde_json::Value;

fn recording(profile: &str) -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../sitl/conformance/fixtures")
        .join(profile)
        .join("recording.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("a recording is JSON")
}

fn command(name: &str) -> MavCmd {
    let wanted = format!("MAV_CMD_{name}");
    (0..=u16::MAX as u32)
        .filter_map(MavCmd::from_u32)
        .find(|c| format!("{c:?}") == wanted || format!("{c:?}") == name)
        .unwrap_or_else(|| panic!("no MAV_CMD named {name}"))
}

fn frame(name: &str) -> MavFrame {
    let wanted = format!("MAV_FRAME_{name}");
    (0..64u32)
        .filter_map(MavFrame::from_u32)
        .find(|f| format!("{f:?}") == wanted)
        .unwrap_or_else(|| panic!("no MAV_FRAME named {name}"))
}

fn float(v: &Value) -> f32 {
    match v {
        Value::String(s) if s == "NaN" => f32::NAN,
        v => v.as_f64().unwrap_or_else(|| panic!("not a number: {v}")) as f32,
    }
}

fn item(v: &Value) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: float(&v["p1"]),
        param2: float(&v["p2"]),
        param3: float(&v["p3"]),
        param4: float(&v["p4"]),
        x: v["x"].as_i64().expect("x") as i32,
        y: v["y"].as_i64().expect("y") as i32,
        z: float(&v["z"]),
        command: command(v["command"].as_str().expect("command")),
        frame: frame(v["frame"].as_str().expect("frame")),
        autocontinue: v["autocontinue"].as_u64().expect("autocontinue") as u8,
        ..Default::default()
    }
}

/// (what, uploaded, stored) for every item the vehicle accepted, home slot
/// excepted: every kind, and DO items in the frames ground stations give them.
fn pairs(profile: &str) -> Vec<(String, MISSION_ITEM_INT_DATA, MISSION_ITEM_INT_DATA)> {
    let r = recording(profile);
    ["every_kind", "do_item_frames"]
        .into_iter()
        .flat_map(|section| {
            r["items"][section]["items"]
                .as_array()
                .unwrap_or_else(|| panic!("{profile}: no items.{section}"))
                .clone()
        })
        .collect::<Vec<_>>()
        .iter()
        .filter(|i| i["what"] != "home slot")
        .map(|i| {
            (
                i["what"].as_str().unwrap_or_default().to_string(),
                item(&i["sent"]),
                item(&i["got"]),
            )
        })
        .collect()
}

fn model(profile: &str) -> StorageModel {
    match profile {
        "arducopter" => StorageModel::new(AutopilotKind::ArduPilot, VehicleClass::Copter),
        "arduplane" => StorageModel::new(AutopilotKind::ArduPilot, VehicleClass::FixedWing),
        _ => StorageModel::new(AutopilotKind::Px4, VehicleClass::Copter),
    }
}

const PROFILES: [&str; 3] = ["arducopter", "arduplane", "px4"];

#[test]
fn every_read_back_of_the_real_autopilots_verifies() {
    for profile in PROFILES {
        let pairs = pairs(profile);
        assert!(
            pairs.len() > 25,
            "{profile}: only {} items recorded",
            pairs.len()
        );
        for (what, sent, got) in &pairs {
            assert_eq!(
                item_mismatch(model(profile), sent, got),
                None,
                "{profile}: {what}: sent {sent:?}, the vehicle stored {got:?}"
            );
        }
    }
}

#[test]
fn a_changed_position_command_or_altitude_is_caught_on_every_autopilot() {
    for profile in PROFILES {
        for (what, sent, got) in pairs(profile) {
            let mut moved = got.clone();
            moved.x += 10;
            assert!(
                item_mismatch(model(profile), &sent, &moved).is_some(),
                "{profile}: {what}: a moved item verified"
            );
            let mut other = got.clone();
            other.command = if got.command == MavCmd::MAV_CMD_NAV_WAYPOINT {
                MavCmd::MAV_CMD_NAV_LAND
            } else {
                MavCmd::MAV_CMD_NAV_WAYPOINT
            };
            assert!(
                item_mismatch(model(profile), &sent, &other).is_some(),
                "{profile}: {what}: another command verified"
            );
            let mut higher = got.clone();
            higher.z += 1.0;
            assert!(
                item_mismatch(model(profile), &sent, &higher).is_some(),
                "{profile}: {what}: another altitude verified"
            );
        }
    }
}

#[test]
fn a_changed_stored_parameter_is_caught() {
    // Parameters the vehicles are known to keep, changed in the read-back.
    let cases = [
        ("arducopter", "waypoint, all four params, relative int", 1),
        ("arduplane", "waypoint, all four params, relative int", 2),
        ("px4", "waypoint, all four params, relative int", 2),
        ("arducopter", "change speed, ground speed", 2),
        ("px4", "loiter unlimited", 3),
    ];
    for (profile, what, param) in cases {
        let (_, sent, got) = pairs(profile)
            .into_iter()
            .find(|(w, ..)| w == what)
            .unwrap_or_else(|| panic!("{profile}: no {what} in the recording"));
        let mut changed = got.clone();
        match param {
            1 => changed.param1 += 1.0,
            2 => changed.param2 += 1.0,
            _ => changed.param3 += 1.0,
        }
        assert!(
            item_mismatch(model(profile), &sent, &changed).is_some(),
            "{profile}: {what}: param{param} changed and still verified"
        );
    }
}
