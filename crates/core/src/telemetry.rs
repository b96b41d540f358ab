//! The vehicle as the executor sees it: a decoded, autopilot-agnostic
//! snapshot.
//!
//! The MAVLink layer folds HEARTBEAT, GLOBAL_POSITION_INT, SYS_STATUS,
//! EXTENDED_SYS_STATE, GPS_RAW_INT and friends into one `Telemetry` value, so
//! the flight rules read plain fields and never a MAVLink message. Fields the
//! autopilot has not reported yet are `None`, not zero.

use serde::{Deserialize, Serialize};

/// Which flight stack is on the other end of the link.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutopilotKind {
    ArduPilot,
    Px4,
    Other,
}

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
    pub wind: Option<crate::mission::landing::Wind>,
}
