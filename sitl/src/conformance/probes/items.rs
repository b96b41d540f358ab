//! What the vehicle stores of each mission item: one upload of every item kind the daemon (or a
//! QGC plan) may send, downloaded back field by field; the same over the float MISSION_ITEM /
//! MISSION_REQUEST pair; a command the autopilot does not know and a frame it cannot use.

use mavlink::dialects::ardupilotmega::*;
use serde_json::{Map, Value, json};

use super::super::conv::{Conversation, Item, ItemEncoding, Result};
use super::super::record::*;

pub const HOME_LAT: i32 = -353_632_610;
pub const HOME_LON: i32 = 1_491_652_300;
const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

#[allow(clippy::too_many_arguments)]
pub fn item(cmd: MavCmd, frame: MavFrame, p: [f32; 4], x: i32, y: i32, z: f32) -> Item {
    Item {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        x,
        y,
        z,
        seq: 0,
        command: cmd,
        target_system: 1,
        target_component: 1,
        frame,
        current: 0,
        autocontinue: 1,
        mission_type: MISSION,
    }
}

/// Every item kind, with distinctive values in every field so the download shows what was kept.
pub fn every_kind() -> Vec<(&'static str, Item)> {
    use MavCmd::*;
    use MavFrame::*;
    let (la, lo) = (HOME_LAT, HOME_LON);
    let nan = f32::NAN;
    vec![
        (
            "home slot",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_INT,
                [0.; 4],
                la,
                lo,
                584.0,
            ),
        ),
        (
            "takeoff",
            item(
                MAV_CMD_NAV_TAKEOFF,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [15.0, 0., 0., nan],
                la,
                lo,
                20.0,
            ),
        ),
        (
            "waypoint, all four params, relative int",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [2.5, 3.0, 1.0, 45.0],
                la + 5000,
                lo + 5000,
                30.25,
            ),
        ),
        (
            "waypoint, absolute int",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_INT,
                [0., 0., 0., nan],
                la + 6000,
                lo + 5000,
                600.123,
            ),
        ),
        (
            "waypoint, absolute",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL,
                [1.0, 0., 0., 0.],
                la + 6000,
                lo + 6000,
                610.5,
            ),
        ),
        (
            "waypoint, relative",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [0., 5.0, 0., 0.],
                la + 7000,
                lo + 6000,
                25.0,
            ),
        ),
        (
            "waypoint, terrain int",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                [0., 0., 0., 0.],
                la + 7000,
                lo + 7000,
                40.0,
            ),
        ),
        (
            "waypoint, terrain",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_TERRAIN_ALT,
                [0., 0., 0., 0.],
                la + 8000,
                lo + 7000,
                45.0,
            ),
        ),
        (
            "waypoint, NaN yaw",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0., 0., 0., nan],
                la + 8000,
                lo + 8000,
                30.0,
            ),
        ),
        (
            "waypoint, millimetre altitude",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0.; 4],
                la + 8001,
                lo + 8001,
                30.1234,
            ),
        ),
        (
            "loiter unlimited",
            item(
                MAV_CMD_NAV_LOITER_UNLIM,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0., 0., 60.0, 90.0],
                la + 9000,
                lo + 8000,
                35.0,
            ),
        ),
        (
            "loiter turns",
            item(
                MAV_CMD_NAV_LOITER_TURNS,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [2.0, 1.0, 70.0, 1.0],
                la + 9000,
                lo + 9000,
                35.0,
            ),
        ),
        (
            "loiter time",
            item(
                MAV_CMD_NAV_LOITER_TIME,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [10.0, 1.0, 80.0, 1.0],
                la + 10000,
                lo + 9000,
                35.0,
            ),
        ),
        (
            "loiter to altitude",
            item(
                MAV_CMD_NAV_LOITER_TO_ALT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [1.0, 50.0, 0., 1.0],
                la + 10000,
                lo + 10000,
                45.0,
            ),
        ),
        (
            "return to launch",
            item(
                MAV_CMD_NAV_RETURN_TO_LAUNCH,
                MAV_FRAME_MISSION,
                [0.; 4],
                0,
                0,
                0.0,
            ),
        ),
        (
            "land",
            item(
                MAV_CMD_NAV_LAND,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0., 0., 0., nan],
                la + 1000,
                lo,
                0.0,
            ),
        ),
        (
            "spline waypoint",
            item(
                MAV_CMD_NAV_SPLINE_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [3.0, 0., 0., 0.],
                la + 11000,
                lo + 10000,
                30.0,
            ),
        ),
        (
            "vtol takeoff",
            item(
                MAV_CMD_NAV_VTOL_TAKEOFF,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0., 0., 0., 0.],
                la,
                lo,
                30.0,
            ),
        ),
        (
            "vtol land",
            item(
                MAV_CMD_NAV_VTOL_LAND,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0., 0., 0., 0.],
                la + 1000,
                lo,
                0.0,
            ),
        ),
        (
            "delay",
            item(
                MAV_CMD_NAV_DELAY,
                MAV_FRAME_MISSION,
                [5.0, -1.0, -1.0, -1.0],
                0,
                0,
                0.0,
            ),
        ),
        (
            "jump",
            item(
                MAV_CMD_DO_JUMP,
                MAV_FRAME_MISSION,
                [2.0, 3.0, 0., 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "change speed, airspeed",
            item(
                MAV_CMD_DO_CHANGE_SPEED,
                MAV_FRAME_MISSION,
                [0.0, 15.0, -1.0, 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "change speed, ground speed",
            item(
                MAV_CMD_DO_CHANGE_SPEED,
                MAV_FRAME_MISSION,
                [1.0, 6.5, 50.0, 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "change speed, climb",
            item(
                MAV_CMD_DO_CHANGE_SPEED,
                MAV_FRAME_MISSION,
                [2.0, 2.0, -1.0, 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "change speed, descent",
            item(
                MAV_CMD_DO_CHANGE_SPEED,
                MAV_FRAME_MISSION,
                [3.0, 1.5, -1.0, 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "land start",
            item(
                MAV_CMD_DO_LAND_START,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0.; 4],
                la + 2000,
                lo,
                0.0,
            ),
        ),
        (
            "set roi (location)",
            item(
                MAV_CMD_DO_SET_ROI,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [3.0, 0., 0., 0.],
                la + 3000,
                lo + 3000,
                5.0,
            ),
        ),
        (
            "set roi location",
            item(
                MAV_CMD_DO_SET_ROI_LOCATION,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0.; 4],
                la + 3000,
                lo + 4000,
                6.0,
            ),
        ),
        (
            "set roi none",
            item(
                MAV_CMD_DO_SET_ROI_NONE,
                MAV_FRAME_MISSION,
                [0.; 4],
                0,
                0,
                0.0,
            ),
        ),
        (
            "mount control",
            item(
                MAV_CMD_DO_MOUNT_CONTROL,
                MAV_FRAME_MISSION,
                [-45.0, 0.0, 90.0, 0.],
                0,
                0,
                2.0,
            ),
        ),
        (
            "gimbal manager pitch/yaw",
            item(
                MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                MAV_FRAME_MISSION,
                [-30.0, 10.0, nan, nan],
                0,
                0,
                0.0,
            ),
        ),
        (
            "camera trigger distance",
            item(
                MAV_CMD_DO_SET_CAM_TRIGG_DIST,
                MAV_FRAME_MISSION,
                [20.0, 0., 1.0, 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "digicam control",
            item(
                MAV_CMD_DO_DIGICAM_CONTROL,
                MAV_FRAME_MISSION,
                [0., 0., 0., 0.],
                1,
                0,
                0.0,
            ),
        ),
        (
            "image start capture",
            item(
                MAV_CMD_IMAGE_START_CAPTURE,
                MAV_FRAME_MISSION,
                [0., 2.0, 5.0, 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "set servo",
            item(
                MAV_CMD_DO_SET_SERVO,
                MAV_FRAME_MISSION,
                [9.0, 1500.0, 0., 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "set relay",
            item(
                MAV_CMD_DO_SET_RELAY,
                MAV_FRAME_MISSION,
                [0.0, 1.0, 0., 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "condition delay",
            item(
                MAV_CMD_CONDITION_DELAY,
                MAV_FRAME_MISSION,
                [5.0, 0., 0., 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "condition yaw",
            item(
                MAV_CMD_CONDITION_YAW,
                MAV_FRAME_MISSION,
                [90.0, 20.0, 1.0, 1.0],
                0,
                0,
                0.0,
            ),
        ),
        (
            "condition distance",
            item(
                MAV_CMD_CONDITION_DISTANCE,
                MAV_FRAME_MISSION,
                [50.0, 0., 0., 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "set home",
            item(
                MAV_CMD_DO_SET_HOME,
                MAV_FRAME_GLOBAL_INT,
                [0.; 4],
                la + 100,
                lo + 100,
                590.0,
            ),
        ),
        (
            "waypoint, autocontinue 0",
            Item {
                autocontinue: 0,
                ..item(
                    MAV_CMD_NAV_WAYPOINT,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    [0.; 4],
                    la + 500,
                    lo + 500,
                    20.0,
                )
            },
        ),
    ]
}

/// DO and CONDITION items in the frames ground stations give them: Mission
/// Planner files (ArduPilot's own autotest missions among them) use 0 and 3,
/// QGC 2, mxd's encoder the `_INT` twins before it learnt better; one with
/// x/y/z set, to see what a DO item keeps of them.
pub fn do_item_frames() -> Vec<(&'static str, Item)> {
    use MavCmd::*;
    use MavFrame::*;
    let (la, lo) = (HOME_LAT, HOME_LON);
    let speed = |frame| {
        item(
            MAV_CMD_DO_CHANGE_SPEED,
            frame,
            [1.0, 15.0, 0.0, 0.],
            0,
            0,
            0.0,
        )
    };
    vec![
        (
            "home slot",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_INT,
                [0.; 4],
                la,
                lo,
                584.0,
            ),
        ),
        (
            "takeoff",
            item(
                MAV_CMD_NAV_TAKEOFF,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0.; 4],
                la,
                lo,
                20.0,
            ),
        ),
        ("change speed, frame global", speed(MAV_FRAME_GLOBAL)),
        (
            "change speed, frame relative",
            speed(MAV_FRAME_GLOBAL_RELATIVE_ALT),
        ),
        (
            "change speed, frame relative int",
            speed(MAV_FRAME_GLOBAL_RELATIVE_ALT_INT),
        ),
        ("change speed, frame mission", speed(MAV_FRAME_MISSION)),
        (
            "jump, frame relative",
            item(
                MAV_CMD_DO_JUMP,
                MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [1.0, 2.0, 0., 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "condition delay, frame global",
            item(
                MAV_CMD_CONDITION_DELAY,
                MAV_FRAME_GLOBAL,
                [4.0, 0., 0., 0.],
                0,
                0,
                0.0,
            ),
        ),
        (
            "set servo, frame relative, x/y/z set",
            item(
                MAV_CMD_DO_SET_SERVO,
                MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [9.0, 1500.0, 0., 0.],
                la + 4000,
                lo + 4000,
                12.0,
            ),
        ),
        (
            "waypoint",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [0.; 4],
                la + 5000,
                lo,
                20.0,
            ),
        ),
    ]
}

/// Vehicle time between an upload's ACK and the download that checks it.
const SETTLE_MS: u64 = 300;

/// The home slot comes back as whatever the vehicle holds there (ArduPilot: its real home, which
/// moves by centimetres between runs), so it is compared by distance from what was sent.
fn home_slot_json(sent: &Item, got: &Item) -> Value {
    let mut v = item_json(got);
    let n = f64::from(got.x - sent.x) * 0.011_131_95;
    let e =
        f64::from(got.y - sent.y) * 0.011_131_95 * (f64::from(sent.x) * 1e-7).to_radians().cos();
    v["x"] = json!("see dist_from_sent_m");
    v["y"] = json!("see dist_from_sent_m");
    v["z"] = json!("see z_m");
    v["dist_from_sent_m"] = metres((n * n + e * e).sqrt());
    v["z_m"] = metres(f64::from(got.z));
    v
}

fn items_of(list: &[(&'static str, Item)]) -> Vec<Item> {
    list.iter()
        .enumerate()
        .map(|(i, (_, it))| Item {
            seq: i as u16,
            ..*it
        })
        .collect()
}

/// Uploads `list`, downloads it back and records both side by side. An item the vehicle refuses
/// is recorded with its code and left out of the next attempt, until an upload is accepted.
fn round_trip(
    c: &mut Conversation,
    list: &[(&'static str, Item)],
    encoding: ItemEncoding,
) -> Result<Value> {
    let mut list = list.to_vec();
    let mut refused = Vec::new();
    let mut up;
    loop {
        let items = items_of(&list);
        up = c.upload(MISSION, &items, encoding)?;
        if up.ack == Some(MavMissionResult::MAV_MISSION_ACCEPTED) || refused.len() >= 12 {
            break;
        }
        let Some(&seq) = up.requested.last() else {
            break;
        };
        let Some((what, sent)) = list.get(usize::from(seq)).cloned() else {
            break;
        };
        refused.push(
            json!({"what": what, "sent": item_json(&sent), "ack": mission_result_name(up.ack)}),
        );
        list.remove(usize::from(seq));
    }
    let list = &list[..];
    c.idle(SETTLE_MS)?;
    let down = c.download(MISSION)?;
    let mut out = Map::new();
    out.insert("refused".into(), json!(refused));
    out.insert("upload_ack".into(), mission_result_name(up.ack));
    out.insert("request_kinds".into(), json!(up.request_kinds));
    out.insert(
        "requests_in_order".into(),
        json!(up.requested.windows(2).all(|w| w[1] == w[0] + 1)),
    );
    match down {
        Ok(got) => {
            out.insert("count".into(), json!(got.len()));
            let rows: Vec<Value> = list
                .iter()
                .enumerate()
                .map(|(i, (label, sent))| {
                    json!({
                        "what": label,
                        "sent": item_json(sent),
                        "got": got.get(i).map_or(Value::Null, |g| if *label == "home slot" { home_slot_json(sent, g) } else { item_json(g) }),
                    })
                })
                .collect();
            out.insert("items".into(), json!(rows));
        }
        Err(e) => {
            out.insert("download_error".into(), json!(e));
        }
    }
    Ok(Value::Object(out))
}

pub fn run(c: &mut Conversation, rec: &mut Map<String, Value>) -> Result<()> {
    c.clear_log();
    let all = every_kind();
    rec.insert("every_kind".into(), round_trip(c, &all, ItemEncoding::Int)?);

    // The float pair: MISSION_REQUEST answered with MISSION_ITEM for a few stored items.
    let mut float_rows = Vec::new();
    for seq in [0u16, 2, 3, 14] {
        let got = c.request_item(MISSION, seq, false)?;
        float_rows.push(match got {
            Some(MavMessage::MISSION_ITEM(i)) => {
                let mut got = float_item_json(&i);
                if seq == 0 {
                    // ArduPilot's home slot: its real home, which moves by centimetres.
                    got["z"] = json!("see z_m");
                    got["z_m"] = metres(f64::from(i.z));
                }
                json!({"seq": seq, "reply": "MISSION_ITEM", "got": got})
            }
            Some(MavMessage::MISSION_ITEM_INT(i)) => {
                json!({"seq": seq, "reply": "MISSION_ITEM_INT", "got": item_json(&i)})
            }
            Some(other) => json!({"seq": seq, "reply": super::super::conv::name(&other)}),
            None => json!({"seq": seq, "reply": null}),
        });
    }
    c.send_ack(MISSION)?;
    rec.insert("float_download".into(), json!(float_rows));

    // Float upload: what a ground station sending MISSION_ITEM gets stored (lat/lon in float32).
    use MavCmd::*;
    use MavFrame::*;
    let float_list = vec![
        (
            "home slot",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL,
                [0.; 4],
                HOME_LAT,
                HOME_LON,
                584.0,
            ),
        ),
        (
            "takeoff",
            item(
                MAV_CMD_NAV_TAKEOFF,
                MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [0.; 4],
                HOME_LAT,
                HOME_LON,
                15.0,
            ),
        ),
        (
            "waypoint, 7 decimals",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [0.; 4],
                HOME_LAT + 12345,
                HOME_LON + 6789,
                20.567,
            ),
        ),
        (
            "waypoint, absolute",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL,
                [0.; 4],
                HOME_LAT + 1,
                HOME_LON + 1,
                600.001,
            ),
        ),
        (
            "return to launch",
            item(
                MAV_CMD_NAV_RETURN_TO_LAUNCH,
                MAV_FRAME_MISSION,
                [0.; 4],
                0,
                0,
                0.0,
            ),
        ),
    ];
    rec.insert(
        "float_upload".into(),
        round_trip(c, &float_list, ItemEncoding::Float)?,
    );

    // A command the autopilot does not know, and a frame a waypoint cannot use.
    for (label, bad) in [
        (
            "unsupported_command",
            item(
                MAV_CMD_NAV_FOLLOW,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0.; 4],
                HOME_LAT + 100,
                HOME_LON,
                10.0,
            ),
        ),
        (
            "bad_frame",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_LOCAL_NED,
                [0.; 4],
                100,
                100,
                -10.0,
            ),
        ),
        (
            "bad_frame_mission",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_MISSION,
                [0.; 4],
                HOME_LAT + 100,
                HOME_LON,
                10.0,
            ),
        ),
        (
            "nan_param1",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [f32::NAN, 0., 0., 0.],
                HOME_LAT + 100,
                HOME_LON,
                10.0,
            ),
        ),
        (
            "nan_param2",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0., f32::NAN, 0., 0.],
                HOME_LAT + 100,
                HOME_LON,
                10.0,
            ),
        ),
        (
            "nan_param3",
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0., 0., f32::NAN, 0.],
                HOME_LAT + 100,
                HOME_LON,
                10.0,
            ),
        ),
        (
            "nan_param1_do_item",
            item(
                MAV_CMD_DO_CHANGE_SPEED,
                MAV_FRAME_MISSION,
                [f32::NAN, 5.0, -1.0, 0.],
                0,
                0,
                0.0,
            ),
        ),
    ] {
        let list = vec![
            (
                "home slot",
                item(
                    MAV_CMD_NAV_WAYPOINT,
                    MAV_FRAME_GLOBAL_INT,
                    [0.; 4],
                    HOME_LAT,
                    HOME_LON,
                    584.0,
                ),
            ),
            (
                "takeoff",
                item(
                    MAV_CMD_NAV_TAKEOFF,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    [0.; 4],
                    HOME_LAT,
                    HOME_LON,
                    15.0,
                ),
            ),
            ("the item", bad),
            (
                "waypoint",
                item(
                    MAV_CMD_NAV_WAYPOINT,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    [0.; 4],
                    HOME_LAT + 200,
                    HOME_LON,
                    15.0,
                ),
            ),
        ];
        let items = items_of(&list);
        let up = c.upload(MISSION, &items, ItemEncoding::Int)?;
        // Real PX4 has answered a download started right after its upload
        // ACK with the list it held before (once in five live runs); the
        // probe asks what was stored, so it lets the vehicle settle first.
        c.idle(SETTLE_MS)?;
        let stored = c.download(MISSION)?;
        rec.insert(
            label.into(),
            json!({
                "sent": item_json(&items[2]),
                "upload_ack": mission_result_name(up.ack),
                "last_requested": up.requested.last(),
                "stored_after": match stored {
                    Ok(s) => json!(s.iter().map(|i| cmd_name(i.command)).collect::<Vec<_>>()),
                    Err(e) => json!(e),
                },
            }),
        );
    }
    // Last, after int uploads as when it was recorded: PX4 asks in the form
    // the peer last used.
    rec.insert(
        "do_item_frames".into(),
        round_trip(c, &do_item_frames(), ItemEncoding::Int)?,
    );
    Ok(())
}
