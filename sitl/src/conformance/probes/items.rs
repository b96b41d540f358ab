//! What the vehicle stores of each mission item: one upload of every item kind the daemon (or a
//! QGC plan) may send, downloaded back field by field; the same over the float MISSION_ITEM /
//! MISSION_REQUEST pair; a command the autopilot does not know and a frame it cannot use.

use MavCmd::*;
use MavFrame::*;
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

/// Where a row's item sits: an offset from home in 1e-7 degrees, or x / y as given.
#[derive(Debug, Clone, Copy)]
enum At {
    Home(i32, i32),
    Raw(i32, i32),
}
use At::{Home, Raw};

/// One row of an item table: its label and the item's fields.
#[derive(Debug, Clone, Copy)]
struct Row {
    what: &'static str,
    cmd: MavCmd,
    frame: MavFrame,
    p: [f32; 4],
    at: At,
    z: f32,
    autocontinue: u8,
}

const fn row(what: &'static str, cmd: MavCmd, frame: MavFrame, p: [f32; 4], at: At, z: f32) -> Row {
    Row {
        what,
        cmd,
        frame,
        p,
        at,
        z,
        autocontinue: 1,
    }
}

impl Row {
    fn item(&self) -> Item {
        let (x, y) = match self.at {
            Home(n, e) => (HOME_LAT + n, HOME_LON + e),
            Raw(x, y) => (x, y),
        };
        Item {
            autocontinue: self.autocontinue,
            ..item(self.cmd, self.frame, self.p, x, y, self.z)
        }
    }
}

fn rows(table: &[Row]) -> Vec<(&'static str, Item)> {
    table.iter().map(|r| (r.what, r.item())).collect()
}

const NAN: f32 = f32::NAN;

/// Every item kind, with distinctive values in every field so the download shows what was kept.
#[rustfmt::skip]
const EVERY_KIND: &[Row] = &[
    row("home slot", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_INT, [0.; 4], Home(0, 0), 584.0),
    row("takeoff", MAV_CMD_NAV_TAKEOFF, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [15.0, 0., 0., NAN], Home(0, 0), 20.0),
    row("waypoint, all four params, relative int", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [2.5, 3.0, 1.0, 45.0], Home(5000, 5000), 30.25),
    row("waypoint, absolute int", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_INT, [0., 0., 0., NAN], Home(6000, 5000), 600.123),
    row("waypoint, absolute", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, [1.0, 0., 0., 0.], Home(6000, 6000), 610.5),
    row("waypoint, relative", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT, [0., 5.0, 0., 0.], Home(7000, 6000), 25.0),
    row("waypoint, terrain int", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, [0., 0., 0., 0.], Home(7000, 7000), 40.0),
    row("waypoint, terrain", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_TERRAIN_ALT, [0., 0., 0., 0.], Home(8000, 7000), 45.0),
    row("waypoint, NaN yaw", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0., 0., 0., NAN], Home(8000, 8000), 30.0),
    row("waypoint, millimetre altitude", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0.; 4], Home(8001, 8001), 30.1234),
    row("loiter unlimited", MAV_CMD_NAV_LOITER_UNLIM, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0., 0., 60.0, 90.0], Home(9000, 8000), 35.0),
    row("loiter turns", MAV_CMD_NAV_LOITER_TURNS, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [2.0, 1.0, 70.0, 1.0], Home(9000, 9000), 35.0),
    row("loiter time", MAV_CMD_NAV_LOITER_TIME, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [10.0, 1.0, 80.0, 1.0], Home(10000, 9000), 35.0),
    row("loiter to altitude", MAV_CMD_NAV_LOITER_TO_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [1.0, 50.0, 0., 1.0], Home(10000, 10000), 45.0),
    row("return to launch", MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_FRAME_MISSION, [0.; 4], Raw(0, 0), 0.0),
    row("land", MAV_CMD_NAV_LAND, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0., 0., 0., NAN], Home(1000, 0), 0.0),
    row("spline waypoint", MAV_CMD_NAV_SPLINE_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [3.0, 0., 0., 0.], Home(11000, 10000), 30.0),
    row("vtol takeoff", MAV_CMD_NAV_VTOL_TAKEOFF, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0., 0., 0., 0.], Home(0, 0), 30.0),
    row("vtol land", MAV_CMD_NAV_VTOL_LAND, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0., 0., 0., 0.], Home(1000, 0), 0.0),
    row("delay", MAV_CMD_NAV_DELAY, MAV_FRAME_MISSION, [5.0, -1.0, -1.0, -1.0], Raw(0, 0), 0.0),
    row("jump", MAV_CMD_DO_JUMP, MAV_FRAME_MISSION, [2.0, 3.0, 0., 0.], Raw(0, 0), 0.0),
    row("change speed, airspeed", MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, [0.0, 15.0, -1.0, 0.], Raw(0, 0), 0.0),
    row("change speed, ground speed", MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, [1.0, 6.5, 50.0, 0.], Raw(0, 0), 0.0),
    row("change speed, climb", MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, [2.0, 2.0, -1.0, 0.], Raw(0, 0), 0.0),
    row("change speed, descent", MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, [3.0, 1.5, -1.0, 0.], Raw(0, 0), 0.0),
    row("land start", MAV_CMD_DO_LAND_START, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0.; 4], Home(2000, 0), 0.0),
    row("set roi (location)", MAV_CMD_DO_SET_ROI, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [3.0, 0., 0., 0.], Home(3000, 3000), 5.0),
    row("set roi location", MAV_CMD_DO_SET_ROI_LOCATION, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0.; 4], Home(3000, 4000), 6.0),
    row("set roi none", MAV_CMD_DO_SET_ROI_NONE, MAV_FRAME_MISSION, [0.; 4], Raw(0, 0), 0.0),
    row("mount control", MAV_CMD_DO_MOUNT_CONTROL, MAV_FRAME_MISSION, [-45.0, 0.0, 90.0, 0.], Raw(0, 0), 2.0),
    row("gimbal manager pitch/yaw", MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, MAV_FRAME_MISSION, [-30.0, 10.0, NAN, NAN], Raw(0, 0), 0.0),
    row("camera trigger distance", MAV_CMD_DO_SET_CAM_TRIGG_DIST, MAV_FRAME_MISSION, [20.0, 0., 1.0, 0.], Raw(0, 0), 0.0),
    row("digicam control", MAV_CMD_DO_DIGICAM_CONTROL, MAV_FRAME_MISSION, [0., 0., 0., 0.], Raw(1, 0), 0.0),
    row("image start capture", MAV_CMD_IMAGE_START_CAPTURE, MAV_FRAME_MISSION, [0., 2.0, 5.0, 0.], Raw(0, 0), 0.0),
    row("set servo", MAV_CMD_DO_SET_SERVO, MAV_FRAME_MISSION, [9.0, 1500.0, 0., 0.], Raw(0, 0), 0.0),
    row("set relay", MAV_CMD_DO_SET_RELAY, MAV_FRAME_MISSION, [0.0, 1.0, 0., 0.], Raw(0, 0), 0.0),
    row("condition delay", MAV_CMD_CONDITION_DELAY, MAV_FRAME_MISSION, [5.0, 0., 0., 0.], Raw(0, 0), 0.0),
    row("condition yaw", MAV_CMD_CONDITION_YAW, MAV_FRAME_MISSION, [90.0, 20.0, 1.0, 1.0], Raw(0, 0), 0.0),
    row("condition distance", MAV_CMD_CONDITION_DISTANCE, MAV_FRAME_MISSION, [50.0, 0., 0., 0.], Raw(0, 0), 0.0),
    row("set home", MAV_CMD_DO_SET_HOME, MAV_FRAME_GLOBAL_INT, [0.; 4], Home(100, 100), 590.0),
    Row { autocontinue: 0, ..row("waypoint, autocontinue 0", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0.; 4], Home(500, 500), 20.0) },
];

/// DO and CONDITION items in the frames ground stations give them: Mission
/// Planner files (ArduPilot's own autotest missions among them) use 0 and 3,
/// QGC 2, mxd's encoder the `_INT` twins before it learnt better; one with
/// x/y/z set, to see what a DO item keeps of them.
#[rustfmt::skip]
const DO_ITEM_FRAMES: &[Row] = &[
    row("home slot", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_INT, [0.; 4], Home(0, 0), 584.0),
    row("takeoff", MAV_CMD_NAV_TAKEOFF, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0.; 4], Home(0, 0), 20.0),
    row("change speed, frame global", MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_GLOBAL, [1.0, 15.0, 0.0, 0.], Raw(0, 0), 0.0),
    row("change speed, frame relative", MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_GLOBAL_RELATIVE_ALT, [1.0, 15.0, 0.0, 0.], Raw(0, 0), 0.0),
    row("change speed, frame relative int", MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [1.0, 15.0, 0.0, 0.], Raw(0, 0), 0.0),
    row("change speed, frame mission", MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, [1.0, 15.0, 0.0, 0.], Raw(0, 0), 0.0),
    row("jump, frame relative", MAV_CMD_DO_JUMP, MAV_FRAME_GLOBAL_RELATIVE_ALT, [1.0, 2.0, 0., 0.], Raw(0, 0), 0.0),
    row("condition delay, frame global", MAV_CMD_CONDITION_DELAY, MAV_FRAME_GLOBAL, [4.0, 0., 0., 0.], Raw(0, 0), 0.0),
    row("set servo, frame relative, x/y/z set", MAV_CMD_DO_SET_SERVO, MAV_FRAME_GLOBAL_RELATIVE_ALT, [9.0, 1500.0, 0., 0.], Home(4000, 4000), 12.0),
    row("waypoint", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT, [0.; 4], Home(5000, 0), 20.0),
];

/// What a ground station sending MISSION_ITEM gets stored (lat/lon in float32).
#[rustfmt::skip]
const FLOAT_UPLOAD: &[Row] = &[
    row("home slot", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, [0.; 4], Home(0, 0), 584.0),
    row("takeoff", MAV_CMD_NAV_TAKEOFF, MAV_FRAME_GLOBAL_RELATIVE_ALT, [0.; 4], Home(0, 0), 15.0),
    row("waypoint, 7 decimals", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT, [0.; 4], Home(12345, 6789), 20.567),
    row("waypoint, absolute", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, [0.; 4], Home(1, 1), 600.001),
    row("return to launch", MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_FRAME_MISSION, [0.; 4], Raw(0, 0), 0.0),
];

/// A command the autopilot does not know, frames a waypoint cannot use and NaN params; each is
/// uploaded between [`AROUND_REFUSED`]'s second and third rows.
#[rustfmt::skip]
const REFUSED: &[Row] = &[
    row("unsupported_command", MAV_CMD_NAV_FOLLOW, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0.; 4], Home(100, 0), 10.0),
    row("bad_frame", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_LOCAL_NED, [0.; 4], Raw(100, 100), -10.0),
    row("bad_frame_mission", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_MISSION, [0.; 4], Home(100, 0), 10.0),
    row("nan_param1", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [NAN, 0., 0., 0.], Home(100, 0), 10.0),
    row("nan_param2", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0., NAN, 0., 0.], Home(100, 0), 10.0),
    row("nan_param3", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0., 0., NAN, 0.], Home(100, 0), 10.0),
    row("nan_param1_do_item", MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, [NAN, 5.0, -1.0, 0.], Raw(0, 0), 0.0),
];

#[rustfmt::skip]
const AROUND_REFUSED: &[Row] = &[
    row("home slot", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_INT, [0.; 4], Home(0, 0), 584.0),
    row("takeoff", MAV_CMD_NAV_TAKEOFF, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0.; 4], Home(0, 0), 15.0),
    row("waypoint", MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, [0.; 4], Home(200, 0), 15.0),
];

/// [`EVERY_KIND`] as labelled items.
pub fn every_kind() -> Vec<(&'static str, Item)> {
    rows(EVERY_KIND)
}

/// [`DO_ITEM_FRAMES`] as labelled items.
pub fn do_item_frames() -> Vec<(&'static str, Item)> {
    rows(DO_ITEM_FRAMES)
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
    rec.insert("float_download".into(), float_download(c)?);
    rec.insert(
        "float_upload".into(),
        round_trip(c, &rows(FLOAT_UPLOAD), ItemEncoding::Float)?,
    );
    for bad in REFUSED {
        rec.insert(bad.what.into(), between_good_items(c, bad.item())?);
    }
    // Last, after int uploads as when it was recorded: PX4 asks in the form
    // the peer last used.
    rec.insert(
        "do_item_frames".into(),
        round_trip(c, &do_item_frames(), ItemEncoding::Int)?,
    );
    Ok(())
}

/// The float pair: MISSION_REQUEST answered with MISSION_ITEM for a few stored items.
fn float_download(c: &mut Conversation) -> Result<Value> {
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
    Ok(json!(float_rows))
}

/// Uploads `bad` as the third of four items and records the answer and what was stored.
fn between_good_items(c: &mut Conversation, bad: Item) -> Result<Value> {
    let mut list = rows(AROUND_REFUSED);
    list.insert(2, ("the item", bad));
    let items = items_of(&list);
    let up = c.upload(MISSION, &items, ItemEncoding::Int)?;
    // Real PX4 has answered a download started right after its upload
    // ACK with the list it held before (once in five live runs); the
    // probe asks what was stored, so it lets the vehicle settle first.
    c.idle(SETTLE_MS)?;
    let stored = c.download(MISSION)?;
    Ok(json!({
        "sent": item_json(&items[2]),
        "upload_ack": mission_result_name(up.ack),
        "last_requested": up.requested.last(),
        "stored_after": match stored {
            Ok(s) => json!(s.iter().map(|i| cmd_name(i.command)).collect::<Vec<_>>()),
            Err(e) => json!(e),
        },
    }))
}
