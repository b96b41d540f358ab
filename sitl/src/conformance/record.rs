//! Turning what the vehicle said into the facts a recording keeps: names instead of numbers for
//! enums and bits, seconds of vehicle time, NaN spelled out (JSON has none), items field by field.

use mavlink::dialects::ardupilotmega::*;
use serde_json::{Value, json};

use super::conv::Item;

/// Vehicle time in seconds, to the centisecond.
pub fn secs(ms: u64) -> Value {
    json!((ms as f64 / 10.0).round() / 100.0)
}

/// A duration between two vehicle times in seconds (negative if `to` is before `from`).
pub fn secs_between(from_ms: u64, to_ms: u64) -> Value {
    json!(((to_ms as f64 - from_ms as f64) / 10.0).round() / 100.0)
}

/// A float field exactly as the vehicle sent it; NaN and infinities as strings.
pub fn f32v(x: f32) -> Value {
    if x.is_nan() {
        json!("NaN")
    } else if x.is_infinite() {
        json!(if x > 0.0 { "inf" } else { "-inf" })
    } else {
        json!(f64::from(x))
    }
}

/// Metres, rounded to the decimetre (measured values, compared with a tolerance).
pub fn metres(x: f64) -> Value {
    json!((x * 10.0).round() / 10.0)
}

pub fn rate_hz(count: usize, window_ms: u64) -> Value {
    json!((count as f64 * 1000.0 / window_ms as f64 * 10.0).round() / 10.0)
}

fn strip<'a>(s: &'a str, prefix: &str) -> &'a str {
    s.strip_prefix(prefix).unwrap_or(s)
}

pub fn cmd_name(c: MavCmd) -> String {
    strip(&format!("{c:?}"), "MAV_CMD_").to_string()
}

pub fn frame_name(f: MavFrame) -> String {
    strip(&format!("{f:?}"), "MAV_FRAME_").to_string()
}

pub fn result_name(r: Option<MavResult>) -> Value {
    match r {
        Some(r) => json!(strip(&format!("{r:?}"), "MAV_RESULT_")),
        None => json!("NO_ACK"),
    }
}

pub fn mission_result_name(r: Option<MavMissionResult>) -> Value {
    match r {
        Some(r) => json!(strip(&format!("{r:?}"), "MAV_MISSION_")),
        None => json!("NO_ACK"),
    }
}

pub fn sensor_names(bits: MavSysStatusSensor) -> Vec<String> {
    bits.iter_names()
        .map(|(n, _)| strip(strip(n, "MAV_SYS_STATUS_SENSOR_"), "MAV_SYS_STATUS_").to_string())
        .collect()
}

pub fn ekf_names(flags: EkfStatusFlags) -> Vec<String> {
    flags
        .iter_names()
        .map(|(n, _)| strip(n, "EKF_").to_string())
        .collect()
}

pub fn item_json(it: &Item) -> Value {
    json!({
        "command": cmd_name(it.command),
        "frame": frame_name(it.frame),
        "p1": f32v(it.param1),
        "p2": f32v(it.param2),
        "p3": f32v(it.param3),
        "p4": f32v(it.param4),
        "x": it.x,
        "y": it.y,
        "z": f32v(it.z),
        "autocontinue": it.autocontinue,
    })
}

pub fn float_item_json(it: &MISSION_ITEM_DATA) -> Value {
    json!({
        "command": cmd_name(it.command),
        "frame": frame_name(it.frame),
        "p1": f32v(it.param1),
        "p2": f32v(it.param2),
        "p3": f32v(it.param3),
        "p4": f32v(it.param4),
        "x": f32v(it.x),
        "y": f32v(it.y),
        "z": f32v(it.z),
        "autocontinue": it.autocontinue,
    })
}

/// Drops consecutive repeats: `[1, 1, 2, 2, 1]` → `[1, 2, 1]`.
pub fn dedup_consecutive<T: PartialEq + Clone>(xs: &[T]) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for x in xs {
        if out.last() != Some(x) {
            out.push(x.clone());
        }
    }
    out
}
