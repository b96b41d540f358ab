//! What an autopilot keeps of a mission item, so an upload is verified
//! against what the vehicle can store rather than what we sent.
//!
//! A read-back never equals the upload byte for byte. ArduPilot converts
//! each item into its own packed command (`AP_Mission::mavlink_int_to_mission_cmd`)
//! and converts it back on download: INT frames come back as their float
//! twins (6 → 3, 5 → 0), non-positional items come back in frame 0,
//! altitudes are kept in centimetres, a parameter the command has no room
//! for comes back as 0 (or a constant), and the copter keeps a waypoint's
//! hold time in whole seconds and drops its acceptance radius while the
//! plane does the opposite. PX4 keeps the frame and most floats as sent.
//! Comparing raw items would reject every upload to a real vehicle;
//! comparing only what is stored still catches a lost, reordered or
//! corrupted item. The rules here were recorded from ArduPilot 4.7-dev and
//! PX4 1.16-dev SITL (see `sitl/README.md`).

// MISSION_ITEM_INT frame names are deprecated in the dialect but are what
// ArduPilot sends.
#![allow(deprecated)]

use std::fmt;

use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame};
use mxd_core::telemetry::AutopilotKind;

use crate::modes::VehicleClass;

/// How one parameter survives the autopilot's storage.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum Kept {
    /// Stored as a float and returned as sent (NaN included).
    Float,
    /// Stored as an unsigned integer: the fraction is cut off (2.5 s → 2 s).
    Integer,
    /// Stored as a signed integer, the fraction cut off (a throttle or a
    /// repeat count of -1 stays -1).
    SignedInteger,
    /// Stored as a flag: anything above zero comes back as 1.
    Flag,
    /// Only the sign is kept (a loiter's direction): ±1.
    Sign,
    /// ArduPilot's loiter radius: whole metres, signed (the direction), in
    /// tens of metres above 255 m.
    LoiterRadius,
    /// PX4's yaw: wrapped into 0..360 degrees (NaN kept).
    Yaw360,
    /// Not stored: whatever comes back says nothing about the upload.
    Dropped,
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

    /// What is kept of params 1..4 of `command`.
    fn params(self, command: MavCmd) -> [Kept; 4] {
        use Kept::{Dropped, Flag, Float, Integer, LoiterRadius, Sign, SignedInteger, Yaw360};
        use MavCmd::*;
        match self {
            StorageModel::ArduCopter | StorageModel::ArduPlane => match command {
                MAV_CMD_NAV_WAYPOINT if self == StorageModel::ArduPlane => {
                    [Dropped, Integer, Integer, Dropped]
                }
                MAV_CMD_NAV_WAYPOINT => [Integer, Dropped, Dropped, Dropped],
                MAV_CMD_NAV_TAKEOFF | MAV_CMD_NAV_LAND | MAV_CMD_NAV_SPLINE_WAYPOINT => {
                    [Integer, Dropped, Dropped, Dropped]
                }
                MAV_CMD_NAV_LOITER_UNLIM => [Dropped, Dropped, LoiterRadius, Dropped],
                MAV_CMD_NAV_LOITER_TURNS => [Integer, Dropped, LoiterRadius, Flag],
                MAV_CMD_NAV_LOITER_TIME => [Integer, Dropped, Sign, Flag],
                MAV_CMD_NAV_LOITER_TO_ALT => [Dropped, LoiterRadius, Dropped, Flag],
                MAV_CMD_NAV_VTOL_TAKEOFF | MAV_CMD_NAV_RETURN_TO_LAUNCH | MAV_CMD_DO_LAND_START => {
                    [Dropped; 4]
                }
                MAV_CMD_NAV_VTOL_LAND => [Float, Dropped, Dropped, Dropped],
                MAV_CMD_DO_JUMP => [Integer, SignedInteger, Dropped, Dropped],
                // ArduPilot 4.7 keeps the throttle as a float (40.7 % came back 40.7).
                MAV_CMD_DO_CHANGE_SPEED => [Integer, Float, Float, Dropped],
                MAV_CMD_DO_MOUNT_CONTROL => [Float, Float, Float, Dropped],
                // One whole number each (`AP_Mission`'s packed command has
                // room for nothing else).
                MAV_CMD_DO_SET_HOME
                | MAV_CMD_DO_SET_ROI
                | MAV_CMD_DO_FENCE_ENABLE
                | MAV_CMD_DO_PARACHUTE
                | MAV_CMD_DO_INVERTED_FLIGHT
                | MAV_CMD_DO_AUTOTUNE_ENABLE
                | MAV_CMD_DO_SET_RESUME_REPEAT_DIST
                | MAV_CMD_DO_SPRAYER
                | MAV_CMD_DO_PAUSE_CONTINUE
                | MAV_CMD_DO_SET_REVERSE
                | MAV_CMD_NAV_CONTINUE_AND_CHANGE_ALT
                | MAV_CMD_NAV_GUIDED_ENABLE => [Integer, Dropped, Dropped, Dropped],
                MAV_CMD_DO_SET_RELAY | MAV_CMD_DO_SET_SERVO | MAV_CMD_DO_GRIPPER => {
                    [Integer, Integer, Dropped, Dropped]
                }
                MAV_CMD_DO_REPEAT_RELAY => [Integer, Integer, Float, Dropped],
                MAV_CMD_DO_SET_ROI_LOCATION | MAV_CMD_DO_SET_ROI_NONE => [Dropped; 4],
                MAV_CMD_CONDITION_DELAY | MAV_CMD_CONDITION_DISTANCE => {
                    [Float, Dropped, Dropped, Dropped]
                }
                MAV_CMD_DO_SET_CAM_TRIGG_DIST => [Float, Dropped, Integer, Dropped],
                MAV_CMD_DO_ENGINE_CONTROL => [Float, Float, Float, Dropped],
                // Whole degrees and degrees per second (-30.5° came back -30).
                MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW => [SignedInteger; 4],
                // The probed DO and CONDITION items keep what they get.
                _ => [Float; 4],
            },
            StorageModel::Px4 => match command {
                // PX4's mission_item has no pass-by distance.
                MAV_CMD_NAV_WAYPOINT => [Float, Float, Dropped, Yaw360],
                MAV_CMD_NAV_TAKEOFF | MAV_CMD_NAV_LAND => [Dropped, Float, Float, Yaw360],
                MAV_CMD_NAV_LOITER_TIME => [Float, Flag, Float, Flag],
                MAV_CMD_NAV_LOITER_TO_ALT => [Flag, Float, Float, Flag],
                MAV_CMD_DO_SET_ROI => [Dropped, Float, Float, Float],
                _ => [Float; 4],
            },
            StorageModel::Exact => [Float; 4],
        }
    }

    /// ArduPilot stores a DO_LAND_START's position with a relative frame
    /// whatever frame it came in.
    fn frame_kept(self, command: MavCmd) -> bool {
        !(self.ardupilot() && command == MavCmd::MAV_CMD_DO_LAND_START)
    }

    fn altitude(self) -> Altitude {
        if self.ardupilot() {
            Altitude::Centimetres
        } else {
            Altitude::Float
        }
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

fn param_kept(kept: Kept, uploaded: f32, stored: f32) -> bool {
    // ArduPilot cannot store NaN ("use the default"): it comes back as 0.
    let clean = if uploaded.is_nan() { 0.0 } else { uploaded };
    match kept {
        Kept::Dropped => true,
        Kept::Float => {
            (uploaded.is_nan() && stored.is_nan())
                || uploaded == stored
                || (f64::from(uploaded) - f64::from(stored)).abs()
                    <= 1e-6 * f64::from(uploaded.abs()).max(1.0)
        }
        Kept::Integer => clean.max(0.0).trunc() == stored,
        Kept::SignedInteger => clean.trunc() == stored,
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
            (expected - stored).abs() <= 10.0 * f32::EPSILON * expected.abs().max(1.0)
        }
        Kept::Yaw360 => {
            if uploaded.is_nan() {
                stored.is_nan()
            } else {
                (f64::from(uploaded).rem_euclid(360.0) - f64::from(stored)).abs() <= 1e-3
            }
        }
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

/// The first field where `stored` is not what `model` would keep of `uploaded`.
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
    let positioned = altitude_reference(uploaded.frame).is_some();
    let frame_kept = match model {
        StorageModel::Exact => uploaded.frame == stored.frame,
        _ if !positioned || !model.frame_kept(uploaded.command) => true,
        _ => altitude_reference(uploaded.frame) == altitude_reference(stored.frame),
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
    for (i, ((up, st), kept)) in params
        .into_iter()
        .zip(model.params(uploaded.command))
        .enumerate()
    {
        if !param_kept(kept, up, st) {
            return Some(Field::Param {
                number: i as u8 + 1,
                uploaded: up,
                stored: st,
            });
        }
    }
    if uploaded.x != stored.x {
        return Some(Field::Latitude {
            uploaded: uploaded.x,
            stored: stored.x,
        });
    }
    if uploaded.y != stored.y {
        return Some(Field::Longitude {
            uploaded: uploaded.y,
            stored: stored.y,
        });
    }
    // Without a position, z is a seventh parameter, kept as a float.
    let altitude = if positioned {
        model.altitude()
    } else {
        Altitude::Float
    };
    if !altitude_kept(altitude, uploaded.z, stored.z) {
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
}
