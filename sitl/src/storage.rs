//! What each autopilot keeps of a mission, fence or rally item: which commands and frames it
//! accepts (and the MISSION_ACK code when not), which params survive and at what precision, and
//! what a download gives back. ArduPilot packs an item into 15 bytes (`AP_Mission`), so most
//! params are dropped or narrowed and every frame comes back without `_INT`; PX4 keeps a typed
//! `mission_item_s`, drops what has no field and gives frames back in the download's form.
//! Measured on real SITL (`sitl/conformance/fixtures/*/recording.json`, sections `items` and
//! `transfer.fence` / `transfer.rally`); the rules follow `AP_Mission::mavlink_int_to_mission_cmd`
//! / `mission_cmd_to_mavlink_int` and PX4's `MavlinkMissionManager::parse_mavlink_mission_item` /
//! `format_mavlink_mission_item`.

use mavlink::dialects::ardupilotmega::{
    MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA, MavCmd, MavFrame, MavMissionResult, MavMissionType,
};

use crate::config::Profile;

pub type Item = MISSION_ITEM_INT_DATA;

/// Which of the three lists an item belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ListKind {
    Mission = 0,
    Fence = 1,
    Rally = 2,
}

impl ListKind {
    pub fn from_wire(t: MavMissionType) -> Option<Self> {
        match t {
            MavMissionType::MAV_MISSION_TYPE_MISSION => Some(ListKind::Mission),
            MavMissionType::MAV_MISSION_TYPE_FENCE => Some(ListKind::Fence),
            MavMissionType::MAV_MISSION_TYPE_RALLY => Some(ListKind::Rally),
            _ => None,
        }
    }
    pub fn wire(self) -> MavMissionType {
        match self {
            ListKind::Mission => MavMissionType::MAV_MISSION_TYPE_MISSION,
            ListKind::Fence => MavMissionType::MAV_MISSION_TYPE_FENCE,
            ListKind::Rally => MavMissionType::MAV_MISSION_TYPE_RALLY,
        }
    }
    pub(crate) fn capacity(self, profile: Profile) -> usize {
        match (profile, self) {
            // PX4 took a count of 10 000 on real SITL.
            (Profile::Px4Quad, _) => 65_534,
            (_, ListKind::Mission) => 724,
            (_, ListKind::Fence) => 200,
            (_, ListKind::Rally) => 100,
        }
    }
}

fn cmd_id(it: &Item) -> u32 {
    it.command as u32
}

pub fn is_global_frame(f: MavFrame) -> bool {
    matches!(
        f,
        MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_INT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

/// The frame without its `_INT` (ArduPilot's downloads; PX4's float downloads).
pub fn non_int(f: MavFrame) -> MavFrame {
    match f {
        MavFrame::MAV_FRAME_GLOBAL_INT => MavFrame::MAV_FRAME_GLOBAL,
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT,
        other => other,
    }
}

fn with_int(f: MavFrame) -> MavFrame {
    match f {
        MavFrame::MAV_FRAME_GLOBAL => MavFrame::MAV_FRAME_GLOBAL_INT,
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT => MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT => MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
        other => other,
    }
}

/// Commands whose x/y are not a position in either autopilot's float conversion.
fn xy_not_position(cmd: u32) -> bool {
    matches!(cmd, 202 | 203 | 1000 | 42703)
}

// ----- ArduPilot -----

/// Commands `AP_Mission` converts (anything else is MAV_MISSION_UNSUPPORTED).
fn ap_supported(profile: Profile, cmd: u32) -> bool {
    if profile == Profile::ArduPlane && cmd == 82 {
        // ArduPlane has no spline waypoints.
        return false;
    }
    matches!(
        cmd,
        16..=22
            | 30
            | 31
            | 82..=85
            | 92..=94
            | 112..=115
            | 177..=179
            | 181..=184
            | 189
            | 191
            | 193..=195
            | 197
            | 201..=203
            | 205..=208
            | 210..=213
            | 215..=218
            | 222
            | 223
            | 531
            | 532
            | 1000
            | 2000
            | 2001
            | 2500
            | 2501
            | 3000
            | 42600
            | 42702
            | 42703
    )
}

/// Commands `AP_Mission` keeps a location for (`stored_in_location`).
fn ap_has_location(cmd: u32) -> bool {
    matches!(
        cmd,
        16..=22 | 30 | 31 | 82 | 84 | 85 | 92 | 94 | 179 | 189 | 191 | 195 | 201
    )
}

/// `sanity_check_params`: NaN is allowed only in param4 of waypoint/land/take-off items (and
/// param3 of a VTOL landing); infinities never.
fn ap_param_check(it: &Item) -> MavMissionResult {
    use MavMissionResult::*;
    let nan_ok: [bool; 4] = match cmd_id(it) {
        16 | 21 | 22 | 84 => [false, false, false, true],
        85 => [false, false, true, true],
        _ => [false; 4],
    };
    let p = [it.param1, it.param2, it.param3, it.param4];
    let codes = [
        MAV_MISSION_INVALID_PARAM1,
        MAV_MISSION_INVALID_PARAM2,
        MAV_MISSION_INVALID_PARAM3,
        MAV_MISSION_INVALID_PARAM4,
    ];
    for i in 0..4 {
        if (p[i].is_nan() && !nan_ok[i]) || p[i].is_infinite() {
            return codes[i];
        }
    }
    MAV_MISSION_ACCEPTED
}

/// A C-style float → unsigned integer conversion (truncates; negatives and NaN become 0).
fn u16f(x: f32) -> f32 {
    if x.is_nan() || x <= 0.0 {
        0.0
    } else {
        x.min(65535.0).trunc()
    }
}

fn u8f(x: f32) -> f32 {
    u16f(x).min(255.0)
}

fn sign1(x: f32) -> f32 {
    if x < 0.0 { -1.0 } else { 1.0 }
}

/// ArduPilot: the item as `AP_Mission` stores it, already in download form.
fn ap_mission_item(profile: Profile, it: &Item) -> Result<Item, MavMissionResult> {
    use MavMissionResult::*;
    let cmd = cmd_id(it);
    let check = ap_param_check(it);
    if check != MAV_MISSION_ACCEPTED {
        return Err(check);
    }
    if !ap_supported(profile, cmd) {
        return Err(MAV_MISSION_UNSUPPORTED);
    }
    let plane = profile == Profile::ArduPlane;
    let (p1, p2, p3, p4) = (it.param1, it.param2, it.param3, it.param4);
    let params: [f32; 4] = match cmd {
        // Copter keeps whole seconds of hold; Plane the acceptance and pass-by radii (≤ 255 m).
        16 if plane => [0.0, u8f(p2), u8f(p3), 0.0],
        16 => [u16f(p1), 0.0, 0.0, 0.0],
        17 => [0.0, 0.0, u16f(p3.abs()) * sign1(p3), 0.0],
        18 => {
            let r = p3.abs();
            let radius = if r <= 255.0 {
                r.trunc()
            } else {
                (r * 0.1).min(255.0).trunc() * 10.0
            };
            [
                u8f(p1),
                0.0,
                radius * sign1(p3),
                if p4 > 0.0 { 1.0 } else { 0.0 },
            ]
        }
        // Loiter time keeps only the turn direction of param3.
        19 => [u16f(p1), 0.0, sign1(p3), if p4 > 0.0 { 1.0 } else { 0.0 }],
        20 | 84 | 189 | 191 | 195 | 197 => [0.0; 4],
        21 => [
            u16f(p1),
            0.0,
            0.0,
            if p4.is_nan() { 1.0 } else { sign1(p4) },
        ],
        22 | 30 | 82 | 92 | 179 | 201 | 207 | 208 | 210 | 212 | 193 | 194 | 215 | 216 => {
            [u16f(p1), 0.0, 0.0, 0.0]
        }
        31 => [
            0.0,
            u16f(p2.abs()) * sign1(p2),
            0.0,
            if p4 > 0.0 { 1.0 } else { 0.0 },
        ],
        85 => [u16f(p1), 0.0, 0.0, 0.0],
        112 | 114 => [p1, 0.0, 0.0, 0.0],
        177 => [u16f(p1), p2.trunc(), 0.0, 0.0],
        // The throttle is a float in 4.7 (measured: 40.7 % came back 40.7).
        178 => [u8f(p1), p2, p3, 0.0],
        181 | 183 | 211 | 218 => [u16f(p1), u16f(p2), 0.0, 0.0],
        182 => [u16f(p1), u16f(p2), p3, 0.0],
        205 => [p1, p2, p3, 0.0],
        206 => [p1, 0.0, u8f(p3), 0.0],
        213 => [p1, p2, p3, 0.0],
        // Gimbal pitch/yaw in whole degrees and degrees per second (measured).
        1000 => [p1.trunc(), p2.trunc(), p3.trunc(), p4.trunc()],
        _ => [p1, p2, p3, p4],
    };
    let mut out = it.clone();
    out.param1 = params[0];
    out.param2 = params[1];
    out.param3 = params[2];
    out.param4 = params[3];
    out.autocontinue = 1;
    out.current = 0;
    if ap_has_location(cmd) {
        if !(-900_000_000..=900_000_000).contains(&it.x) {
            return Err(MAV_MISSION_INVALID_PARAM5_X);
        }
        if !(-1_800_000_000..=1_800_000_000).contains(&it.y) {
            return Err(MAV_MISSION_INVALID_PARAM6_Y);
        }
        if it.z.is_nan() || it.z.abs() >= 83_000.0 {
            return Err(MAV_MISSION_INVALID_PARAM7);
        }
        out.frame = match it.frame {
            MavFrame::MAV_FRAME_MISSION
            | MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_INT => MavFrame::MAV_FRAME_GLOBAL,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            }
            MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => {
                MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            }
            _ => return Err(MAV_MISSION_UNSUPPORTED_FRAME),
        };
        // Altitude is kept in whole centimetres (truncated).
        out.z = ((it.z * 100.0) as i32) as f32 * 0.01;
    } else {
        out.frame = MavFrame::MAV_FRAME_GLOBAL;
        // x, y, z of an item without a location come back 0 unless the
        // command has a field for them (measured: a DO_SET_SERVO's x/y/z
        // zeroed, DO_MOUNT_CONTROL's z and DO_DIGICAM_CONTROL's x kept).
        if !ap_keeps_xyz(cmd) {
            (out.x, out.y, out.z) = (0, 0, 0.0);
        }
    }
    Ok(out)
}

/// Commands without a location whose x, y or z `AP_Mission` keeps in a field of its own
/// (digicam settings, the gimbal's flags and id, an attitude's climb rate, the mount's).
fn ap_keeps_xyz(cmd: u32) -> bool {
    matches!(cmd, 202 | 203 | 205 | 1000 | 42703)
}

fn ap_fence_item(it: &Item) -> Result<Item, MavMissionResult> {
    use MavMissionResult::*;
    let cmd = cmd_id(it);
    if !(5000..=5004).contains(&cmd) {
        return Err(MAV_MISSION_UNSUPPORTED);
    }
    if !is_global_frame(it.frame) {
        return Err(MAV_MISSION_UNSUPPORTED_FRAME);
    }
    let mut out = Item {
        param1: it.param1,
        x: it.x,
        y: it.y,
        command: it.command,
        seq: it.seq,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        mission_type: it.mission_type,
        ..Default::default()
    };
    if matches!(cmd, 5001 | 5002) {
        // Vertex count is an integer.
        out.param1 = u8f(it.param1);
    }
    if cmd == 5000 {
        out.param1 = 0.0;
    }
    Ok(out)
}

fn ap_rally_item(it: &Item) -> Result<Item, MavMissionResult> {
    use MavMissionResult::*;
    if cmd_id(it) != 5100 {
        return Err(MAV_MISSION_UNSUPPORTED);
    }
    if !is_global_frame(it.frame) {
        return Err(MAV_MISSION_UNSUPPORTED_FRAME);
    }
    // AP_Rally keeps the altitude in whole metres.
    Ok(Item {
        x: it.x,
        y: it.y,
        z: it.z.trunc(),
        command: it.command,
        seq: it.seq,
        frame: non_int(it.frame),
        mission_type: it.mission_type,
        ..Default::default()
    })
}

// ----- PX4 -----

/// Commands PX4 stores with a position (global frames), and those without (MISSION frame).
fn px4_global_cmd(cmd: u32) -> bool {
    matches!(
        cmd,
        16 | 17 | 19 | 21 | 22 | 31 | 80 | 84 | 85 | 195 | 201 | 4501 | 5000..=5004 | 5100
    )
}

fn px4_mission_frame_cmd(cmd: u32) -> bool {
    matches!(
        cmd,
        20 | 93
            | 112
            | 114
            | 177
            | 178
            | 179
            | 187
            | 189
            | 196
            | 197
            | 200
            | 201
            | 203
            | 204
            | 205
            | 206
            | 211
            | 214
            | 260
            | 530
            | 532
            | 1000
            | 1001
            | 2000
            | 2001
            | 2003
            | 2500
            | 2501
            | 3000
            | 42600
    )
}

fn px4_yaw(deg: f32) -> f32 {
    // Stored as a wrapped angle in radians, given back in degrees in [0, 360).
    if deg.is_nan() {
        deg
    } else {
        deg.rem_euclid(360.0)
    }
}

fn bool01(x: f32) -> f32 {
    if x > 0.0 { 1.0 } else { 0.0 }
}

/// PX4: the item as `mission_item_s` keeps it, in int-download form.
fn px4_item(kind: ListKind, it: &Item, int_mode: bool) -> Result<Item, MavMissionResult> {
    use MavMissionResult::*;
    let cmd = cmd_id(it);
    let global = matches!(
        it.frame,
        MavFrame::MAV_FRAME_GLOBAL | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
    ) || (int_mode
        && matches!(
            it.frame,
            MavFrame::MAV_FRAME_GLOBAL_INT | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        ));
    let mut out = it.clone();
    out.current = 0;
    if global {
        if !px4_global_cmd(cmd) {
            return Err(MAV_MISSION_UNSUPPORTED);
        }
        if cmd == 201 && it.param1 as i32 != 3 {
            return Err(MAV_MISSION_INVALID_PARAM1);
        }
        let (p1, p2, p3, p4) = (it.param1, it.param2, it.param3, it.param4);
        let params = match cmd {
            16 => [p1, p2, 0.0, px4_yaw(p4)],
            17 => [0.0, 0.0, p3, px4_yaw(p4)],
            19 => [p1, bool01(p2), p3, bool01(p4)],
            21 => [0.0, p2, 0.0, px4_yaw(p4)],
            22 | 84 | 85 => [0.0, 0.0, 0.0, px4_yaw(p4)],
            31 => [bool01(p1), p2, 0.0, bool01(p4)],
            5001 | 5002 => [(p1 + 0.5).trunc(), 0.0, 0.0, 0.0],
            5003 | 5004 => [p1, 0.0, 0.0, 0.0],
            _ => [0.0; 4],
        };
        out.param1 = params[0];
        out.param2 = params[1];
        out.param3 = params[2];
        out.param4 = params[3];
        // Kept as sent (PX4's RTL reads a rally point's frame); a download
        // gives it in the download's form.
    } else if it.frame == MavFrame::MAV_FRAME_MISSION {
        if !px4_mission_frame_cmd(cmd) {
            return Err(MAV_MISSION_UNSUPPORTED);
        }
        if cmd == 201 && !matches!(it.param1 as i32, 0..=2) {
            return Err(MAV_MISSION_INVALID_PARAM1);
        }
    } else {
        return Err(MAV_MISSION_UNSUPPORTED_FRAME);
    }
    match kind {
        ListKind::Mission => {
            if matches!(cmd, 5000..=5004 | 5100) {
                return Err(MAV_MISSION_ERROR);
            }
        }
        ListKind::Fence => {
            if matches!(cmd, 5001 | 5002) && out.param1 < 3.0 {
                return Err(MAV_MISSION_ERROR);
            }
            out.autocontinue = 0;
        }
        ListKind::Rally => {}
    }
    Ok(out)
}

// ----- both -----

/// Accepts (and narrows) an uploaded item, or says which MISSION_ACK code refuses it.
/// `int_mode` is PX4's: whether the transfer speaks MISSION_ITEM_INT.
pub fn accept(
    profile: Profile,
    kind: ListKind,
    it: &Item,
    int_mode: bool,
) -> Result<Item, MavMissionResult> {
    match (profile, kind) {
        (Profile::Px4Quad, k) => px4_item(k, it, int_mode),
        (_, ListKind::Mission) => ap_mission_item(profile, it),
        (_, ListKind::Fence) => ap_fence_item(it),
        (_, ListKind::Rally) => ap_rally_item(it),
    }
}

/// A float MISSION_ITEM in the int form `accept` takes, converted the way each autopilot does
/// (ArduPilot multiplies in single precision; PX4 widens to double first).
pub fn from_float(profile: Profile, m: &MISSION_ITEM_DATA) -> Result<Item, MavMissionResult> {
    let cmd = m.command as u32;
    let (x, y) = if xy_not_position(cmd) || !is_global_frame(m.frame) && profile == Profile::Px4Quad
    {
        (m.x as i32, m.y as i32)
    } else if profile == Profile::Px4Quad {
        (
            (f64::from(m.x) * 1e7).round() as i32,
            (f64::from(m.y) * 1e7).round() as i32,
        )
    } else {
        if m.x.abs() > 90.0 {
            return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
        }
        if m.y.abs() > 180.0 {
            return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y);
        }
        ((m.x * 1.0e7_f32) as i32, (m.y * 1.0e7_f32) as i32)
    };
    Ok(Item {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x,
        y,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    })
}

/// The stored item as a MISSION_ITEM_INT download gives it.
pub fn download_int(profile: Profile, stored: &Item) -> Item {
    let mut it = stored.clone();
    if profile == Profile::Px4Quad {
        it.frame = with_int(it.frame);
    } else {
        it.frame = non_int(it.frame);
    }
    it
}

/// The stored item as a float MISSION_ITEM download gives it.
pub fn download_float(profile: Profile, stored: &Item) -> MISSION_ITEM_DATA {
    let cmd = cmd_id(stored);
    let position =
        !xy_not_position(cmd) && (is_global_frame(stored.frame) || profile.is_ardupilot());
    let (x, y) = if !position {
        (stored.x as f32, stored.y as f32)
    } else if profile == Profile::Px4Quad {
        (
            (f64::from(stored.x) * 1e-7) as f32,
            (f64::from(stored.y) * 1e-7) as f32,
        )
    } else {
        (stored.x as f32 * 1.0e-7_f32, stored.y as f32 * 1.0e-7_f32)
    };
    MISSION_ITEM_DATA {
        param1: stored.param1,
        param2: stored.param2,
        param3: stored.param3,
        param4: stored.param4,
        x,
        y,
        z: stored.z,
        seq: stored.seq,
        command: stored.command,
        target_system: stored.target_system,
        target_component: stored.target_component,
        frame: non_int(stored.frame),
        current: stored.current,
        autocontinue: stored.autocontinue,
        mission_type: stored.mission_type,
    }
}

/// The ArduPilot home slot (mission seq 0) as a download gives it: the real home.
pub fn ap_home_item(lat_e7: i32, lon_e7: i32, alt_amsl_m: f64) -> Item {
    Item {
        x: lat_e7,
        y: lon_e7,
        z: ((alt_amsl_m * 100.0) as i32) as f32 * 0.01,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        autocontinue: 1,
        ..Default::default()
    }
}
