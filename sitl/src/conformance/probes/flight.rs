//! A short mission flown to the end: MISSION_CURRENT and MISSION_ITEM_REACHED as they come, the
//! modes the vehicle passes through, the return and landing profile (altitude against time, when
//! it touches down and when it disarms). Copter: DO items and a DO_JUMP between waypoints, final
//! RTL. Plane: a DO_LAND_START landing sequence (RTL_AUTOLAND set so it arms; armed and switched
//! to AUTO as a pilot would). PX4: MISSION_START right after the upload, final RTL.

use mavlink::dialects::ardupilotmega::*;
use serde_json::{Map, Value, json};

use super::super::conv::{Conversation, Item, ItemEncoding, Result};
use super::super::record::*;
use super::Modes;
use super::boot::refusals;
use super::items::{HOME_LAT, HOME_LON, item};
use crate::config::Profile;

const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;
/// 1e-7 degrees of latitude in metres.
const E7_LAT_M: f64 = 0.011_131_95;

fn e7_north(m: f64) -> i32 {
    (m / E7_LAT_M).round() as i32
}
fn e7_east(m: f64) -> i32 {
    let coslat = (f64::from(HOME_LAT) * 1e-7).to_radians().cos();
    (m / (E7_LAT_M * coslat)).round() as i32
}

/// A waypoint `n`/`e` metres from home at `alt` m above home.
fn wp(n: f64, e: f64, alt: f32) -> Item {
    item(
        MavCmd::MAV_CMD_NAV_WAYPOINT,
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        [0.; 4],
        HOME_LAT + e7_north(n),
        HOME_LON + e7_east(e),
        alt,
    )
}

fn do_item(cmd: MavCmd, p: [f32; 4]) -> Item {
    item(cmd, MavFrame::MAV_FRAME_MISSION, p, 0, 0, 0.0)
}

fn home_slot() -> Item {
    item(
        MavCmd::MAV_CMD_NAV_WAYPOINT,
        MavFrame::MAV_FRAME_GLOBAL_INT,
        [0.; 4],
        HOME_LAT,
        HOME_LON,
        584.0,
    )
}

/// The mission each profile flies, with a label per item.
pub fn mission(profile: Profile) -> Vec<(&'static str, Item)> {
    use MavCmd::*;
    let takeoff = |alt: f32, pitch: f32| {
        item(
            MAV_CMD_NAV_TAKEOFF,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            [pitch, 0., 0., f32::NAN],
            0,
            0,
            alt,
        )
    };
    match profile {
        Profile::ArduCopter => vec![
            ("home slot", home_slot()),
            ("takeoff 20 m", takeoff(20.0, 0.0)),
            ("waypoint A", wp(60.0, 0.0, 20.0)),
            (
                "change speed 5 m/s",
                do_item(MAV_CMD_DO_CHANGE_SPEED, [1.0, 5.0, -1.0, 0.]),
            ),
            (
                "set servo",
                do_item(MAV_CMD_DO_SET_SERVO, [9.0, 1500.0, 0., 0.]),
            ),
            ("waypoint B", wp(60.0, 50.0, 25.0)),
            ("waypoint C", wp(0.0, 50.0, 20.0)),
            (
                "jump to B once",
                do_item(MAV_CMD_DO_JUMP, [5.0, 1.0, 0., 0.]),
            ),
            (
                "return to launch",
                do_item(MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.; 4]),
            ),
        ],
        Profile::ArduPlane => vec![
            ("home slot", home_slot()),
            ("takeoff 40 m", takeoff(40.0, 12.0)),
            ("waypoint A", wp(500.0, 0.0, 60.0)),
            (
                "change speed 20 m/s",
                do_item(MAV_CMD_DO_CHANGE_SPEED, [0.0, 20.0, -1.0, 0.]),
            ),
            ("waypoint B", wp(500.0, 400.0, 60.0)),
            ("land start", do_item(MAV_CMD_DO_LAND_START, [0.; 4])),
            ("approach", wp(-700.0, 0.0, 40.0)),
            ("final", wp(-300.0, 0.0, 20.0)),
            (
                "land",
                item(
                    MAV_CMD_NAV_LAND,
                    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    [0.; 4],
                    HOME_LAT + e7_north(100.0),
                    HOME_LON,
                    0.0,
                ),
            ),
        ],
        Profile::Px4Quad => vec![
            (
                "takeoff 15 m",
                item(
                    MAV_CMD_NAV_TAKEOFF,
                    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    [0., 0., 0., f32::NAN],
                    HOME_LAT,
                    HOME_LON,
                    15.0,
                ),
            ),
            ("waypoint A", wp(50.0, 0.0, 20.0)),
            (
                "change speed 5 m/s",
                do_item(MAV_CMD_DO_CHANGE_SPEED, [1.0, 5.0, -1.0, 0.]),
            ),
            ("waypoint B", wp(50.0, 50.0, 20.0)),
            (
                "return to launch",
                do_item(MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.; 4]),
            ),
        ],
    }
}

const FLIGHT_DEADLINE_MS: u64 = 600_000;

pub fn run(c: &mut Conversation, modes: &Modes, rec: &mut Map<String, Value>) -> Result<()> {
    c.clear_log();
    for kind in [
        MavMissionType::MAV_MISSION_TYPE_FENCE,
        MavMissionType::MAV_MISSION_TYPE_RALLY,
        MISSION,
    ] {
        c.clear_all(kind)?;
    }
    let list = mission(c.profile);
    let items: Vec<Item> = list
        .iter()
        .enumerate()
        .map(|(i, (_, it))| Item {
            seq: i as u16,
            ..*it
        })
        .collect();
    rec.insert(
        "mission".into(),
        json!(
            list.iter()
                .enumerate()
                .map(|(i, (w, _))| format!("{i}: {w}"))
                .collect::<Vec<_>>()
        ),
    );

    // With no mission on board: what MISSION_CURRENT settles on.
    c.idle(3000)?;
    let no_mission_seq = c.since(0).iter().rev().find_map(|(_, m)| match m {
        MavMessage::MISSION_CURRENT(mc) => Some(mc.seq),
        _ => None,
    });
    rec.insert(
        "mission_current_seq_without_mission".into(),
        json!(no_mission_seq),
    );

    // Arm first (PX4 and copter in their take-off modes), then upload and start.
    if let Some(m) = modes.arm_mode {
        c.set_mode(m)?;
    }
    if c.profile != Profile::ArduPlane {
        let arm = c.arm(true)?;
        rec.insert(
            "arm".into(),
            json!({"result": result_name(arm.result), "texts": refusals(&arm.texts)}),
        );
    }
    let up = c.upload(MISSION, &items, ItemEncoding::Int)?;
    let uploaded_at = c.now_ms();
    rec.insert("upload_ack".into(), mission_result_name(up.ack));

    let mut attempts = Vec::new();
    let mut start_mark = c.mark();
    match c.profile {
        Profile::ArduCopter | Profile::Px4Quad => {
            // MISSION_START until accepted (PX4 refuses while it checks the new mission).
            for _ in 0..25 {
                start_mark = c.mark();
                let out = c.command(MavCmd::MAV_CMD_MISSION_START, [0.; 7])?;
                attempts.push(json!({"after_upload_s": secs_between(uploaded_at, c.now_ms()), "result": result_name(out.result), "texts": refusals(&out.texts)}));
                if out.result == Some(MavResult::MAV_RESULT_ACCEPTED) {
                    break;
                }
                c.idle(200)?;
            }
        }
        Profile::ArduPlane => {
            // With DO_LAND_START in the mission and RTL_AUTOLAND at its default 0, then set to 2.
            let arm = c.arm(true)?;
            rec.insert(
                "arm_autoland_default".into(),
                json!({"result": result_name(arm.result), "texts": refusals(&arm.texts)}),
            );
            if arm.result == Some(MavResult::MAV_RESULT_ACCEPTED) {
                c.arm(false)?;
            }
            let set = c.set_param("RTL_AUTOLAND", 2.0)?;
            rec.insert("rtl_autoland_set".into(), json!(set.map(f64::from)));
            let arm = c.arm(true)?;
            rec.insert(
                "arm".into(),
                json!({"result": result_name(arm.result), "texts": refusals(&arm.texts)}),
            );
            start_mark = c.mark();
            let out = c.set_mode(modes.auto)?;
            attempts.push(json!({"after_upload_s": secs_between(uploaded_at, c.now_ms()), "result": result_name(out.result), "texts": refusals(&out.texts)}));
        }
    }
    let first_accept = attempts
        .iter()
        .find(|a| a["result"] == "ACCEPTED")
        .and_then(|a| a["after_upload_s"].as_f64());
    rec.insert("start_accepted_after_upload_s".into(), json!(first_accept));
    rec.insert("info_start_attempts".into(), Value::Array(attempts));

    // Fly until disarmed (and a little longer), or the deadline.
    let started = c.now_ms();
    let deadline = started + FLIGHT_DEADLINE_MS;
    let mut disarmed_at = None;
    let mut was_armed = false;
    while let Some((t, m)) = c.next(deadline)? {
        if let MavMessage::HEARTBEAT(h) = &m {
            let armed = h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            if armed {
                was_armed = true;
            }
            if was_armed && !armed && disarmed_at.is_none() {
                disarmed_at = Some(t);
            }
        }
        if disarmed_at.is_some_and(|d| t > d + 5000) {
            break;
        }
    }
    // From the ACK that started the mission on (a MISSION_CURRENT already on its way is older).
    let log: Vec<(u64, MavMessage)> = c
        .since(start_mark)
        .iter()
        .skip_while(|(_, m)| !matches!(m, MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED))
        .cloned()
        .collect();
    summarise(&log, started, disarmed_at, modes, c, rec);
    Ok(())
}

fn summarise(
    log: &[(u64, MavMessage)],
    started: u64,
    disarmed_at: Option<u64>,
    modes: &Modes,
    c: &Conversation,
    rec: &mut Map<String, Value>,
) {
    let mut current = Vec::new();
    let mut states = Vec::new();
    let mut reached = Vec::new();
    let mut mode_seq = Vec::new();
    let mut landed = Vec::new();
    let mut alt: Vec<(u64, f64, f64)> = Vec::new();
    for (t, m) in log {
        match m {
            MavMessage::MISSION_CURRENT(mc) => {
                current.push(mc.seq);
                let s = format!("{:?}", mc.mission_state);
                states.push(s.strip_prefix("MISSION_STATE_").unwrap_or(&s).to_string());
            }
            MavMessage::MISSION_ITEM_REACHED(r) => reached.push((*t, r.seq)),
            MavMessage::HEARTBEAT(h) => mode_seq.push(modes.name(h.custom_mode)),
            MavMessage::EXTENDED_SYS_STATE(e) => {
                let s = format!("{:?}", e.landed_state);
                landed.push(
                    s.strip_prefix("MAV_LANDED_STATE_")
                        .unwrap_or(&s)
                        .to_string(),
                );
            }
            MavMessage::GLOBAL_POSITION_INT(p) => {
                let n = f64::from(p.lat - HOME_LAT) * E7_LAT_M;
                let e = f64::from(p.lon - HOME_LON)
                    * E7_LAT_M
                    * (f64::from(HOME_LAT) * 1e-7).to_radians().cos();
                alt.push((
                    *t,
                    f64::from(p.relative_alt) / 1000.0,
                    (n * n + e * e).sqrt(),
                ));
            }
            _ => {}
        }
    }
    rec.insert("mission_current".into(), json!(dedup_consecutive(&current)));
    rec.insert("mission_state".into(), json!(dedup_consecutive(&states)));
    let reached_seqs: Vec<u16> = reached.iter().map(|(_, s)| *s).collect();
    let dedup = dedup_consecutive(&reached_seqs);
    rec.insert("reached".into(), json!(dedup));
    rec.insert(
        "reached_repeated".into(),
        json!(dedup.len() != reached_seqs.len()),
    );
    rec.insert("modes".into(), json!(dedup_consecutive(&mode_seq)));
    // TAKEOFF can last less than one EXTENDED_SYS_STATE period; compare the rest.
    let landed_main: Vec<String> = landed.iter().filter(|s| *s != "TAKEOFF").cloned().collect();
    rec.insert(
        "landed_state".into(),
        json!(dedup_consecutive(&landed_main)),
    );
    rec.insert(
        "info_landed_state".into(),
        json!(dedup_consecutive(&landed)),
    );
    rec.insert("disarmed".into(), json!(disarmed_at.is_some()));
    let flight_texts: Vec<&String> = c
        .texts
        .iter()
        .filter(|(t, _)| *t >= started)
        .map(|(_, s)| s)
        .collect();
    rec.insert(
        "texts".into(),
        json!(
            flight_texts
                .iter()
                .filter(|s| is_flight_text(s))
                .map(|s| super::normalise_text(s))
                .collect::<Vec<_>>()
        ),
    );
    rec.insert("info_texts".into(), json!(flight_texts));
    rec.insert(
        "profile".into(),
        landing_profile(&alt, log, started, disarmed_at, modes),
    );
}

/// Texts about mission progress, mode changes, landing and disarming (not sensor chatter or
/// the plane's take-off and flare diagnostics).
fn is_flight_text(s: &str) -> bool {
    const PREFIXES: [&str; 14] = [
        "Mission",
        "Reached",
        "Passed",
        "Disarm",
        "Auto disarmed",
        "Throttle disarmed",
        "Returning",
        "RTL",
        "Landing detected",
        "Takeoff detected",
        "Executing",
        "Land",
        "Set airspeed",
        "Climb",
    ];
    PREFIXES.iter().any(|p| s.starts_with(p))
}

/// The climb, return, descent and touchdown as a few numbers, and the samples they come from.
fn landing_profile(
    alt: &[(u64, f64, f64)],
    log: &[(u64, MavMessage)],
    started: u64,
    disarmed_at: Option<u64>,
    modes: &Modes,
) -> Value {
    let Some(&(_, _, _)) = alt.first() else {
        return json!("no GLOBAL_POSITION_INT in flight");
    };
    let max_alt = alt.iter().map(|a| a.1).fold(f64::MIN, f64::max);
    // The return: the RTL mode, or the mission's final RTL item in AUTO (copter), or DO_LAND_START.
    let rtl_start = log.iter().find_map(|(t, m)| match m {
        MavMessage::HEARTBEAT(h) if *t >= started && modes.is_return(h.custom_mode) => Some(*t),
        _ => None,
    });
    let touchdown = alt
        .iter()
        .rev()
        .find(|a| a.1 > 1.0)
        .and_then(|last_high| alt.iter().find(|a| a.0 > last_high.0 && a.1 <= 1.0))
        .map(|a| a.0);
    // When the autopilot's own land detector says ON_GROUND after having been in the air.
    let mut airborne = false;
    let landed_at = log.iter().find_map(|(t, m)| match m {
        MavMessage::EXTENDED_SYS_STATE(e) => {
            if e.landed_state == MavLandedState::MAV_LANDED_STATE_IN_AIR {
                airborne = true;
            }
            (airborne && e.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND).then_some(*t)
        }
        _ => None,
    });
    let rate_between = |hi: f64, lo: f64| -> Value {
        let from = alt.iter().rev().find(|a| a.1 >= hi);
        let to = from.and_then(|f| alt.iter().find(|a| a.0 > f.0 && a.1 <= lo));
        match (from, to) {
            (Some(f), Some(t)) if t.0 > f.0 => {
                json!(((f.1 - t.1) / ((t.0 - f.0) as f64 / 1000.0) * 10.0).round() / 10.0)
            }
            _ => Value::Null,
        }
    };
    let samples: Vec<Value> = alt
        .iter()
        .step_by(8)
        .map(|(t, a, d)| json!([secs_between(started, *t), metres(*a), metres(*d)]))
        .collect();
    json!({
        "max_alt_m": metres(max_alt),
        "return_mode_after_start_s": rtl_start.map(|t| secs_between(started, t)),
        "return_alt_m": rtl_start.and_then(|r| alt.iter().find(|a| a.0 >= r)).map(|a| metres(a.1)),
        "return_max_alt_m": rtl_start.map(|r| metres(alt.iter().filter(|a| a.0 >= r).map(|a| a.1).fold(f64::MIN, f64::max))),
        "descent_rate_above_12_m_s": rate_between(18.0, 12.0),
        "descent_rate_below_8_m_s": rate_between(8.0, 2.0),
        "touchdown_after_start_s": touchdown.map(|t| secs_between(started, t)),
        "touchdown_from_home_m": touchdown.and_then(|t| alt.iter().find(|a| a.0 >= t)).map(|a| metres(a.2)),
        "disarm_after_landed_s": match (landed_at, disarmed_at) {
            (Some(t), Some(d)) => secs_between(t, d),
            _ => Value::Null,
        },
        "info_disarm_after_touchdown_s": match (touchdown, disarmed_at) {
            (Some(t), Some(d)) => secs_between(t, d),
            _ => Value::Null,
        },
        "info_samples_t_alt_dist": samples,
    })
}
