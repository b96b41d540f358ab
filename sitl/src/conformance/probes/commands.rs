//! Commands on the ground, disarmed and ready: every mode the daemon uses (DO_SET_MODE) and one
//! that does not exist, the SET_MODE message, an unsupported command, REQUEST_MESSAGE of a
//! message that does not exist and of two that do, take-off while disarmed, arming in AUTO with
//! no mission.

use mavlink::dialects::ardupilotmega::*;
use serde_json::{Map, Value, json};

use super::super::conv::{Conversation, Result};
use super::super::record::*;
use super::Modes;
use super::boot::refusals;

pub fn run(c: &mut Conversation, modes: &Modes, rec: &mut Map<String, Value>) -> Result<()> {
    c.clear_log();
    let mut set = Map::new();
    for (mode_name, custom) in modes.all.iter().copied() {
        let out = c.set_mode(custom)?;
        let after = c.fresh_mode()?;
        set.insert(
            mode_name.to_string(),
            json!({
                "result": result_name(out.result),
                "texts": refusals(&out.texts),
                "mode_after": after.map_or(Value::Null, |(m, _)| json!(modes.name(m))),
            }),
        );
        c.set_mode(modes.ground)?;
    }
    rec.insert("do_set_mode".into(), Value::Object(set));

    // The SET_MODE message (no command id of its own in most dialects).
    let start = c.now_ms();
    c.send(MavMessage::SET_MODE(SET_MODE_DATA {
        custom_mode: modes.loiter,
        target_system: c.sysid,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    }))?;
    let mut acks = Vec::new();
    let until = start + 2000;
    while let Some((_, m)) = c.next(until)? {
        if let MavMessage::COMMAND_ACK(a) = m {
            acks.push(json!({"command": a.command as u32, "result": result_name(Some(a.result))}));
        }
    }
    let after = c.fresh_mode()?;
    rec.insert(
        "set_mode_message".into(),
        json!({
            "acks": acks,
            "mode_after": after.map_or(Value::Null, |(m, _)| json!(modes.name(m))),
        }),
    );
    c.set_mode(modes.ground)?;

    let out = c.command(
        MavCmd::MAV_CMD_PANORAMA_CREATE,
        [0., 0., 0., 0., 0., 0., 0.],
    )?;
    rec.insert(
        "unsupported_command".into(),
        json!({"command": "PANORAMA_CREATE", "result": result_name(out.result), "texts": out.texts}),
    );

    let mut req = Map::new();
    for (label, id) in [
        ("unknown_id_65000", 65000.0),
        ("AUTOPILOT_VERSION", 148.0),
        ("HOME_POSITION", 242.0),
        ("EKF_STATUS_REPORT", 193.0),
    ] {
        let out = c.command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [id, 0., 0., 0., 0., 0., 0.],
        )?;
        let arrived = out.also.iter().any(|m| {
            use mavlink::Message;
            f32::from(m.message_id() as u16) == id
        });
        req.insert(
            label.to_string(),
            json!({"result": result_name(out.result), "message_sent": arrived}),
        );
    }
    rec.insert("request_message".into(), Value::Object(req));

    if let Some(m) = modes.takeoff_mode {
        c.set_mode(m)?;
    }
    let out = c.command(
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0., 0., 0., f32::NAN, f32::NAN, f32::NAN, modes.takeoff_alt],
    )?;
    rec.insert(
        "takeoff_disarmed".into(),
        json!({"result": result_name(out.result), "texts": refusals(&out.texts)}),
    );
    c.set_mode(modes.ground)?;

    // AUTO with no mission on board, then an arm request there.
    c.clear_all(MavMissionType::MAV_MISSION_TYPE_MISSION)?;
    let to_auto = c.set_mode(modes.auto)?;
    let in_auto = c.fresh_mode()?.map(|(m, _)| m) == Some(modes.auto);
    let arm = c.arm(true)?;
    if arm.result == Some(MavResult::MAV_RESULT_ACCEPTED) {
        c.arm(false)?;
    }
    rec.insert(
        "arm_in_auto_without_mission".into(),
        json!({
            "mode_result": result_name(to_auto.result),
            "mode_texts": refusals(&to_auto.texts),
            "in_auto": in_auto,
            "arm_result": result_name(arm.result),
            "arm_texts": refusals(&arm.texts),
        }),
    );
    c.set_mode(modes.ground)?;
    c.idle(1000)?;
    Ok(())
}
