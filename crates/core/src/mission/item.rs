//! Mission items as the operator planned them: one MAVLink mission item each,
//! with its command, frame, seven params and autocontinue flag kept as they
//! were written, so the autopilot flies and stores the plan the operator
//! reviewed and not a rebuild of it.
//!
//! The executor needs to understand only some commands: the navigation items
//! it follows (and checks against the fences), DO_JUMP and DO_LAND_START.
//! Every other command the autopilots carry (speed, region of interest,
//! gimbal, camera, servo and relay, conditions, home) is passed through
//! untouched. A command the core does not know is [`ItemKind::Unknown`]; the
//! importers refuse it unless the configuration asks for pass-through.
//! Numbers, not the `mavlink` crate's enums, keep this crate free of MAVLink.

use serde::{Deserialize, Serialize};

use crate::position::{AltFrame, Location};

/// One mission item, as planned. `params[4]`/`params[5]` are latitude and
/// longitude in degrees and `params[6]` the altitude in metres when the
/// item has a position; a NaN param is QGC's `null` ("no value"), and two
/// items are equal when their params are, NaN matching NaN.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MissionItem {
    /// MAV_CMD number.
    pub command: u16,
    /// MAV_FRAME number as planned (QGC writes 0, 2, 3 or 10).
    pub frame: u8,
    /// Serialised NaN is JSON `null` (serde_json writes it so); read back
    /// as NaN.
    #[serde(deserialize_with = "params_null_is_nan")]
    pub params: [f64; 7],
    pub autocontinue: bool,
}

impl PartialEq for MissionItem {
    fn eq(&self, other: &MissionItem) -> bool {
        self.command == other.command
            && self.frame == other.frame
            && self.autocontinue == other.autocontinue
            && self
                .params
                .iter()
                .zip(&other.params)
                .all(|(a, b)| a == b || (a.is_nan() && b.is_nan()))
    }
}

fn params_null_is_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 7], D::Error> {
    let read: [Option<f64>; 7] = Deserialize::deserialize(d)?;
    Ok(read.map(|p| p.unwrap_or(f64::NAN)))
}

/// MAV_CMD numbers the core names.
pub mod cmd {
    pub const NAV_WAYPOINT: u16 = 16;
    pub const NAV_LOITER_UNLIM: u16 = 17;
    pub const NAV_LOITER_TURNS: u16 = 18;
    pub const NAV_LOITER_TIME: u16 = 19;
    pub const NAV_RETURN_TO_LAUNCH: u16 = 20;
    pub const NAV_LAND: u16 = 21;
    pub const NAV_TAKEOFF: u16 = 22;
    pub const NAV_LOITER_TO_ALT: u16 = 31;
    pub const NAV_SPLINE_WAYPOINT: u16 = 82;
    pub const NAV_VTOL_TAKEOFF: u16 = 84;
    pub const NAV_VTOL_LAND: u16 = 85;
    pub const NAV_DELAY: u16 = 93;
    pub const CONDITION_DELAY: u16 = 112;
    pub const CONDITION_DISTANCE: u16 = 114;
    pub const CONDITION_YAW: u16 = 115;
    pub const DO_JUMP: u16 = 177;
    pub const DO_CHANGE_SPEED: u16 = 178;
    pub const DO_SET_HOME: u16 = 179;
    pub const DO_SET_RELAY: u16 = 181;
    pub const DO_REPEAT_RELAY: u16 = 182;
    pub const DO_SET_SERVO: u16 = 183;
    pub const DO_REPEAT_SERVO: u16 = 184;
    pub const DO_LAND_START: u16 = 189;
    pub const DO_SET_ROI_LOCATION: u16 = 195;
    pub const DO_SET_ROI_WPNEXT_OFFSET: u16 = 196;
    pub const DO_SET_ROI_NONE: u16 = 197;
    pub const DO_SET_ROI: u16 = 201;
    pub const DO_DIGICAM_CONFIGURE: u16 = 202;
    pub const DO_DIGICAM_CONTROL: u16 = 203;
    pub const DO_MOUNT_CONTROL: u16 = 205;
    pub const DO_SET_CAM_TRIGG_DIST: u16 = 206;
    pub const DO_FENCE_ENABLE: u16 = 207;
    pub const DO_PARACHUTE: u16 = 208;
    pub const DO_GRIPPER: u16 = 211;
    pub const DO_AUTOTUNE_ENABLE: u16 = 212;
    pub const DO_SET_RESUME_REPEAT_DIST: u16 = 215;
    pub const DO_SPRAYER: u16 = 216;
    pub const DO_GUIDED_LIMITS: u16 = 222;
    pub const DO_ENGINE_CONTROL: u16 = 223;
    pub const DO_GIMBAL_MANAGER_PITCHYAW: u16 = 1000;
    pub const IMAGE_START_CAPTURE: u16 = 2000;
    pub const IMAGE_STOP_CAPTURE: u16 = 2001;
    pub const VIDEO_START_CAPTURE: u16 = 2500;
    pub const VIDEO_STOP_CAPTURE: u16 = 2501;
    pub const DO_VTOL_TRANSITION: u16 = 3000;
}

/// MAV_FRAME numbers the core names.
pub mod frame {
    pub const GLOBAL: u8 = 0;
    pub const MISSION: u8 = 2;
    pub const GLOBAL_RELATIVE_ALT: u8 = 3;
    pub const GLOBAL_INT: u8 = 5;
    pub const GLOBAL_RELATIVE_ALT_INT: u8 = 6;
    pub const GLOBAL_TERRAIN_ALT: u8 = 10;
    pub const GLOBAL_TERRAIN_ALT_INT: u8 = 11;
}

/// The navigation items the executor follows.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum Nav {
    Takeoff,
    Waypoint,
    /// Flown on a curve through the neighbouring waypoints.
    SplineWaypoint,
    /// Circles (a plane) or hovers (a copter) until told otherwise.
    LoiterUnlimited,
    LoiterTurns,
    LoiterTime,
    LoiterToAlt,
    Land,
    VtolTakeoff,
    VtolLand,
    ReturnToLaunch,
    /// Waits in place (NAV_DELAY).
    Delay,
}

/// What the executor makes of an item.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum ItemKind {
    Navigation(Nav),
    /// DO_JUMP: param1 is the 1-based number of the item to go on at, param2
    /// the repeat count (-1 for ever).
    Jump,
    /// DO_LAND_START: where a landing sequence begins.
    LandStart,
    /// Carried to the autopilot as planned (DO and CONDITION items).
    PassThrough,
    /// A command this build does not know.
    Unknown,
}

/// The kind of item `command` makes. Pass-through commands are those both
/// the autopilots' mission storage carries and the project has seen stored
/// on real ArduPilot (`sitl/conformance/`), and DO_SET_ROI_WPNEXT_OFFSET,
/// which QGC's structure scan sends PX4 and ArduPilot refuses
/// (`mission::structure`).
pub fn kind_of(command: u16) -> ItemKind {
    use cmd::*;
    match command {
        NAV_TAKEOFF => ItemKind::Navigation(Nav::Takeoff),
        NAV_WAYPOINT => ItemKind::Navigation(Nav::Waypoint),
        NAV_SPLINE_WAYPOINT => ItemKind::Navigation(Nav::SplineWaypoint),
        NAV_LOITER_UNLIM => ItemKind::Navigation(Nav::LoiterUnlimited),
        NAV_LOITER_TURNS => ItemKind::Navigation(Nav::LoiterTurns),
        NAV_LOITER_TIME => ItemKind::Navigation(Nav::LoiterTime),
        NAV_LOITER_TO_ALT => ItemKind::Navigation(Nav::LoiterToAlt),
        NAV_LAND => ItemKind::Navigation(Nav::Land),
        NAV_VTOL_TAKEOFF => ItemKind::Navigation(Nav::VtolTakeoff),
        NAV_VTOL_LAND => ItemKind::Navigation(Nav::VtolLand),
        NAV_RETURN_TO_LAUNCH => ItemKind::Navigation(Nav::ReturnToLaunch),
        NAV_DELAY => ItemKind::Navigation(Nav::Delay),
        DO_JUMP => ItemKind::Jump,
        DO_LAND_START => ItemKind::LandStart,
        CONDITION_DELAY
        | CONDITION_DISTANCE
        | CONDITION_YAW
        | DO_CHANGE_SPEED
        | DO_SET_HOME
        | DO_SET_RELAY
        | DO_REPEAT_RELAY
        | DO_SET_SERVO
        | DO_REPEAT_SERVO
        | DO_SET_ROI_LOCATION
        | DO_SET_ROI_WPNEXT_OFFSET
        | DO_SET_ROI_NONE
        | DO_SET_ROI
        | DO_DIGICAM_CONFIGURE
        | DO_DIGICAM_CONTROL
        | DO_MOUNT_CONTROL
        | DO_SET_CAM_TRIGG_DIST
        | DO_FENCE_ENABLE
        | DO_PARACHUTE
        | DO_GRIPPER
        | DO_AUTOTUNE_ENABLE
        | DO_SET_RESUME_REPEAT_DIST
        | DO_SPRAYER
        | DO_GUIDED_LIMITS
        | DO_ENGINE_CONTROL
        | DO_GIMBAL_MANAGER_PITCHYAW
        | IMAGE_START_CAPTURE
        | IMAGE_STOP_CAPTURE
        | VIDEO_START_CAPTURE
        | VIDEO_STOP_CAPTURE
        | DO_VTOL_TRANSITION => ItemKind::PassThrough,
        _ => ItemKind::Unknown,
    }
}

/// The altitude reference of a global frame number, `None` for any other frame.
pub fn alt_frame_of(frame: u8) -> Option<AltFrame> {
    match frame {
        frame::GLOBAL | frame::GLOBAL_INT => Some(AltFrame::Amsl),
        frame::GLOBAL_RELATIVE_ALT | frame::GLOBAL_RELATIVE_ALT_INT => Some(AltFrame::Relative),
        frame::GLOBAL_TERRAIN_ALT | frame::GLOBAL_TERRAIN_ALT_INT => Some(AltFrame::Terrain),
        _ => None,
    }
}

/// The float frame number QGC writes for an altitude reference.
pub fn frame_of(alt: AltFrame) -> u8 {
    match alt {
        AltFrame::Amsl => frame::GLOBAL,
        AltFrame::Relative => frame::GLOBAL_RELATIVE_ALT,
        AltFrame::Terrain => frame::GLOBAL_TERRAIN_ALT,
    }
}

impl MissionItem {
    /// An item with every param zero, autocontinue set.
    pub fn new(command: u16, frame: u8) -> MissionItem {
        MissionItem {
            command,
            frame,
            params: [0.0; 7],
            autocontinue: true,
        }
    }

    /// A positioned item at `location`, params 1–4 given.
    pub fn located(command: u16, p: [f64; 4], location: &Location) -> MissionItem {
        MissionItem {
            command,
            frame: frame_of(location.frame),
            params: [
                p[0],
                p[1],
                p[2],
                p[3],
                location.lat_deg,
                location.lon_deg,
                location.alt_m,
            ],
            autocontinue: true,
        }
    }

    pub fn kind(&self) -> ItemKind {
        kind_of(self.command)
    }

    pub fn nav(&self) -> Option<Nav> {
        match self.kind() {
            ItemKind::Navigation(n) => Some(n),
            _ => None,
        }
    }

    /// Whether the vehicle flies to (or waits at) this item, rather than
    /// running it on the way.
    pub fn is_navigation(&self) -> bool {
        self.nav().is_some()
    }

    /// Whether params 5–7 are a position for this command.
    pub fn has_position(&self) -> bool {
        match self.kind() {
            ItemKind::Navigation(Nav::ReturnToLaunch | Nav::Delay) => false,
            ItemKind::Navigation(_) => true,
            ItemKind::PassThrough => matches!(
                self.command,
                cmd::DO_SET_HOME | cmd::DO_SET_ROI | cmd::DO_SET_ROI_LOCATION
            ),
            ItemKind::LandStart | ItemKind::Jump | ItemKind::Unknown => false,
        }
    }

    /// Whether the position is unset (lat and lon both 0 or null): take-off
    /// and landing items mean "here".
    pub fn position_unset(&self) -> bool {
        let unset = |x: f64| x.is_nan() || x == 0.0;
        unset(self.params[4]) && unset(self.params[5])
    }

    /// The item's position, when it has one in a global frame.
    pub fn location(&self) -> Option<Location> {
        if !self.has_position() || self.position_unset() {
            return None;
        }
        Some(Location::new(
            self.params[4],
            self.params[5],
            self.params[6],
            alt_frame_of(self.frame)?,
        ))
    }

    /// The loiter radius in metres (param 3, or param 2 for LOITER_TO_ALT);
    /// the sign is the direction, 0 the autopilot's default.
    pub fn loiter_radius_m(&self) -> Option<f64> {
        match self.nav()? {
            Nav::LoiterUnlimited | Nav::LoiterTurns => Some(self.params[2]),
            Nav::LoiterToAlt => Some(self.params[1]),
            Nav::LoiterTime => Some(self.params[2]),
            _ => None,
        }
    }

    /// Whether a planned mission counts this item among its waypoints: a
    /// navigation item with a position, other than a take-off. A planned
    /// mission's waypoints are these items, in order (`model::waypoints_of`).
    pub fn is_waypoint(&self) -> bool {
        self.location().is_some()
            && !matches!(self.nav(), None | Some(Nav::Takeoff | Nav::VtolTakeoff))
    }

    /// A DO_JUMP's target as a 0-based item index (param1 is the 1-based
    /// item number), if this is one with a usable target.
    pub fn jump_target(&self) -> Option<usize> {
        let n = self.params[0];
        (self.command == cmd::DO_JUMP && n.is_finite() && n >= 1.0).then(|| n as usize - 1)
    }

    /// A human name for error messages: `NAV_WAYPOINT (16)`.
    pub fn name(&self) -> String {
        command_name(self.command)
    }
}

/// `NAME (number)` for a command the core knows, else the number.
pub fn command_name(command: u16) -> String {
    use cmd::*;
    let name = match command {
        NAV_WAYPOINT => "NAV_WAYPOINT",
        NAV_LOITER_UNLIM => "NAV_LOITER_UNLIM",
        NAV_LOITER_TURNS => "NAV_LOITER_TURNS",
        NAV_LOITER_TIME => "NAV_LOITER_TIME",
        NAV_RETURN_TO_LAUNCH => "NAV_RETURN_TO_LAUNCH",
        NAV_LAND => "NAV_LAND",
        NAV_TAKEOFF => "NAV_TAKEOFF",
        NAV_LOITER_TO_ALT => "NAV_LOITER_TO_ALT",
        NAV_SPLINE_WAYPOINT => "NAV_SPLINE_WAYPOINT",
        NAV_VTOL_TAKEOFF => "NAV_VTOL_TAKEOFF",
        NAV_VTOL_LAND => "NAV_VTOL_LAND",
        NAV_DELAY => "NAV_DELAY",
        DO_JUMP => "DO_JUMP",
        DO_CHANGE_SPEED => "DO_CHANGE_SPEED",
        DO_LAND_START => "DO_LAND_START",
        DO_SET_ROI => "DO_SET_ROI",
        DO_SET_ROI_WPNEXT_OFFSET => "DO_SET_ROI_WPNEXT_OFFSET",
        _ => return format!("command {command}"),
    };
    format!("{name} ({command})")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_listed_kind_classifies() {
        assert_eq!(kind_of(82), ItemKind::Navigation(Nav::SplineWaypoint));
        assert_eq!(kind_of(201), ItemKind::PassThrough);
        assert_eq!(kind_of(177), ItemKind::Jump);
        assert_eq!(kind_of(189), ItemKind::LandStart);
        assert_eq!(kind_of(31), ItemKind::Navigation(Nav::LoiterToAlt));
        assert_eq!(kind_of(4242), ItemKind::Unknown);
    }

    #[test]
    fn positions_follow_the_command_and_frame() {
        let mut it = MissionItem::new(cmd::NAV_LAND, frame::GLOBAL_RELATIVE_ALT);
        assert_eq!(
            it.location(),
            None,
            "a landing without a position lands here"
        );
        it.params[4] = -35.0;
        it.params[5] = 149.0;
        assert_eq!(
            it.location(),
            Some(Location::new(-35.0, 149.0, 0.0, AltFrame::Relative))
        );
        it.frame = frame::MISSION;
        assert_eq!(it.location(), None);
        let speed = MissionItem::new(cmd::DO_CHANGE_SPEED, frame::MISSION);
        assert!(!speed.has_position());
    }
}
