//! The vehicle as the executor sees it: a decoded, autopilot-agnostic
//! snapshot.
//!
//! The MAVLink layer folds HEARTBEAT, GLOBAL_POSITION_INT, SYS_STATUS,
//! EXTENDED_SYS_STATE, GPS_RAW_INT and friends into one `Telemetry` value, so
//! the flight rules read plain fields and never a MAVLink message. Fields the
//! autopilot has not reported yet are `None`, not zero.

use serde::{Deserialize, Serialize};

pub use crate::vocab::AutopilotKind;
use crate::vocab::Wind;

/// The vehicle's flight mode, mapped from the autopilot's custom mode.
///
/// ArduPilot's and PX4's numbering live in the MAVLink crate; `Other` keeps
/// the raw custom mode of a mode the executor has no use for.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightMode {
    /// Copter STABILIZE / plane MANUAL / PX4 MANUAL.
    Manual,
    /// The autopilot is still starting up (plane INITIALISING).
    Initialising,
    /// Externally steered: ArduPilot GUIDED, PX4 OFFBOARD.
    Guided,
    /// PX4 AUTO.TAKEOFF.
    Takeoff,
    /// Mission execution: ArduPilot AUTO, PX4 AUTO.MISSION.
    Auto,
    /// Position hold: ArduPilot LOITER, PX4 AUTO.LOITER (HOLD).
    Loiter,
    /// Return to launch: ArduPilot RTL, PX4 AUTO.RTL.
    Rtl,
    /// Land in place: ArduPilot LAND, PX4 AUTO.LAND.
    Land,
    Other {
        custom_mode: u32,
    },
}

/// ArduCopter's custom modes by number (`ArduCopter/mode.h`), for names.
const COPTER_MODE_NAMES: &[(u32, &str)] = &[
    (0, "STABILIZE"),
    (1, "ACRO"),
    (2, "ALT_HOLD"),
    (3, "AUTO"),
    (4, "GUIDED"),
    (5, "LOITER"),
    (6, "RTL"),
    (7, "CIRCLE"),
    (9, "LAND"),
    (11, "DRIFT"),
    (13, "SPORT"),
    (14, "FLIP"),
    (15, "AUTOTUNE"),
    (16, "POSHOLD"),
    (17, "BRAKE"),
    (18, "THROW"),
    (19, "AVOID_ADSB"),
    (20, "GUIDED_NOGPS"),
    (21, "SMART_RTL"),
    (22, "FLOWHOLD"),
    (23, "FOLLOW"),
    (24, "ZIGZAG"),
    (25, "SYSTEMID"),
    (26, "AUTOROTATE"),
    (27, "AUTO_RTL"),
    (28, "TURTLE"),
];

/// ArduPlane's custom modes by number (`ArduPlane/mode.h`).
const PLANE_MODE_NAMES: &[(u32, &str)] = &[
    (0, "MANUAL"),
    (1, "CIRCLE"),
    (2, "STABILIZE"),
    (3, "TRAINING"),
    (4, "ACRO"),
    (5, "FBWA"),
    (6, "FBWB"),
    (7, "CRUISE"),
    (8, "AUTOTUNE"),
    (10, "AUTO"),
    (11, "RTL"),
    (12, "LOITER"),
    (13, "TAKEOFF"),
    (14, "AVOID_ADSB"),
    (15, "GUIDED"),
    (16, "INITIALISING"),
    (17, "QSTABILIZE"),
    (18, "QHOVER"),
    (19, "QLOITER"),
    (20, "QLAND"),
    (21, "QRTL"),
    (22, "QAUTOTUNE"),
    (23, "QACRO"),
    (24, "THERMAL"),
    (25, "LOITER_ALT_QLAND"),
    (26, "AUTOLAND"),
];

/// PX4's main modes (custom_mode byte 2) and AUTO's sub modes (byte 3), as
/// QGroundControl names them.
const PX4_MAIN_NAMES: &[(u32, &str)] = &[
    (1, "MANUAL"),
    (2, "ALTITUDE"),
    (3, "POSITION"),
    (5, "ACRO"),
    (6, "OFFBOARD"),
    (7, "STABILIZED"),
];
const PX4_AUTO_NAMES: &[(u32, &str)] = &[
    (1, "READY"),
    (2, "TAKEOFF"),
    (3, "HOLD"),
    (4, "MISSION"),
    (5, "RETURN"),
    (6, "LAND"),
    (8, "FOLLOW ME"),
    (9, "PRECISION LAND"),
    (10, "VTOL TAKEOFF"),
];

fn lookup(table: &[(u32, &'static str)], n: u32) -> Option<&'static str> {
    table.iter().find(|(k, _)| *k == n).map(|(_, name)| *name)
}

impl FlightMode {
    /// The mode as the autopilot's own ground station names it ("BRAKE",
    /// "HOLD", "LOITER"), for alerts; a mode no table knows is said as its
    /// number. `fixed_wing` picks ArduPlane's numbering over ArduCopter's.
    pub fn name(self, autopilot: Option<AutopilotKind>, fixed_wing: bool) -> String {
        let px4 = autopilot == Some(AutopilotKind::Px4);
        let ardupilot = autopilot == Some(AutopilotKind::ArduPilot);
        let named = match self {
            FlightMode::Manual if px4 => "MANUAL",
            FlightMode::Manual if ardupilot && !fixed_wing => "STABILIZE",
            FlightMode::Manual => "MANUAL",
            FlightMode::Initialising => "INITIALISING",
            FlightMode::Guided if px4 => "OFFBOARD",
            FlightMode::Guided => "GUIDED",
            FlightMode::Takeoff => "TAKEOFF",
            FlightMode::Auto if px4 => "MISSION",
            FlightMode::Auto => "AUTO",
            FlightMode::Loiter if px4 => "HOLD",
            FlightMode::Loiter => "LOITER",
            FlightMode::Rtl if px4 => "RETURN",
            FlightMode::Rtl => "RTL",
            FlightMode::Land => "LAND",
            FlightMode::Other { custom_mode } => {
                let known = match autopilot {
                    Some(AutopilotKind::ArduPilot) if fixed_wing => {
                        lookup(PLANE_MODE_NAMES, custom_mode)
                    }
                    Some(AutopilotKind::ArduPilot) => lookup(COPTER_MODE_NAMES, custom_mode),
                    Some(AutopilotKind::Px4) => {
                        let main = (custom_mode >> 16) & 0xff;
                        let sub = (custom_mode >> 24) & 0xff;
                        if main == 4 {
                            lookup(PX4_AUTO_NAMES, sub)
                        } else {
                            lookup(PX4_MAIN_NAMES, main)
                        }
                    }
                    _ => None,
                };
                return match known {
                    Some(name) => name.to_string(),
                    None if px4 => format!("custom mode {custom_mode:#010x}"),
                    None => format!("custom mode {custom_mode}"),
                };
            }
        };
        named.to_string()
    }
}

/// EXTENDED_SYS_STATE.landed_state.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LandedState {
    #[default]
    Unknown,
    OnGround,
    InAir,
    Takeoff,
    Landing,
}

/// GPS_RAW_INT.fix_type, collapsed to what the BIT cares about.
#[derive(
    Copy, Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum GpsFixType {
    #[default]
    NoFix,
    Fix2d,
    Fix3d,
    Dgps,
    RtkFloat,
    RtkFixed,
}

#[derive(Copy, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GpsStatus {
    pub fix: GpsFixType,
    pub satellites_visible: u8,
}

/// A subsystem the autopilot reports on in SYS_STATUS, one per
/// MAV_SYS_STATUS_SENSOR bit (the second gyro, accel and mag fold into the
/// first). The EKF is ArduPilot's AHRS bit, also held unhealthy by the link
/// until EKF_STATUS_REPORT shows an absolute position.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sensor {
    Gyro,
    Accel,
    Mag,
    Baro,
    /// Differential pressure: the airspeed sensor.
    Airspeed,
    Gps,
    OpticalFlow,
    VisionPosition,
    LaserPosition,
    ExternalGroundTruth,
    AngularRateControl,
    AttitudeStabilization,
    YawPosition,
    AltitudeControl,
    PositionControl,
    Motors,
    RcReceiver,
    Geofence,
    Ekf,
    /// Terrain data: ArduPlane reports it unhealthy when it has none, and
    /// arms anyway.
    Terrain,
    ReverseMotor,
    Logging,
    Battery,
    Proximity,
    Satcom,
    PreArm,
    ObstacleAvoidance,
    Propulsion,
    /// A bit this dialect does not name.
    Unknown {
        bit: u8,
    },
}

impl Sensor {
    /// The name operators see in alerts and the BIT (the serde name).
    pub fn name(self) -> std::borrow::Cow<'static, str> {
        let name = match self {
            Sensor::Gyro => "gyro",
            Sensor::Accel => "accel",
            Sensor::Mag => "mag",
            Sensor::Baro => "baro",
            Sensor::Airspeed => "airspeed",
            Sensor::Gps => "gps",
            Sensor::OpticalFlow => "optical_flow",
            Sensor::VisionPosition => "vision_position",
            Sensor::LaserPosition => "laser_position",
            Sensor::ExternalGroundTruth => "external_ground_truth",
            Sensor::AngularRateControl => "angular_rate_control",
            Sensor::AttitudeStabilization => "attitude_stabilization",
            Sensor::YawPosition => "yaw_position",
            Sensor::AltitudeControl => "altitude_control",
            Sensor::PositionControl => "position_control",
            Sensor::Motors => "motors",
            Sensor::RcReceiver => "rc_receiver",
            Sensor::Geofence => "geofence",
            Sensor::Ekf => "ekf",
            Sensor::Terrain => "terrain",
            Sensor::ReverseMotor => "reverse_motor",
            Sensor::Logging => "logging",
            Sensor::Battery => "battery",
            Sensor::Proximity => "proximity",
            Sensor::Satcom => "satcom",
            Sensor::PreArm => "pre_arm",
            Sensor::ObstacleAvoidance => "obstacle_avoidance",
            Sensor::Propulsion => "propulsion",
            Sensor::Unknown { bit } => return format!("unknown_bit_{bit}").into(),
        };
        name.into()
    }

    /// Whether an unhealthy report of this subsystem keeps the vehicle on
    /// the ground. The sensors a flight depends on, the EKF, the battery,
    /// the motors, RC, the autopilot's own fence and its pre-arm verdict
    /// block; data the autopilot itself arms without (terrain, logging,
    /// proximity, ...) is reported and does not.
    pub fn blocks_takeoff(self) -> bool {
        matches!(
            self,
            Sensor::Gyro
                | Sensor::Accel
                | Sensor::Mag
                | Sensor::Baro
                | Sensor::Airspeed
                | Sensor::Gps
                | Sensor::Motors
                | Sensor::RcReceiver
                | Sensor::Geofence
                | Sensor::Ekf
                | Sensor::Battery
                | Sensor::PreArm
                | Sensor::Propulsion
        )
    }
}

/// GLOBAL_POSITION_INT, in SI units.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GlobalPosition {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_amsl_m: f64,
    /// Altitude above home.
    pub alt_rel_m: f64,
    pub vel_north_m_s: f64,
    pub vel_east_m_s: f64,
    pub vel_down_m_s: f64,
    pub heading_deg: Option<f64>,
}

/// ATTITUDE, in radians.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attitude {
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
}

/// Whether the autopilot link is signed (MAVLink 2 signing), as the
/// flight-controller BIT line reports it.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum LinkSigning {
    /// No key configured: frames go and come unsigned, so anything on the
    /// link can speak as the vehicle or as mxd.
    #[default]
    Off,
    /// Every frame taken from the autopilot carried a valid signature.
    Signed,
    /// Signing is on and the autopilot's frames arrive unsigned: all refused.
    AutopilotUnsigned,
}

/// The latest known state of the vehicle.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    pub position: Option<GlobalPosition>,
    pub attitude: Option<Attitude>,
    pub mode: Option<FlightMode>,
    pub armed: bool,
    pub landed: LandedState,
    pub battery_remaining_pct: Option<f64>,
    pub battery_voltage_v: Option<f64>,
    pub gps: Option<GpsStatus>,
    /// Subsystems SYS_STATUS reports present and enabled but not healthy,
    /// sorted, each once.
    pub unhealthy_sensors: Vec<Sensor>,
    /// False until the first SYS_STATUS arrives.
    pub sys_status_seen: bool,
    /// Plan index of MISSION_CURRENT (home already subtracted on ArduPilot).
    pub mission_current: Option<u16>,
    pub airspeed_m_s: Option<f64>,
    pub groundspeed_m_s: Option<f64>,
    pub climb_m_s: Option<f64>,
    /// GPS time (SYSTEM_TIME.time_unix_usec / 1000) for the wall-clock BIT item.
    pub gps_time_unix_ms: Option<u64>,
    /// The autopilot's wind estimate (ArduPilot's WIND), meaningful once
    /// the vehicle has flown a while.
    pub wind: Option<Wind>,
    /// Set by the link, not by any message.
    #[serde(default)]
    pub link_signing: LinkSigning,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_are_named_as_each_autopilot_names_them() {
        let ap = Some(AutopilotKind::ArduPilot);
        let px4 = Some(AutopilotKind::Px4);
        let other = |custom_mode| FlightMode::Other { custom_mode };
        assert_eq!(other(17).name(ap, false), "BRAKE");
        assert_eq!(other(16).name(ap, false), "POSHOLD");
        assert_eq!(other(5).name(ap, true), "FBWA");
        assert_eq!(FlightMode::Loiter.name(ap, false), "LOITER");
        assert_eq!(FlightMode::Manual.name(ap, false), "STABILIZE");
        assert_eq!(FlightMode::Manual.name(ap, true), "MANUAL");
        assert_eq!(FlightMode::Loiter.name(px4, false), "HOLD");
        assert_eq!(FlightMode::Rtl.name(px4, false), "RETURN");
        assert_eq!(other(0x0003_0000).name(px4, false), "POSITION");
        assert_eq!(other(0x0804_0000).name(px4, false), "FOLLOW ME");
        assert_eq!(other(99).name(ap, false), "custom mode 99");
        assert_eq!(other(17).name(None, false), "custom mode 17");
        assert_eq!(
            other(0x0c04_0000).name(px4, false),
            "custom mode 0x0c040000"
        );
    }
}
