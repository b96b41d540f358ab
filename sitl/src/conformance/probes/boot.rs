//! Boot to ready: what streams unasked, what SET_MESSAGE_INTERVAL does, how the estimator flags,
//! SYS_STATUS bits, GPS fix, position and home appear over boot, when arming first succeeds and
//! what the vehicle says when it refuses earlier.

use std::collections::BTreeMap;

use mavlink::dialects::ardupilotmega::*;
use serde_json::{Map, Value, json};

use super::super::conv::{Conversation, Result, name};
use super::super::record::*;
use super::{Modes, is_refusal_text};
use crate::config::Profile;

/// Messages a probe asks for, at these intervals. SYSTEM_TIME at 20 Hz is the probes' clock.
pub const STREAMS: [(u32, &str, f32); 9] = [
    (2, "SYSTEM_TIME", 50_000.0),
    (1, "SYS_STATUS", 500_000.0),
    (24, "GPS_RAW_INT", 500_000.0),
    (33, "GLOBAL_POSITION_INT", 250_000.0),
    (193, "EKF_STATUS_REPORT", 500_000.0),
    (242, "HOME_POSITION", 1_000_000.0),
    (42, "MISSION_CURRENT", 1_000_000.0),
    (245, "EXTENDED_SYS_STATE", 250_000.0),
    (30, "ATTITUDE", 250_000.0),
];

/// The periodic messages a companion uses; the rates of others are kept as information only.
const STREAMS_OF_INTEREST: [&str; 13] = [
    "HEARTBEAT",
    "SYS_STATUS",
    "SYSTEM_TIME",
    "GPS_RAW_INT",
    "ATTITUDE",
    "GLOBAL_POSITION_INT",
    "VFR_HUD",
    "MISSION_CURRENT",
    "BATTERY_STATUS",
    "HOME_POSITION",
    "EXTENDED_SYS_STATE",
    "EKF_STATUS_REPORT",
    "LOCAL_POSITION_NED",
];

const UNASKED_WINDOW_MS: u64 = 5000;
const READY_DEADLINE_MS: u64 = 150_000;
const ARM_RETRY_MS: u64 = 2000;

/// Rates of the streams in `[from_ms, to_ms)` that delivered at least `min_count` messages.
fn rates(log: &[(u64, MavMessage)], from_ms: u64, to_ms: u64, min_count: usize) -> Value {
    let mut arrivals: BTreeMap<&str, Vec<u64>> = BTreeMap::new();
    for (t, m) in log {
        if *t >= from_ms && *t < to_ms {
            arrivals.entry(name(m)).or_default().push(*t);
        }
    }
    let mut out = Map::new();
    let mut others = Vec::new();
    for (n, times) in arrivals {
        if STREAMS_OF_INTEREST.contains(&n) {
            let periodic = periodic_arrivals(&times);
            if let (Some(first), Some(last)) = (periodic.first(), periodic.last())
                && periodic.len() >= min_count
                && last > first
            {
                out.insert(n.to_string(), rate_hz(periodic.len() - 1, last - first));
            }
        } else if times.len() >= min_count
            && !matches!(n, "STATUSTEXT" | "PARAM_VALUE" | "COMMAND_ACK" | "TIMESYNC")
        {
            others.push(n.to_string());
        }
    }
    out.insert("info_other_streams".into(), json!(others));
    Value::Object(out)
}

/// Streams slower than this period are checked for event-driven extras.
const SLOW_STREAM_MS: u64 = 200;

/// The arrivals that belong to the stream's schedule. ArduPilot also sends some streamed
/// messages when what they report changes (ArduPlane moves home while disarmed and sends
/// HOME_POSITION each time), so on a slow stream an arrival within half the usual period of the
/// one before is an extra, not the rate. Fast streams are left whole: their arrival times are
/// quantised by the 20 Hz clock the probes read, and halving their median would drop real ones.
fn periodic_arrivals(times: &[u64]) -> Vec<u64> {
    let mut gaps: Vec<u64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_unstable();
    let median = gaps.get(gaps.len() / 2).copied().unwrap_or(0);
    if median < SLOW_STREAM_MS {
        return times.to_vec();
    }
    let mut kept: Vec<u64> = Vec::with_capacity(times.len());
    for &t in times {
        if kept.last().is_none_or(|&k| t - k >= median / 2) {
            kept.push(t);
        }
    }
    kept
}

pub fn run(c: &mut Conversation, modes: &Modes, rec: &mut Map<String, Value>) -> Result<()> {
    c.clear_log();
    let first = c.wait_for(60_000, |m| {
        matches!(m, MavMessage::HEARTBEAT(_)).then_some(())
    })?;
    if first.is_none() {
        rec.insert("error".into(), json!("no HEARTBEAT within 60 s"));
        return Ok(());
    }
    let t0 = c.now_ms();
    rec.insert("first_heartbeat_s".into(), secs(t0));

    // Unasked: listen only. Then one arm attempt well before the vehicle can be ready.
    c.idle(UNASKED_WINDOW_MS)?;
    rec.insert(
        "unasked_hz".into(),
        // From 2.5 s: ArduCopter doubles its heartbeats for the first two seconds after boot.
        rates(c.since(0), t0 + 2500, t0 + UNASKED_WINDOW_MS, 2),
    );
    let asked_arm = c.now_ms();
    let early = c.arm(true)?;
    // ArduCopter can queue the last of its refusal texts behind the ACK (seen
    // live under load, once more than half a second of vehicle time late), so
    // the texts are read a while after the answer.
    c.idle(1500)?;
    rec.insert(
        "arm_too_early".into(),
        json!({"result": result_name(early.result), "texts": refusals(&c.texts_since(asked_arm))}),
    );
    if early.result == Some(MavResult::MAV_RESULT_ACCEPTED) {
        c.arm(false)?;
    }
    let home_req = c.command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [242.0, 0., 0., 0., 0., 0., 0.],
    )?;
    let home_sent = home_req
        .also
        .iter()
        .any(|m| matches!(m, MavMessage::HOME_POSITION(_)));
    rec.insert(
        "early_home_request".into(),
        json!({"t_s": secs(c.now_ms()), "result": result_name(home_req.result), "home_position_sent": home_sent}),
    );

    let mut set = Map::new();
    for (id, n, us) in STREAMS {
        let out = c.set_interval(id, us)?;
        set.insert(n.to_string(), result_name(out.result));
    }
    rec.insert("set_message_interval".into(), Value::Object(set));
    let asked_at = c.now_ms();
    c.idle(5000)?;
    rec.insert(
        "asked_hz".into(),
        rates(c.since(0), asked_at + 1000, asked_at + 5000, 3),
    );

    // Wait for readiness, trying to arm every few seconds once SYS_STATUS says pre-arm passes.
    let deadline = t0 + READY_DEADLINE_MS;
    let mut armable_ms = None;
    let mut refused: Vec<(u64, String)> = Vec::new();
    let mut mode_refusals: Vec<(u64, String)> = Vec::new();
    let mut next_try = c.now_ms();
    while c.now_ms() < deadline {
        c.idle(next_try.saturating_sub(c.now_ms()))?;
        next_try = c.now_ms() + ARM_RETRY_MS;
        if !prearm_healthy(c.since(0)) && c.now_ms() < t0 + 60_000 {
            continue;
        }
        if let Some(m) = modes.arm_mode
            && c.mode().map(|(cm, _)| cm) != Some(m)
        {
            let out = c.set_mode(m)?;
            if out.result != Some(MavResult::MAV_RESULT_ACCEPTED) {
                let t = c.now_ms();
                push_new(&mut mode_refusals, t, &out.texts, &out.result);
                continue;
            }
        }
        let out = c.arm(true)?;
        if out.result == Some(MavResult::MAV_RESULT_ACCEPTED) {
            armable_ms = Some(c.now_ms());
            c.arm(false)?;
            break;
        }
        let t = c.now_ms();
        push_new(&mut refused, t, &out.texts, &out.result);
    }
    rec.insert("armable_s".into(), armable_ms.map_or(Value::Null, secs));
    rec.insert(
        "arm_refusals".into(),
        json!(
            refused
                .iter()
                .map(|(t, s)| json!({"first_s": secs(*t), "text": s}))
                .collect::<Vec<_>>()
        ),
    );
    rec.insert(
        "mode_refusals".into(),
        json!(
            mode_refusals
                .iter()
                .map(|(t, s)| json!({"first_s": secs(*t), "text": s}))
                .collect::<Vec<_>>()
        ),
    );
    c.idle(3000)?;
    summarise(c.since(0), c, rec);
    Ok(())
}

/// Adds each refusal text (or the bare result when the vehicle said nothing) not seen before.
fn push_new(seen: &mut Vec<(u64, String)>, t: u64, texts: &[String], result: &Option<MavResult>) {
    let mut said = refusals(texts);
    if said.is_empty() {
        said.push(format!("(no text; {})", result_name(*result)));
    }
    for s in said {
        if !seen.iter().any(|(_, x)| *x == s) {
            seen.push((t, s));
        }
    }
}

/// The texts that explain a refusal, in order, without repeats, periodic PreArm reports or chatter.
pub fn refusals(texts: &[String]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for t in texts {
        if is_refusal_text(t) && !t.starts_with("PreArm:") && !out.contains(t) {
            out.push(t.clone());
        }
    }
    out
}

fn prearm_healthy(log: &[(u64, MavMessage)]) -> bool {
    log.iter()
        .rev()
        .find_map(|(_, m)| match m {
            MavMessage::SYS_STATUS(s) => Some(
                s.onboard_control_sensors_health
                    .contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK),
            ),
            _ => None,
        })
        .unwrap_or(false)
}

/// Facts read back from the whole boot log.
fn summarise(log: &[(u64, MavMessage)], c: &Conversation, rec: &mut Map<String, Value>) {
    let mut facts = BootFacts::new();
    for (t, m) in log {
        facts.add(*t, m);
    }
    facts.record(c, rec);
}

type Sensors = (MavSysStatusSensor, MavSysStatusSensor, MavSysStatusSensor);

/// What the boot log showed, gathered message by message.
struct BootFacts {
    ekf: Vec<(u64, Vec<String>)>,
    /// Per sensor bit: when it became (or stopped being) present, enabled, healthy.
    sys: BTreeMap<String, BTreeMap<&'static str, Vec<Value>>>,
    last_sys: Option<Sensors>,
    fix: Vec<(u64, String)>,
    fix_now: GpsFixType,
    pos_before_fix: Option<GLOBAL_POSITION_INT_DATA>,
    pos_before_fix_nonzero: bool,
    first_pos_ms: Option<u64>,
    home: Option<(u64, HOME_POSITION_DATA)>,
    prearm_ms: Option<u64>,
    gpi_seen: bool,
}

impl BootFacts {
    fn new() -> Self {
        BootFacts {
            ekf: Vec::new(),
            sys: BTreeMap::new(),
            last_sys: None,
            fix: Vec::new(),
            fix_now: GpsFixType::GPS_FIX_TYPE_NO_GPS,
            pos_before_fix: None,
            pos_before_fix_nonzero: false,
            first_pos_ms: None,
            home: None,
            prearm_ms: None,
            gpi_seen: false,
        }
    }

    fn add(&mut self, t: u64, m: &MavMessage) {
        match m {
            MavMessage::EKF_STATUS_REPORT(e) => {
                let names = ekf_names(e.flags);
                if self.ekf.last().map(|(_, n)| n) != Some(&names) {
                    self.ekf.push((t, names));
                }
            }
            // A vehicle whose modules are still starting reports nothing present; skip that.
            MavMessage::SYS_STATUS(s) if s.onboard_control_sensors_present.is_empty() => {}
            MavMessage::SYS_STATUS(s) => self.sys_status(t, s),
            MavMessage::GPS_RAW_INT(g) => {
                self.fix_now = g.fix_type;
                let n = format!("{:?}", g.fix_type);
                let n = n.strip_prefix("GPS_FIX_TYPE_").unwrap_or(&n).to_string();
                if self.fix.last().map(|(_, x)| x) != Some(&n) {
                    self.fix.push((t, n));
                }
            }
            MavMessage::GLOBAL_POSITION_INT(p) => self.position(t, p),
            MavMessage::HOME_POSITION(h) if self.home.is_none() => self.home = Some((t, h.clone())),
            _ => {}
        }
    }

    fn sys_status(&mut self, t: u64, s: &SYS_STATUS_DATA) {
        let bits = (
            s.onboard_control_sensors_present,
            s.onboard_control_sensors_enabled,
            s.onboard_control_sensors_health,
        );
        if self.last_sys != Some(bits) {
            self.sensor_changes(t, bits);
            self.last_sys = Some(bits);
        }
        if self.prearm_ms.is_none()
            && s.onboard_control_sensors_health
                .contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK)
        {
            self.prearm_ms = Some(t);
        }
    }

    /// Each sensor bit's fields that differ from the last SYS_STATUS.
    fn sensor_changes(&mut self, t: u64, bits: Sensors) {
        let last_sys = self.last_sys;
        let all = bits.0
            | bits.1
            | bits.2
            | last_sys.map_or(MavSysStatusSensor::empty(), |l| l.0 | l.1 | l.2);
        for (name, bit) in all.iter_names() {
            let n = name
                .strip_prefix("MAV_SYS_STATUS_SENSOR_")
                .or_else(|| name.strip_prefix("MAV_SYS_STATUS_"))
                .unwrap_or(name)
                .to_string();
            // Logging starts and stops with arming and log rotation: noise here.
            let n = if n == "LOGGING" {
                "info_LOGGING".to_string()
            } else {
                n
            };
            for (field, now, before) in [
                (
                    "present",
                    bits.0.contains(bit),
                    last_sys.map(|l| l.0.contains(bit)),
                ),
                (
                    "enabled",
                    bits.1.contains(bit),
                    last_sys.map(|l| l.1.contains(bit)),
                ),
                (
                    "healthy",
                    bits.2.contains(bit),
                    last_sys.map(|l| l.2.contains(bit)),
                ),
            ] {
                if before != Some(now) {
                    self.sys
                        .entry(n.clone())
                        .or_default()
                        .entry(field)
                        .or_default()
                        .push(json!({"t_s": secs(t), "v": now}));
                }
            }
        }
    }

    fn position(&mut self, t: u64, p: &GLOBAL_POSITION_INT_DATA) {
        let fixed = matches!(
            self.fix_now,
            GpsFixType::GPS_FIX_TYPE_3D_FIX
                | GpsFixType::GPS_FIX_TYPE_DGPS
                | GpsFixType::GPS_FIX_TYPE_RTK_FLOAT
                | GpsFixType::GPS_FIX_TYPE_RTK_FIXED
        );
        if !fixed {
            if self.pos_before_fix.is_none() {
                self.pos_before_fix = Some(p.clone());
            }
            if p.lat != 0 || p.lon != 0 {
                self.pos_before_fix_nonzero = true;
            }
        }
        if self.first_pos_ms.is_none() && (p.lat != 0 || p.lon != 0) {
            self.first_pos_ms = Some(t);
        }
        self.gpi_seen = true;
    }

    fn record(self, c: &Conversation, rec: &mut Map<String, Value>) {
        rec.insert(
            "ekf_flags".into(),
            json!(
                self.ekf
                    .iter()
                    .map(|(t, n)| json!({"t_s": secs(*t), "flags": n}))
                    .collect::<Vec<_>>()
            ),
        );
        rec.insert("sys_status".into(), sys_status_by_bit(&self.sys));
        rec.insert(
            "sys_status_last".into(),
            match self.last_sys {
                Some((p, e, h)) => json!({
                    "present": sensor_names(p),
                    "present_enabled_unhealthy": sensor_names(p & e & !h),
                    "present_not_enabled": sensor_names(p & !e),
                }),
                None => Value::Null,
            },
        );
        self.record_position(rec);
        let texts: Vec<Value> = c
            .texts
            .iter()
            .filter(|(_, t)| is_readiness_text(t))
            .map(|(t, s)| json!({"t_s": secs(*t), "text": s}))
            .collect();
        rec.insert("readiness_texts".into(), json!(texts));
        if c.profile == Profile::Px4Quad {
            // PX4 on the onboard port says nothing; keep the fact explicit.
            rec.insert("info_statustext_count".into(), json!(c.texts.len()));
        }
    }

    /// The GPS fix, the position before it, the first position, pre-arm and home.
    fn record_position(&self, rec: &mut Map<String, Value>) {
        let fix = &self.fix;
        let first_3d = fix
            .iter()
            .find(|(_, n)| matches!(n.as_str(), "3D_FIX" | "DGPS" | "RTK_FLOAT" | "RTK_FIXED"));
        rec.insert(
            "gps".into(),
            json!({
                "first_3d_fix_s": first_3d.map(|(t, _)| secs(*t)),
                "fix_type_at_end": fix.last().map(|(_, n)| n.clone()),
                "info_fix_types": fix.iter().map(|(t, n)| json!([secs(*t), n])).collect::<Vec<_>>(),
            }),
        );
        rec.insert(
            "position_before_fix".into(),
            match &self.pos_before_fix {
                Some(p) => json!({
                    "lat": p.lat, "lon": p.lon,
                    "alt_m": metres(f64::from(p.alt) / 1000.0),
                    "relative_alt_m": metres(f64::from(p.relative_alt) / 1000.0),
                    "info_any_nonzero_lat_lon": self.pos_before_fix_nonzero,
                }),
                None => json!(if self.gpi_seen {
                    "fix before first GLOBAL_POSITION_INT"
                } else {
                    "no GLOBAL_POSITION_INT"
                }),
            },
        );
        rec.insert(
            "first_position_s".into(),
            self.first_pos_ms.map_or(Value::Null, secs),
        );
        rec.insert(
            "prearm_ok_s".into(),
            self.prearm_ms.map_or(Value::Null, secs),
        );
        rec.insert(
            "home".into(),
            match &self.home {
                Some((t, h)) => json!({
                    "first_s": secs(*t),
                    "dist_from_cmac_m": metres(super::dist_from_home_m(h.latitude, h.longitude)),
                    "alt_m": metres(f64::from(h.altitude) / 1000.0),
                }),
                None => Value::Null,
            },
        );
    }
}

/// Per bit and field: the first value, when it first turned true, the value at the end of
/// boot; the full list of changes only as information (PX4's GPS health flickers).
fn sys_status_by_bit(sys: &BTreeMap<String, BTreeMap<&'static str, Vec<Value>>>) -> Value {
    let mut by_bit = Map::new();
    for (bit, fields) in sys {
        let mut f = Map::new();
        for (field, changes) in fields {
            let first = changes.first().and_then(|c| c["v"].as_bool());
            let turned_true = turned_true(changes);
            let last = changes.last().and_then(|c| c["v"].as_bool());
            f.insert(
                field.to_string(),
                json!({
                    "first": first,
                    "true_from_s": turned_true,
                    "last": last,
                    "info_changes": changes,
                }),
            );
        }
        by_bit.insert(bit.clone(), Value::Object(f));
    }
    Value::Object(by_bit)
}

/// The boot STATUSTEXTs a companion might wait for (the rest is sensor-driver chatter).
fn is_readiness_text(t: &str) -> bool {
    (t.starts_with("EKF3 IMU0") && (t.contains("origin set") || t.contains("is using GPS")))
        || t.contains("ArduPilot Ready")
        || t.starts_with("Ready to FLY")
}

/// When a bit that started false first turned true. A bit that started true has no such time:
/// PX4 SIH sometimes drops GPS health for a few seconds (its GPS drift checks trip, seen in
/// CI), and coming back from that is not part of the boot's timeline.
fn turned_true(changes: &[Value]) -> Option<Value> {
    if changes.first()?["v"] == true {
        return None;
    }
    changes
        .iter()
        .find(|c| c["v"] == true)
        .map(|c| c["t_s"].clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn home_at(times: &[u64]) -> Vec<(u64, MavMessage)> {
        times
            .iter()
            .map(|&t| (t, MavMessage::HOME_POSITION(HOME_POSITION_DATA::default())))
            .collect()
    }

    #[test]
    fn a_home_sent_because_it_moved_is_not_counted_in_the_1_hz_stream() {
        // What live ArduPlane did in one CI run: the 1 Hz stream and one extra when home moved.
        let log = home_at(&[1000, 2000, 2300, 3000, 4000]);
        assert_eq!(rates(&log, 1000, 5000, 3)["HOME_POSITION"], json!(1.0));
    }

    #[test]
    fn a_fast_stream_keeps_every_arrival_even_when_the_clock_bunches_them() {
        // 30 Hz timed by a 20 Hz clock: pairs share a timestamp.
        let times: Vec<u64> = (0..60)
            .map(|i| 1000 + (i / 3) * 100 + (i % 3).min(1) * 50)
            .collect();
        let log: Vec<(u64, MavMessage)> = times
            .iter()
            .map(|&t| (t, MavMessage::ATTITUDE(ATTITUDE_DATA::default())))
            .collect();
        let hz = rates(&log, 0, 10_000, 3)["ATTITUDE"].as_f64().unwrap();
        assert!((hz - 30.0).abs() < 2.0, "{hz}");
    }

    fn changes(c: &[(f64, bool)]) -> Vec<Value> {
        c.iter().map(|(t, v)| json!({"t_s": t, "v": v})).collect()
    }

    #[test]
    fn a_bit_that_started_healthy_and_flickered_has_no_turned_true_time() {
        // Live PX4 SIH in one CI run: GPS healthy from the first SYS_STATUS, lost, back at 13.81 s.
        let c = changes(&[(2.26, true), (9.0, false), (13.81, true)]);
        assert_eq!(turned_true(&c), None);
    }

    #[test]
    fn a_bit_that_started_false_turns_true_at_its_first_true_sample() {
        let c = changes(&[(2.26, false), (4.26, true), (8.0, false), (9.0, true)]);
        assert_eq!(turned_true(&c), Some(json!(4.26)));
        assert_eq!(turned_true(&changes(&[(2.0, false)])), None);
    }
}
