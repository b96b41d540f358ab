//! What an autopilot keeps of a mission item, so an upload is verified
//! against what the vehicle can store rather than what we sent, and sent in
//! the form the autopilot reads.
//!
//! A read-back never equals the upload byte for byte. ArduPilot converts
//! each item into its own packed command (`AP_Mission::mavlink_int_to_mission_cmd`)
//! and back on download (`mission_cmd_to_mavlink_int`): only the commands
//! it keeps a location for (`stored_in_location`) have a frame, and that
//! comes back as its float twin (6 → 3, 5 → 0); every other item comes back
//! in frame 0, whatever frame it went up in, with x, y, z zeroed unless the
//! command has a field for them. Altitudes are kept in centimetres, and each
//! parameter in the field its command has for it (a byte, a 16-bit count, a
//! float) or not at all. PX4 (`parse_mavlink_mission_item`) takes a
//! positioned command only in a global frame and any other only in frame
//! MISSION (2), refusing the rest, and keeps the frame, the seven values as
//! floats and what its `mission_item_s` has room for.
//!
//! The table below is written from those conversion functions for every
//! command mxd sends or a plan passes through, and checked against real
//! ArduCopter 4.7-dev, ArduPlane 4.7-dev and PX4 1.16-dev SITL
//! (`sitl/conformance/fixtures`, `crates/link/tests/stored_fixtures.rs`).
//! Where a field's width was not measured it is compared as "the value or
//! its whole part" (`Kept::Number`), which still catches a corrupted item.
//!
//! A command with no known stored form (a pass-through the table does not
//! list) is compared by command and position in the list only, and logged:
//! a vehicle that took it stores it its own way, and guessing that way
//! wrong would abort a flight in the air over a field nothing reads.
//!
//! [`stores_position`] is the same knowledge for the encoder: an item
//! without a stored position goes up in frame MISSION, which both
//! autopilots read (PX4 refuses a DO item in frame 0 or 3, as a Mission
//! Planner file has them).

// MISSION_ITEM_INT frame names are deprecated in the dialect but are what
// ArduPilot sends.
#![allow(deprecated)]

use std::fmt;

use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame};
use mxd_core::telemetry::AutopilotKind;

use crate::modes::VehicleClass;

/// How one value survives the autopilot's storage.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum Kept {
    /// Stored as a float and returned as sent (NaN included).
    Float,
    /// Stored as an unsigned integer: the fraction is cut off (2.5 s → 2 s).
    Integer,
    /// An unsigned byte: the fraction cut off, at most 255.
    Byte,
    /// Stored as a signed integer, the fraction cut off (a throttle or a
    /// repeat count of -1 stays -1).
    SignedInteger,
    /// Whole metres of a radius whose sign is the direction.
    SignedWhole,
    /// Whole centimetres of a value in metres (`x * 100` in a 16-bit field).
    Centimetres,
    /// Stored as a flag: anything above zero comes back as 1.
    Flag,
    /// Only the sign is kept (a loiter's or landing's direction): ±1.
    Sign,
    /// ArduPilot's loiter-turns radius: whole metres, signed (the
    /// direction), in tens of metres above 255 m.
    LoiterRadius,
    /// PX4's yaw: wrapped into 0..360 degrees (NaN kept).
    Yaw360,
    /// A field whose width was not measured: the value as sent or its
    /// whole part.
    Number,
    /// ArduPilot's x, y, z of an item without a location: zeroed, or kept
    /// by the few commands with a field for them.
    ZeroOrSent,
    /// Returned exactly as sent (a position in 1e-7 degrees).
    Exact,
    /// Not stored: whatever comes back says nothing about the upload.
    Dropped,
}

/// What a vehicle keeps of one command.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
struct Form {
    /// The item has a stored position: its frame's altitude reference,
    /// latitude, longitude and altitude are kept.
    position: bool,
    /// Whether the frame survives at all (ArduPilot's DO_LAND_START comes
    /// back relative whatever it went up in).
    frame_kept: bool,
    params: [Kept; 4],
    /// x, y, z of an item without a stored position.
    xyz: [Kept; 3],
}

impl Form {
    const fn positioned(params: [Kept; 4]) -> Form {
        Form {
            position: true,
            frame_kept: true,
            params,
            xyz: [Kept::Dropped; 3],
        }
    }

    const fn plain(params: [Kept; 4], xyz: [Kept; 3]) -> Form {
        Form {
            position: false,
            frame_kept: true,
            params,
            xyz,
        }
    }
}

/// How the altitude (z) of a positioned item is stored.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum Altitude {
    /// ArduPilot's `Location`: whole centimetres, cut off.
    Centimetres,
    /// A float, as sent.
    Float,
}

/// The autopilot as far as item storage goes: ArduCopter and ArduPlane
/// share `AP_Mission` but not every field of it.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum StorageModel {
    ArduCopter,
    ArduPlane,
    Px4,
    /// Anything else: compare everything, exactly.
    Exact,
}

impl StorageModel {
    pub fn new(autopilot: AutopilotKind, vehicle: VehicleClass) -> StorageModel {
        match (autopilot, vehicle) {
            (AutopilotKind::ArduPilot, VehicleClass::FixedWing) => StorageModel::ArduPlane,
            (AutopilotKind::ArduPilot, _) => StorageModel::ArduCopter,
            (AutopilotKind::Px4, _) => StorageModel::Px4,
            (AutopilotKind::Other, _) => StorageModel::Exact,
        }
    }

    fn ardupilot(self) -> bool {
        matches!(self, StorageModel::ArduCopter | StorageModel::ArduPlane)
    }

    /// What this autopilot keeps of `command` uploaded in `frame` with
    /// `param1`; `None` when its stored form is not known.
    fn form(self, command: MavCmd, frame: MavFrame, param1: f32) -> Option<Form> {
        match self {
            StorageModel::ArduCopter | StorageModel::ArduPlane => self.ardupilot_form(command),
            StorageModel::Px4 => px4_form(command, frame, param1),
            StorageModel::Exact => Some(Form {
                position: altitude_reference(frame).is_some(),
                frame_kept: true,
                params: [Kept::Float; 4],
                xyz: [Kept::Exact; 3],
            }),
        }
    }

    /// `AP_Mission`'s packed command, field by field.
    fn ardupilot_form(self, command: MavCmd) -> Option<Form> {
        use Kept::{
            Byte, Centimetres, Dropped, Flag, Float, Integer, LoiterRadius, Number, Sign,
            SignedInteger, SignedWhole, ZeroOrSent,
        };
        use MavCmd::*;
        let at = Form::positioned;
        let plain = |params| Form::plain(params, [ZeroOrSent; 3]);
        let one = [Integer, Dropped, Dropped, Dropped];
        Some(match command {
            // The copter keeps a whole-second hold, the plane its
            // acceptance and pass-by radii (a byte each), neither both.
            MAV_CMD_NAV_WAYPOINT if self == StorageModel::ArduPlane => {
                at([Dropped, Byte, Byte, Dropped])
            }
            MAV_CMD_NAV_WAYPOINT | MAV_CMD_NAV_TAKEOFF | MAV_CMD_NAV_SPLINE_WAYPOINT => at(one),
            MAV_CMD_NAV_CONTINUE_AND_CHANGE_ALT | MAV_CMD_NAV_GUIDED_ENABLE => at(one),
            MAV_CMD_NAV_VTOL_LAND | MAV_CMD_DO_SET_HOME | MAV_CMD_DO_SET_ROI => at(one),
            MAV_CMD_NAV_LOITER_UNLIM => at([Dropped, Dropped, SignedWhole, Dropped]),
            MAV_CMD_NAV_LOITER_TURNS => at([Byte, Dropped, LoiterRadius, Flag]),
            MAV_CMD_NAV_LOITER_TIME => at([Integer, Dropped, Sign, Flag]),
            MAV_CMD_NAV_LOITER_TO_ALT => at([Dropped, SignedWhole, Dropped, Flag]),
            MAV_CMD_NAV_LAND => at([Integer, Dropped, Dropped, Sign]),
            MAV_CMD_NAV_PAYLOAD_PLACE => at([Centimetres, Dropped, Dropped, Dropped]),
            MAV_CMD_NAV_VTOL_TAKEOFF | MAV_CMD_DO_GO_AROUND | MAV_CMD_DO_SET_ROI_LOCATION => {
                at([Dropped; 4])
            }
            MAV_CMD_DO_LAND_START => Form {
                frame_kept: false,
                ..at([Dropped; 4])
            },
            MAV_CMD_NAV_RETURN_TO_LAUNCH | MAV_CMD_DO_SET_ROI_NONE => plain([Dropped; 4]),
            MAV_CMD_NAV_DELAY => plain([Float, SignedInteger, SignedInteger, SignedInteger]),
            MAV_CMD_NAV_ALTITUDE_WAIT => plain([Float, Float, Float, Dropped]),
            MAV_CMD_NAV_SET_YAW_SPEED => plain([Float, Float, Number, Dropped]),
            MAV_CMD_NAV_SCRIPT_TIME => plain([Number, Number, Float, Float]),
            MAV_CMD_NAV_ATTITUDE_TIME => plain([Number; 4]),
            MAV_CMD_CONDITION_DELAY | MAV_CMD_CONDITION_DISTANCE => {
                plain([Float, Dropped, Dropped, Dropped])
            }
            MAV_CMD_CONDITION_YAW => plain([Float, Float, SignedInteger, Integer]),
            MAV_CMD_DO_JUMP => plain([Integer, SignedInteger, Dropped, Dropped]),
            // 4.7 keeps the throttle as a float (40.7 % came back 40.7).
            MAV_CMD_DO_CHANGE_SPEED => plain([Integer, Float, Float, Dropped]),
            MAV_CMD_DO_SET_MODE
            | MAV_CMD_DO_FENCE_ENABLE
            | MAV_CMD_DO_PARACHUTE
            | MAV_CMD_DO_INVERTED_FLIGHT
            | MAV_CMD_DO_AUTOTUNE_ENABLE
            | MAV_CMD_DO_SET_RESUME_REPEAT_DIST
            | MAV_CMD_DO_SPRAYER
            | MAV_CMD_DO_PAUSE_CONTINUE
            | MAV_CMD_DO_SET_REVERSE
            | MAV_CMD_DO_VTOL_TRANSITION => plain(one),
            MAV_CMD_DO_SET_RELAY | MAV_CMD_DO_SET_SERVO | MAV_CMD_DO_GRIPPER => {
                plain([Integer, Integer, Dropped, Dropped])
            }
            MAV_CMD_DO_AUX_FUNCTION => plain([Integer, Integer, Dropped, Dropped]),
            MAV_CMD_DO_REPEAT_RELAY => plain([Integer, Integer, Float, Dropped]),
            MAV_CMD_DO_REPEAT_SERVO => plain([Integer, Integer, Integer, Float]),
            MAV_CMD_DO_DIGICAM_CONFIGURE | MAV_CMD_DO_DIGICAM_CONTROL => plain([Number; 4]),
            MAV_CMD_DO_MOUNT_CONTROL => plain([Float, Float, Float, Dropped]),
            MAV_CMD_DO_SET_CAM_TRIGG_DIST => plain([Float, Dropped, Integer, Dropped]),
            MAV_CMD_DO_GUIDED_LIMITS => plain([Integer, Float, Float, Float]),
            MAV_CMD_DO_ENGINE_CONTROL => plain([Flag, Flag, Centimetres, Dropped]),
            MAV_CMD_DO_WINCH => plain([Integer, Integer, Float, Float]),
            MAV_CMD_DO_SEND_SCRIPT_MESSAGE => plain([Integer, Float, Float, Float]),
            // Whole degrees and degrees per second (-30.5° came back -30).
            MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW => plain([SignedInteger; 4]),
            MAV_CMD_IMAGE_START_CAPTURE => plain([Number, Float, Number, Number]),
            MAV_CMD_IMAGE_STOP_CAPTURE
            | MAV_CMD_VIDEO_START_CAPTURE
            | MAV_CMD_VIDEO_STOP_CAPTURE
            | MAV_CMD_SET_CAMERA_ZOOM
            | MAV_CMD_SET_CAMERA_FOCUS
            | MAV_CMD_SET_CAMERA_SOURCE => plain([Number, Number, Number, Number]),
            _ => return None,
        })
    }

    fn altitude(self) -> Altitude {
        if self.ardupilot() {
            Altitude::Centimetres
        } else {
            Altitude::Float
        }
    }
}

/// PX4's `mission_item_s`: a positioned command in a global frame keeps
/// what its typed fields hold; a command in frame MISSION keeps all seven
/// values. Any other pairing PX4 refuses on upload.
fn px4_form(command: MavCmd, frame: MavFrame, param1: f32) -> Option<Form> {
    use Kept::{Dropped, Exact, Flag, Float, Yaw360};
    use MavCmd::*;
    if altitude_reference(frame).is_none() {
        return (frame == MavFrame::MAV_FRAME_MISSION && px4_takes_in_mission_frame(command))
            .then(|| Form::plain([Float; 4], [Exact, Exact, Float]));
    }
    let at = Form::positioned;
    Some(match command {
        // PX4's mission_item has no pass-by distance.
        MAV_CMD_NAV_WAYPOINT => at([Float, Float, Dropped, Yaw360]),
        MAV_CMD_NAV_LOITER_UNLIM => at([Dropped, Dropped, Float, Yaw360]),
        MAV_CMD_NAV_TAKEOFF | MAV_CMD_NAV_LAND => at([Dropped, Float, Float, Yaw360]),
        MAV_CMD_NAV_LOITER_TIME => at([Float, Flag, Float, Flag]),
        MAV_CMD_NAV_LOITER_TO_ALT => at([Flag, Float, Float, Flag]),
        MAV_CMD_NAV_VTOL_TAKEOFF | MAV_CMD_NAV_VTOL_LAND => at([Dropped, Dropped, Dropped, Yaw360]),
        MAV_CMD_NAV_ROI | MAV_CMD_DO_SET_ROI if px4_roi_location(param1) => {
            at([Dropped, Float, Float, Float])
        }
        // Real PX4 gave 1, 2, 3, 4 back as 0s.
        MAV_CMD_DO_SET_ROI_LOCATION => at([Dropped; 4]),
        MAV_CMD_CONDITION_GATE => at([Dropped; 4]),
        _ => return None,
    })
}

/// DO_SET_ROI / NAV_ROI with MAV_ROI_LOCATION is PX4's one positioned ROI.
fn px4_roi_location(param1: f32) -> bool {
    param1 as i32 == 3
}

/// Commands PX4 takes in frame MISSION (`parse_mavlink_mission_item`).
fn px4_takes_in_mission_frame(command: MavCmd) -> bool {
    use MavCmd::*;
    matches!(
        command,
        MAV_CMD_NAV_RETURN_TO_LAUNCH
            | MAV_CMD_NAV_DELAY
            | MAV_CMD_CONDITION_DELAY
            | MAV_CMD_CONDITION_DISTANCE
            | MAV_CMD_DO_JUMP
            | MAV_CMD_DO_CHANGE_SPEED
            | MAV_CMD_DO_SET_HOME
            | MAV_CMD_DO_LAND_START
            | MAV_CMD_DO_TRIGGER_CONTROL
            | MAV_CMD_DO_DIGICAM_CONTROL
            | MAV_CMD_DO_MOUNT_CONFIGURE
            | MAV_CMD_DO_MOUNT_CONTROL
            | MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
            | MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE
            | MAV_CMD_SET_CAMERA_FOCUS
            | MAV_CMD_SET_CAMERA_ZOOM
            | MAV_CMD_IMAGE_START_CAPTURE
            | MAV_CMD_IMAGE_STOP_CAPTURE
            | MAV_CMD_VIDEO_START_CAPTURE
            | MAV_CMD_VIDEO_STOP_CAPTURE
            | MAV_CMD_DO_CONTROL_VIDEO
            | MAV_CMD_DO_SET_CAM_TRIGG_DIST
            | MAV_CMD_OBLIQUE_SURVEY
            | MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL
            | MAV_CMD_SET_CAMERA_MODE
            | MAV_CMD_SET_CAMERA_SOURCE
            | MAV_CMD_DO_VTOL_TRANSITION
            | MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET
            | MAV_CMD_DO_SET_ROI_NONE
            | MAV_CMD_DO_SET_ACTUATOR
            | MAV_CMD_DO_WINCH
            | MAV_CMD_DO_GRIPPER
            | MAV_CMD_NAV_ROI
            | MAV_CMD_DO_SET_ROI
    )
}

/// Whether `autopilot` keeps a position for `command` (whose first
/// parameter is `param1`): `Some(false)` means the item belongs in frame
/// MISSION, `None` that its stored form is not known.
pub fn stores_position(autopilot: AutopilotKind, command: u16, param1: f64) -> Option<bool> {
    use num_traits::FromPrimitive;
    let command = MavCmd::from_u16(command)?;
    let model = StorageModel::new(autopilot, VehicleClass::Copter);
    match model {
        StorageModel::Px4 => {
            let global = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
            if px4_form(command, global, param1 as f32).is_some() {
                Some(true)
            } else {
                px4_takes_in_mission_frame(command).then_some(false)
            }
        }
        StorageModel::Exact => None,
        _ => model.ardupilot_form(command).map(|f| f.position),
    }
}

/// The altitude reference of a global frame, which is all ArduPilot keeps
/// of a frame (and all that matters of PX4's INT/float twins); `None` for a
/// frame without a global position.
fn altitude_reference(frame: MavFrame) -> Option<u8> {
    use MavFrame::*;
    match frame {
        MAV_FRAME_GLOBAL | MAV_FRAME_GLOBAL_INT => Some(0),
        MAV_FRAME_GLOBAL_RELATIVE_ALT | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => Some(1),
        MAV_FRAME_GLOBAL_TERRAIN_ALT | MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => Some(2),
        _ => None,
    }
}

/// The field of an item that the vehicle stored differently.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum Field {
    Command {
        uploaded: MavCmd,
        stored: MavCmd,
    },
    Frame {
        uploaded: MavFrame,
        stored: MavFrame,
    },
    Param {
        number: u8,
        uploaded: f32,
        stored: f32,
    },
    Latitude {
        uploaded: i32,
        stored: i32,
    },
    Longitude {
        uploaded: i32,
        stored: i32,
    },
    Altitude {
        uploaded: f32,
        stored: f32,
    },
    Autocontinue {
        uploaded: u8,
        stored: u8,
    },
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Field::Command { uploaded, stored } => {
                write!(f, "command uploaded {uploaded:?}, vehicle has {stored:?}")
            }
            Field::Frame { uploaded, stored } => {
                write!(f, "frame uploaded {uploaded:?}, vehicle has {stored:?}")
            }
            Field::Param {
                number,
                uploaded,
                stored,
            } => write!(f, "param{number} uploaded {uploaded}, vehicle has {stored}"),
            Field::Latitude { uploaded, stored } => {
                write!(
                    f,
                    "latitude uploaded {uploaded}e-7, vehicle has {stored}e-7"
                )
            }
            Field::Longitude { uploaded, stored } => {
                write!(
                    f,
                    "longitude uploaded {uploaded}e-7, vehicle has {stored}e-7"
                )
            }
            Field::Altitude { uploaded, stored } => {
                write!(f, "altitude uploaded {uploaded} m, vehicle has {stored} m")
            }
            Field::Autocontinue { uploaded, stored } => {
                write!(f, "autocontinue uploaded {uploaded}, vehicle has {stored}")
            }
        }
    }
}

/// Where the vehicle's mission first differs from the upload, field by field.
#[derive(Clone, Debug, PartialEq)]
pub enum StoredMismatch {
    /// The vehicle holds a different number of items.
    Count { uploaded: usize, stored: usize },
    Item {
        /// Index into the wire list (ArduPilot's home is seq 0).
        seq: u16,
        command: MavCmd,
        field: Field,
    },
}

impl fmt::Display for StoredMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StoredMismatch::Count { uploaded, stored } => {
                write!(f, "{uploaded} items uploaded, the vehicle holds {stored}")
            }
            StoredMismatch::Item {
                seq,
                command,
                field,
            } => write!(f, "item seq {seq} ({command:?}): {field}"),
        }
    }
}

fn kept(kept: Kept, uploaded: f64, stored: f64) -> bool {
    // ArduPilot cannot store NaN ("use the default"): it comes back as 0.
    let clean = if uploaded.is_nan() { 0.0 } else { uploaded };
    let float = |a: f64, b: f64| {
        (a.is_nan() && b.is_nan()) || a == b || (a - b).abs() <= 1e-6 * a.abs().max(1.0)
    };
    match kept {
        Kept::Dropped => true,
        Kept::Float => float(uploaded, stored),
        Kept::Integer => clean.max(0.0).trunc() == stored,
        Kept::Byte => clean.clamp(0.0, 255.0).trunc() == stored,
        Kept::SignedInteger => clean.trunc() == stored,
        Kept::SignedWhole => clean.abs().min(65535.0).trunc() * clean.signum() == stored,
        Kept::Centimetres => {
            let cm = (clean * 100.0).clamp(0.0, 65535.0).trunc() / 100.0;
            (cm - stored).abs() <= 1e-4 * cm.abs().max(1.0)
        }
        Kept::Flag => (clean > 0.0) == (stored > 0.0),
        Kept::Sign => {
            if clean == 0.0 {
                stored.abs() <= 1.0
            } else {
                clean.signum() == stored
            }
        }
        Kept::LoiterRadius => {
            let metres = clean.trunc();
            let expected = if metres.abs() > 255.0 {
                (metres / 10.0).trunc() * 10.0
            } else {
                metres
            };
            (expected - stored).abs() <= 1e-5 * expected.abs().max(1.0)
        }
        Kept::Yaw360 => {
            if uploaded.is_nan() {
                stored.is_nan()
            } else {
                (uploaded.rem_euclid(360.0) - stored).abs() <= 1e-3
            }
        }
        Kept::Number => {
            float(uploaded, stored) || clean.trunc() == stored || clean.max(0.0).trunc() == stored
        }
        Kept::ZeroOrSent => stored == 0.0 || uploaded == stored,
        Kept::Exact => uploaded == stored || (uploaded.is_nan() && stored.is_nan()),
    }
}

fn altitude_kept(altitude: Altitude, uploaded: f32, stored: f32) -> bool {
    match altitude {
        Altitude::Float => uploaded == stored || (uploaded.is_nan() && stored.is_nan()),
        // Cut off to the centimetre, plus the f32 representation of an
        // altitude in the hundreds of metres.
        Altitude::Centimetres => {
            (f64::from(uploaded) - f64::from(stored)).abs()
                < 0.01 + 1e-6 * f64::from(uploaded.abs())
        }
    }
}

/// ArduPilot reads a positioned command in frame MISSION as absolute.
fn reference_of(model: StorageModel, frame: MavFrame) -> Option<u8> {
    match frame {
        MavFrame::MAV_FRAME_MISSION if model.ardupilot() => Some(0),
        other => altitude_reference(other),
    }
}

/// Whether `model` knows what it keeps of `uploaded`; an item it does not
/// is compared by command only.
pub fn has_known_form(model: StorageModel, uploaded: &MISSION_ITEM_INT_DATA) -> bool {
    model
        .form(uploaded.command, uploaded.frame, uploaded.param1)
        .is_some()
}

/// The first field where `stored` is not what `model` would keep of
/// `uploaded`. A command with no known stored form is compared by command
/// alone (see the module doc).
pub fn item_mismatch(
    model: StorageModel,
    uploaded: &MISSION_ITEM_INT_DATA,
    stored: &MISSION_ITEM_INT_DATA,
) -> Option<Field> {
    if uploaded.command != stored.command {
        return Some(Field::Command {
            uploaded: uploaded.command,
            stored: stored.command,
        });
    }
    let form = model.form(uploaded.command, uploaded.frame, uploaded.param1)?;
    let frame_kept = match model {
        StorageModel::Exact => uploaded.frame == stored.frame,
        _ if !form.position || !form.frame_kept => true,
        _ => reference_of(model, uploaded.frame) == reference_of(model, stored.frame),
    };
    if !frame_kept {
        return Some(Field::Frame {
            uploaded: uploaded.frame,
            stored: stored.frame,
        });
    }
    let params = [
        (uploaded.param1, stored.param1),
        (uploaded.param2, stored.param2),
        (uploaded.param3, stored.param3),
        (uploaded.param4, stored.param4),
    ];
    for (i, ((up, st), how)) in params.into_iter().zip(form.params).enumerate() {
        if !kept(how, f64::from(up), f64::from(st)) {
            return Some(Field::Param {
                number: i as u8 + 1,
                uploaded: up,
                stored: st,
            });
        }
    }
    let (x, y, z) = if form.position {
        (Kept::Exact, Kept::Exact, None)
    } else {
        (form.xyz[0], form.xyz[1], Some(form.xyz[2]))
    };
    if !kept(x, f64::from(uploaded.x), f64::from(stored.x)) {
        return Some(Field::Latitude {
            uploaded: uploaded.x,
            stored: stored.x,
        });
    }
    if !kept(y, f64::from(uploaded.y), f64::from(stored.y)) {
        return Some(Field::Longitude {
            uploaded: uploaded.y,
            stored: stored.y,
        });
    }
    let z_kept = match z {
        None => altitude_kept(model.altitude(), uploaded.z, stored.z),
        Some(how) => kept(how, f64::from(uploaded.z), f64::from(stored.z)),
    };
    if !z_kept {
        return Some(Field::Altitude {
            uploaded: uploaded.z,
            stored: stored.z,
        });
    }
    // ArduPilot keeps no autocontinue flag: every item comes back as 1.
    if !model.ardupilot() && uploaded.autocontinue != stored.autocontinue {
        return Some(Field::Autocontinue {
            uploaded: uploaded.autocontinue,
            stored: stored.autocontinue,
        });
    }
    None
}

/// Compares a downloaded list with the uploaded one. `skip` leading items
/// are not compared: ArduPilot's seq 0 is its own home, whatever we sent.
pub fn compare_stored(
    model: StorageModel,
    uploaded: &[MISSION_ITEM_INT_DATA],
    stored: &[MISSION_ITEM_INT_DATA],
    skip: usize,
) -> Result<(), StoredMismatch> {
    if uploaded.len() != stored.len() {
        return Err(StoredMismatch::Count {
            uploaded: uploaded.len(),
            stored: stored.len(),
        });
    }
    for (seq, (up, st)) in uploaded.iter().zip(stored).enumerate().skip(skip) {
        if !has_known_form(model, up) {
            tracing::info!(
                "item seq {seq} ({:?} in {:?}): no known stored form on {model:?}, \
                 compared by command only",
                up.command,
                up.frame
            );
        }
        if let Some(field) = item_mismatch(model, up, st) {
            return Err(StoredMismatch::Item {
                seq: seq as u16,
                command: up.command,
                field,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn item(command: MavCmd, frame: MavFrame, p: [f32; 4], z: f32) -> MISSION_ITEM_INT_DATA {
        MISSION_ITEM_INT_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            x: -353_627_610,
            y: 1_491_657_300,
            z,
            command,
            frame,
            autocontinue: 1,
            ..Default::default()
        }
    }

    use MavCmd::*;
    use MavFrame::*;

    /// Pairs recorded from real SITL: what we uploaded, what came back.
    #[test]
    fn real_read_backs_verify() {
        let copter = [
            (
                item(
                    MAV_CMD_NAV_WAYPOINT,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    [2.5, 2.0, 0.0, 0.0],
                    30.25,
                ),
                item(
                    MAV_CMD_NAV_WAYPOINT,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    [2.0, 0.0, 0.0, 0.0],
                    30.25,
                ),
            ),
            (
                item(
                    MAV_CMD_NAV_WAYPOINT,
                    MAV_FRAME_GLOBAL_INT,
                    [1.5, 3.0, 4.0, 45.0],
                    600.123,
                ),
                item(
                    MAV_CMD_NAV_WAYPOINT,
                    MAV_FRAME_GLOBAL,
                    [1.0, 0.0, 0.0, 0.0],
                    600.12,
                ),
            ),
            (
                item(
                    MAV_CMD_NAV_LOITER_TIME,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    [10.0, 0.0, 80.0, 1.0],
                    35.0,
                ),
                item(
                    MAV_CMD_NAV_LOITER_TIME,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    [10.0, 0.0, 1.0, 1.0],
                    35.0,
                ),
            ),
            (
                item(
                    MAV_CMD_NAV_LAND,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    [0.0; 4],
                    0.0,
                ),
                item(
                    MAV_CMD_NAV_LAND,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    [0.0, 0.0, 0.0, 1.0],
                    0.0,
                ),
            ),
            (
                item(
                    MAV_CMD_DO_CHANGE_SPEED,
                    MAV_FRAME_MISSION,
                    [1.0, 6.5, -1.0, 0.0],
                    0.0,
                ),
                item(
                    MAV_CMD_DO_CHANGE_SPEED,
                    MAV_FRAME_GLOBAL,
                    [1.0, 6.5, -1.0, 0.0],
                    0.0,
                ),
            ),
            (
                item(
                    MAV_CMD_NAV_WAYPOINT,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    [0.0, 0.0, 0.0, f32::NAN],
                    30.0,
                ),
                item(
                    MAV_CMD_NAV_WAYPOINT,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    [0.0; 4],
                    30.0,
                ),
            ),
        ];
        for (up, st) in &copter {
            assert_eq!(
                item_mismatch(StorageModel::ArduCopter, up, st),
                None,
                "{up:?}"
            );
        }
        let plane_wp = (
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_INT,
                [1.5, 3.0, 4.0, 45.0],
                600.123,
            ),
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL,
                [0.0, 3.0, 4.0, 0.0],
                600.12,
            ),
        );
        assert_eq!(
            item_mismatch(StorageModel::ArduPlane, &plane_wp.0, &plane_wp.1),
            None
        );
        let px4_wp = (
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_INT,
                [1.5, 3.0, 4.0, 45.0],
                600.123,
            ),
            item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_INT,
                [1.5, 3.0, 0.0, 45.0],
                600.123,
            ),
        );
        assert_eq!(item_mismatch(StorageModel::Px4, &px4_wp.0, &px4_wp.1), None);
    }

    #[test]
    fn a_changed_field_is_named() {
        let up = item(
            MAV_CMD_NAV_WAYPOINT,
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            [2.0, 0.0, 0.0, 0.0],
            30.0,
        );
        let mut st = up.clone();
        st.frame = MAV_FRAME_GLOBAL_RELATIVE_ALT;
        st.x += 1;
        assert_eq!(
            item_mismatch(StorageModel::ArduCopter, &up, &st),
            Some(Field::Latitude {
                uploaded: up.x,
                stored: st.x
            })
        );
        let mut st = up.clone();
        st.frame = MAV_FRAME_GLOBAL;
        assert!(matches!(
            item_mismatch(StorageModel::ArduCopter, &up, &st),
            Some(Field::Frame { .. })
        ));
        let mut st = up.clone();
        st.param1 = 3.0;
        let field = item_mismatch(StorageModel::ArduCopter, &up, &st).unwrap();
        assert_eq!(field.to_string(), "param1 uploaded 2, vehicle has 3");
        let mut st = up.clone();
        st.z = 30.02;
        assert!(matches!(
            item_mismatch(StorageModel::ArduCopter, &up, &st),
            Some(Field::Altitude { .. })
        ));
        // A different altitude reference is a difference on every autopilot.
        let mut st = up.clone();
        st.frame = MAV_FRAME_GLOBAL_INT;
        assert!(matches!(
            item_mismatch(StorageModel::Px4, &up, &st),
            Some(Field::Frame { .. })
        ));
    }

    #[test]
    fn lists_compare_past_the_home_item() {
        let home = item(MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_INT, [0.0; 4], 584.0);
        let wp = item(
            MAV_CMD_NAV_WAYPOINT,
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            [0.0; 4],
            30.0,
        );
        let mut real_home = home.clone();
        real_home.z = 584.09;
        real_home.y -= 1;
        let uploaded = vec![home, wp.clone()];
        assert_eq!(
            compare_stored(
                StorageModel::ArduCopter,
                &uploaded,
                &[real_home.clone(), wp.clone()],
                1
            ),
            Ok(())
        );
        assert_eq!(
            compare_stored(StorageModel::ArduCopter, &uploaded, &[real_home], 1),
            Err(StoredMismatch::Count {
                uploaded: 2,
                stored: 1
            })
        );
        let mut moved = wp.clone();
        moved.command = MAV_CMD_NAV_LAND;
        let err = compare_stored(
            StorageModel::ArduCopter,
            &uploaded,
            &[uploaded[0].clone(), moved],
            1,
        )
        .unwrap_err();
        assert_eq!(
            err.to_string(),
            "item seq 1 (MAV_CMD_NAV_WAYPOINT): command uploaded MAV_CMD_NAV_WAYPOINT, vehicle has MAV_CMD_NAV_LAND"
        );
    }

    /// ArduPilot's DO_CHANGE_SPEED autotest mission gives its DO items frames
    /// 0 and 3; ArduPilot keeps no frame for them and hands them back in 0.
    #[test]
    fn a_do_item_in_a_global_frame_verifies_against_ardupilots_frame_0() {
        for frame in [
            MAV_FRAME_GLOBAL,
            MAV_FRAME_GLOBAL_RELATIVE_ALT,
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            MAV_FRAME_MISSION,
        ] {
            let mut up = item(MAV_CMD_DO_CHANGE_SPEED, frame, [1.0, 15.0, 0.0, 0.0], 0.0);
            up.x = 0;
            up.y = 0;
            let mut st = up.clone();
            st.frame = MAV_FRAME_GLOBAL;
            for model in [StorageModel::ArduCopter, StorageModel::ArduPlane] {
                assert_eq!(item_mismatch(model, &up, &st), None, "{frame:?}");
                st.param2 = 16.0;
                assert!(item_mismatch(model, &up, &st).is_some(), "{frame:?}");
                st.param2 = 15.0;
            }
        }
    }

    /// ArduPilot zeroes x, y, z of an item without a location; a command
    /// with a field there (DO_MOUNT_CONTROL's z) keeps it, and nothing else
    /// verifies.
    #[test]
    fn ardupilot_xyz_without_a_location_is_zeroed_or_kept() {
        let up = item(
            MAV_CMD_CONDITION_YAW,
            MAV_FRAME_GLOBAL,
            [90.0, 20.0, 1.0, 0.0],
            7.0,
        );
        let mut st = up.clone();
        (st.x, st.y, st.z) = (0, 0, 0.0);
        assert_eq!(item_mismatch(StorageModel::ArduCopter, &up, &st), None);
        let mut kept = up.clone();
        kept.frame = MAV_FRAME_GLOBAL;
        assert_eq!(item_mismatch(StorageModel::ArduCopter, &up, &kept), None);
        st.z = 3.0;
        assert!(matches!(
            item_mismatch(StorageModel::ArduCopter, &up, &st),
            Some(Field::Altitude { .. })
        ));
    }

    /// A command with no known stored form is compared by command alone;
    /// another command in its place is still caught.
    #[test]
    fn an_unknown_command_is_compared_by_command_only() {
        let up = item(
            MAV_CMD_NAV_FOLLOW,
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            [1.0, 2.0, 3.0, 4.0],
            9.0,
        );
        assert!(!has_known_form(StorageModel::ArduCopter, &up));
        let mut st = up.clone();
        (st.param1, st.x, st.z, st.frame) = (0.0, 0, 0.0, MAV_FRAME_GLOBAL);
        for model in [
            StorageModel::ArduCopter,
            StorageModel::ArduPlane,
            StorageModel::Px4,
        ] {
            assert_eq!(item_mismatch(model, &up, &st), None, "{model:?}");
        }
        st.command = MAV_CMD_NAV_WAYPOINT;
        assert!(matches!(
            item_mismatch(StorageModel::ArduCopter, &up, &st),
            Some(Field::Command { .. })
        ));
    }

    #[test]
    fn the_encoder_learns_which_commands_keep_a_position() {
        use AutopilotKind::{ArduPilot, Px4};
        let cases = [
            (16, 0.0, Some(true), Some(true)),
            (178, 0.0, Some(false), Some(false)),
            (189, 0.0, Some(true), Some(false)),
            (179, 0.0, Some(true), Some(false)),
            (201, 3.0, Some(true), Some(true)),
            (201, 0.0, Some(true), Some(false)),
            (20, 0.0, Some(false), Some(false)),
            (115, 0.0, Some(false), None),
            (25, 0.0, None, None),
        ];
        for (command, p1, ardupilot, px4) in cases {
            assert_eq!(
                stores_position(ArduPilot, command, p1),
                ardupilot,
                "{command}"
            );
            assert_eq!(stores_position(Px4, command, p1), px4, "{command}");
        }
    }
}
