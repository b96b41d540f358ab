//! Each autopilot's observable quirks in one place: when its estimator, GPS and home become
//! ready after boot, the SYS_STATUS bits it reports, its arming checks and the texts that
//! explain a refusal, its answers to commands it does not take. The rest of the simulated vehicle
//! asks here instead of testing the profile itself. Every value was measured on real SITL (see
//! `sitl/conformance/fixtures/<profile>/recording.json`) unless its comment says otherwise.

use mavlink::dialects::ardupilotmega::{
    GpsFixType, MavAutopilot, MavResult, MavSysStatusSensor as S, MavType,
};

use crate::mode::FlightMode;
use crate::params::Params;
use crate::physics::Limits;
use crate::profile::Profile;

/// Boot-to-ready timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    /// The times measured on real ArduPilot 4.7-dev SITL / PX4 SITL at speedup 1.
    ArduPilot,
    /// Everything ready after 2 s, for tests.
    Fast,
}

impl Timing {
    /// Each start-up stage's time for this firmware (see [`readiness`]).
    pub fn readiness(self, profile: Profile) -> Readiness {
        readiness(self, profile)
    }
}

/// Sim times (seconds after boot) at which the vehicle reaches each stage of its start-up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Readiness {
    /// Nothing goes out before this (PX4 starts its MAVLink module after the others).
    pub first_message_s: f64,
    /// "ArduPilot Ready".
    pub boot_text_s: Option<f64>,
    /// SYS_STATUS shows the GPS present.
    pub gps_present_s: f64,
    /// GPS_RAW_INT leaves NO_GPS for NO_FIX (the receiver is detected).
    pub gps_detected_s: f64,
    /// 3D fix (ArduPilot's SITL GPS reports RTK_FIXED).
    pub gps_fix_s: f64,
    /// GLOBAL_POSITION_INT carries a position; before, lat = lon = 0 and altitudes 0.
    pub position_shown_s: f64,
    /// EKF_STATUS_REPORT leaves UNINITIALIZED (no flags at all until aligned).
    pub ekf_start_s: f64,
    /// Tilt and yaw aligned: constant-position mode.
    pub ekf_aligned_s: f64,
    /// Home known: HOME_POSITION is sent from then on.
    pub home_s: f64,
    /// "EKF3 IMU0 origin set".
    pub origin_s: f64,
    /// SYS_STATUS AHRS enabled and healthy.
    pub ahrs_s: f64,
    /// Pre-arm checks pass in a mode that needs no position.
    pub prearm_s: f64,
    /// The EKF uses GPS ("EKF3 IMU0 is using GPS"): absolute position, arming in position modes.
    pub position_s: f64,
}

impl Readiness {
    /// Every stage no later than `s`, and position readiness exactly at `s` (scenario `ready_after`).
    pub fn ready_at(self, s: f64) -> Readiness {
        let m = |x: f64| x.min(s);
        Readiness {
            first_message_s: m(self.first_message_s),
            boot_text_s: self.boot_text_s.map(m),
            gps_present_s: m(self.gps_present_s),
            gps_detected_s: m(self.gps_detected_s),
            gps_fix_s: m(self.gps_fix_s),
            position_shown_s: m(self.position_shown_s),
            ekf_start_s: m(self.ekf_start_s),
            ekf_aligned_s: m(self.ekf_aligned_s),
            home_s: m(self.home_s),
            origin_s: m(self.origin_s),
            ahrs_s: m(self.ahrs_s),
            prearm_s: m(self.prearm_s),
            position_s: s,
        }
    }
}

pub fn readiness(timing: Timing, profile: Profile) -> Readiness {
    match (timing, profile) {
        (Timing::Fast, _) => Readiness {
            first_message_s: 0.0,
            boot_text_s: profile.is_ardupilot().then_some(0.1),
            gps_present_s: 0.2,
            gps_detected_s: 0.2,
            gps_fix_s: 0.5,
            position_shown_s: 0.5,
            ekf_start_s: 0.3,
            ekf_aligned_s: 0.5,
            home_s: 1.0,
            origin_s: 1.0,
            ahrs_s: 1.5,
            prearm_s: 2.0,
            position_s: 2.0,
        },
        (Timing::ArduPilot, Profile::ArduCopter) => Readiness {
            first_message_s: 0.0,
            boot_text_s: Some(2.4),
            gps_present_s: 9.9,
            gps_detected_s: 9.9,
            gps_fix_s: 10.2,
            position_shown_s: 10.1,
            ekf_start_s: 3.5,
            ekf_aligned_s: 4.8,
            home_s: 20.0,
            origin_s: 20.0,
            ahrs_s: 22.8,
            prearm_s: 23.8,
            position_s: 41.6,
        },
        (Timing::ArduPilot, Profile::ArduPlane) => Readiness {
            first_message_s: 0.7,
            boot_text_s: Some(1.7),
            gps_present_s: 0.0,
            gps_detected_s: 9.4,
            gps_fix_s: 9.4,
            position_shown_s: 4.0,
            ekf_start_s: 11.4,
            ekf_aligned_s: 12.4,
            home_s: 10.1,
            origin_s: 19.5,
            ahrs_s: 21.9,
            prearm_s: 22.9,
            position_s: 20.5,
        },
        (Timing::ArduPilot, Profile::Px4Quad) => Readiness {
            first_message_s: 2.0,
            boot_text_s: None,
            gps_present_s: 4.2,
            gps_detected_s: 2.1,
            gps_fix_s: 2.1,
            position_shown_s: 2.4,
            ekf_start_s: 2.0,
            ekf_aligned_s: 2.0,
            home_s: 3.0,
            origin_s: 3.0,
            ahrs_s: 2.0,
            prearm_s: 6.2,
            position_s: 6.2,
        },
    }
}

/// What the SYS_STATUS model needs to know about the vehicle at one instant.
#[derive(Debug, Clone, Copy)]
pub struct SensorInputs {
    pub time_s: f64,
    pub readiness: Readiness,
    /// A scenario GPS outage is on.
    pub gps_lost: bool,
    pub mode: FlightMode,
    pub armed: bool,
    /// No arming check fails in the current mode.
    pub prearm_ok: bool,
    pub fence_uploaded: bool,
    pub fence_enabled: bool,
    pub fence_breached: bool,
    /// PX4's logger runs from boot until the first disarm, then while armed.
    pub logging: bool,
}

/// Whether a mode runs the altitude and position controllers (their SYS_STATUS bits are then
/// enabled and healthy).
fn position_controlled(profile: Profile, mode: FlightMode) -> bool {
    match profile {
        Profile::ArduCopter => !matches!(mode, FlightMode::Stabilize),
        Profile::ArduPlane => !matches!(mode, FlightMode::Manual | FlightMode::Initialising),
        Profile::Px4Quad => true,
    }
}

/// SYS_STATUS present / enabled / health.
pub fn sys_status(profile: Profile, i: &SensorInputs) -> (S, S, S) {
    let t = i.time_s;
    let r = &i.readiness;
    let controls = S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION;
    let position =
        S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL;
    let gps_present = t >= r.gps_present_s;
    match profile {
        Profile::ArduCopter | Profile::ArduPlane => {
            let plane = profile == Profile::ArduPlane;
            let mut present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | controls
                | position
                | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | S::MAV_SYS_STATUS_SENSOR_RC_RECEIVER
                | S::MAV_SYS_STATUS_AHRS
                | S::MAV_SYS_STATUS_TERRAIN
                | S::MAV_SYS_STATUS_LOGGING
                | S::MAV_SYS_STATUS_SENSOR_BATTERY
                | S::MAV_SYS_STATUS_PREARM_CHECK;
            if plane {
                present |= S::MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE;
            } else {
                present |= S::MAV_SYS_STATUS_SENSOR_PROPULSION | S::MAV_SYS_STATUS_GEOFENCE;
            }
            if plane && i.fence_uploaded {
                present |= S::MAV_SYS_STATUS_GEOFENCE;
            }
            if gps_present {
                present |= S::MAV_SYS_STATUS_SENSOR_GPS;
            }
            let mut enabled = present;
            let mut health = present;
            if plane {
                // Plane reports the fence healthy even without a fence.
                health |= S::MAV_SYS_STATUS_GEOFENCE;
            } else {
                // Copter reports the proximity health bit without a proximity sensor.
                health |= S::MAV_SYS_STATUS_SENSOR_PROXIMITY;
            }
            if !i.fence_enabled {
                enabled.remove(S::MAV_SYS_STATUS_GEOFENCE);
            }
            if i.fence_breached {
                health.remove(S::MAV_SYS_STATUS_GEOFENCE);
            }
            let flying_controls = if plane { controls | position } else { position };
            if !position_controlled(profile, i.mode) {
                enabled.remove(flying_controls);
                health.remove(flying_controls);
            }
            if t < r.ahrs_s {
                enabled.remove(S::MAV_SYS_STATUS_AHRS);
                health.remove(S::MAV_SYS_STATUS_AHRS);
            }
            if i.gps_lost {
                health.remove(S::MAV_SYS_STATUS_SENSOR_GPS);
            }
            if plane {
                // The airspeed sensor calibrates for the first seconds; terrain data never
                // arrives in SITL, yet neither blocks arming.
                if t < r.position_shown_s {
                    health.remove(S::MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE);
                }
                health.remove(S::MAV_SYS_STATUS_TERRAIN);
            }
            if !(i.armed || i.prearm_ok) {
                health.remove(S::MAV_SYS_STATUS_PREARM_CHECK);
            }
            (present, enabled, health)
        }
        Profile::Px4Quad => {
            let mut present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                | S::MAV_SYS_STATUS_SENSOR_BATTERY;
            if i.logging {
                present |= S::MAV_SYS_STATUS_LOGGING;
            }
            if gps_present {
                present |= S::MAV_SYS_STATUS_SENSOR_GPS;
            }
            let enabled = present | S::MAV_SYS_STATUS_SENSOR_RC_RECEIVER;
            // PX4's health word is "no failure known": bits of absent sensors read healthy.
            let mut health = present
                | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | S::MAV_SYS_STATUS_SENSOR_GPS
                | S::MAV_SYS_STATUS_AHRS
                | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | S::MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
                | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | S::MAV_SYS_STATUS_OBSTACLE_AVOIDANCE;
            if t < r.prearm_s {
                health.remove(S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL);
            } else if i.armed || i.prearm_ok {
                health |= S::MAV_SYS_STATUS_PREARM_CHECK;
            }
            if i.gps_lost {
                health.remove(S::MAV_SYS_STATUS_SENSOR_GPS);
            }
            (present, enabled, health)
        }
    }
}

/// GPS_RAW_INT fix type: none before the receiver is found, NO_FIX until the first fix.
pub fn gps_fix_type(profile: Profile, time_s: f64, r: &Readiness, lost: bool) -> GpsFixType {
    if time_s < r.gps_detected_s {
        GpsFixType::GPS_FIX_TYPE_NO_GPS
    } else if time_s < r.gps_fix_s || lost {
        GpsFixType::GPS_FIX_TYPE_NO_FIX
    } else if profile.is_ardupilot() {
        GpsFixType::GPS_FIX_TYPE_RTK_FIXED
    } else {
        GpsFixType::GPS_FIX_TYPE_3D_FIX
    }
}

/// What the arming checks look at.
#[derive(Debug, Clone, Copy)]
pub struct ArmCheck {
    pub time_s: f64,
    pub readiness: Readiness,
    pub mode: FlightMode,
    pub gps_ok: bool,
    /// Mission items after ArduPilot's home slot (all items on PX4).
    pub mission_items: usize,
    pub mission_has_land_start: bool,
    /// ArduPlane RTL_AUTOLAND.
    pub rtl_autoland: f64,
}

/// The texts an arming refusal gives, or `None` when arming is allowed. A refusal's result code
/// is [`arm_refused_result`].
pub fn arm_refusal(profile: Profile, c: &ArmCheck) -> Option<Vec<&'static str>> {
    let t = c.time_s;
    let r = &c.readiness;
    match profile {
        Profile::ArduCopter => {
            if t < r.prearm_s {
                // As measured 5 s after boot.
                return Some(vec![
                    "Arm: Accels inconsistent",
                    "Arm: EKF attitude is bad",
                    "Arm: AHRS: EKF3 still initialising",
                ]);
            }
            if !c.gps_ok {
                return Some(vec!["Arm: GPS 1: Bad fix"]);
            }
            match c.mode {
                FlightMode::Auto if c.mission_items == 0 => {
                    Some(vec!["Arm: Mode requires mission"])
                }
                FlightMode::Auto | FlightMode::Rtl | FlightMode::Land => {
                    Some(vec!["Arm: Mode not armable"])
                }
                FlightMode::Guided | FlightMode::Loiter if t < r.position_s => {
                    Some(vec!["Arm: Need Position Estimate"])
                }
                _ => None,
            }
        }
        Profile::ArduPlane => {
            if t < r.prearm_s || c.mode == FlightMode::Initialising {
                return Some(vec![
                    "Arm: Accels inconsistent",
                    "Arm: AHRS: waiting for home",
                ]);
            }
            if !c.gps_ok {
                return Some(vec!["Arm: GPS 1: Bad fix"]);
            }
            if c.mode == FlightMode::Rtl {
                return Some(vec!["Arm: RTL mode not armable"]);
            }
            if c.mission_has_land_start && c.rtl_autoland == 0.0 {
                return Some(vec!["Arm: DO_LAND_START set and RTL_AUTOLAND disabled"]);
            }
            None
        }
        Profile::Px4Quad => {
            let no_mission = c.mode == FlightMode::Auto && c.mission_items == 0;
            if t < r.position_s || !c.gps_ok || no_mission {
                Some(vec!["Arming denied: Resolve system health failures first"])
            } else {
                None
            }
        }
    }
}

pub fn arm_refused_result(profile: Profile) -> MavResult {
    if profile == Profile::Px4Quad {
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    } else {
        MavResult::MAV_RESULT_FAILED
    }
}

/// The STATUSTEXT a successful arm gives.
pub fn armed_text(profile: Profile) -> Option<&'static str> {
    match profile {
        Profile::ArduCopter => Some("Arming motors"),
        Profile::ArduPlane => None,
        Profile::Px4Quad => Some("Armed by external command"),
    }
}

/// The result of REQUEST_MESSAGE for a message the vehicle cannot send.
pub fn cannot_send_result(profile: Profile) -> MavResult {
    if profile == Profile::Px4Quad {
        MavResult::MAV_RESULT_DENIED
    } else {
        MavResult::MAV_RESULT_FAILED
    }
}

// ----- the mission executor -----

/// Whether completing a DO / CONDITION item sends MISSION_ITEM_REACHED. ArduPilot's
/// `AP_Mission` runs servo, relay, camera and gimbal items itself and verifies them without the
/// vehicle (no REACHED); the vehicle verifies the rest (`verify_command_callback`) and reports
/// each. PX4 reports every item it passes.
pub fn do_item_reports_reached(profile: Profile, cmd: u32) -> bool {
    if profile == Profile::Px4Quad {
        return true;
    }
    !matches!(
        cmd,
        181..=184 | 193 | 202 | 203 | 206 | 208 | 211 | 216..=218 | 531 | 532 | 534 | 1000 | 2000 | 2001 | 2500 | 2501
    )
}

/// Whether a completed NAV item sends MISSION_ITEM_REACHED: ArduPlane's landing never
/// completes (the mission simply stops when it disarms); PX4 does not report its RTL item.
pub fn nav_item_reports_reached(profile: Profile, cmd: u32) -> bool {
    !matches!((profile, cmd), (Profile::Px4Quad, 20))
}

/// ArduPilot's "Mission: N Name" text for an item it starts (`Mission_Command::type()`); the
/// names of items not flown on real SITL follow ArduPilot's source.
pub fn ap_item_name(cmd: u32) -> &'static str {
    match cmd {
        16 => "WP",
        17 => "LoitUnlim",
        18 => "LoitTurns",
        19 => "LoitTime",
        20 => "RTL",
        21 => "Land",
        22 => "Takeoff",
        31 => "LoitAltitude",
        82 => "SplineWP",
        84 => "VTOLTakeoff",
        85 => "VTOLLand",
        93 => "NavDelay",
        112 => "CondDelay",
        114 => "CondDistance",
        115 => "CondYaw",
        177 => "Jump",
        178 => "ChangeSpeed",
        179 => "SetHome",
        181 => "SetRelay",
        183 => "SetServo",
        189 => "LandStart",
        195 | 201 => "SetROI",
        197 => "ROINone",
        203 => "DigiCamCtrl",
        205 => "MountControl",
        206 => "SetCamTrigDst",
        1000 => "GimbalPitchYaw",
        2000 => "ImageStartCapture",
        _ => "Cmd",
    }
}

/// How long a multirotor sits on the ground spooling up after a take-off starts.
pub fn takeoff_spool_s(profile: Profile) -> f64 {
    match profile {
        Profile::ArduCopter => 3.0,
        Profile::Px4Quad => 3.5,
        Profile::ArduPlane => 0.0,
    }
}

// ----- identity, parameters and tunables -----

/// The mode the vehicle boots in.
pub fn boot_mode(profile: Profile) -> FlightMode {
    match profile {
        Profile::ArduCopter => FlightMode::Stabilize,
        Profile::ArduPlane => FlightMode::Initialising,
        Profile::Px4Quad => FlightMode::Loiter,
    }
}

/// STATUSTEXTs at boot (ArduPilot's version banner; PX4 says nothing on this link).
pub fn boot_texts(profile: Profile) -> &'static [&'static str] {
    match profile {
        Profile::ArduCopter => &["ArduCopter V4.7.0-dev (mxd-sitl)", "Frame: QUAD/X"],
        Profile::ArduPlane => &["ArduPlane V4.7.0-dev (mxd-sitl)"],
        Profile::Px4Quad => &[],
    }
}

/// HEARTBEAT type and autopilot, and AUTOPILOT_VERSION's flight_sw_version.
pub fn identity(profile: Profile) -> (MavType, MavAutopilot, u32) {
    match profile {
        Profile::ArduCopter => (
            MavType::MAV_TYPE_QUADROTOR,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            0x0407_00ff,
        ),
        Profile::ArduPlane => (
            MavType::MAV_TYPE_FIXED_WING,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            0x0407_00ff,
        ),
        Profile::Px4Quad => (
            MavType::MAV_TYPE_QUADROTOR,
            MavAutopilot::MAV_AUTOPILOT_PX4,
            0x010f_00ff,
        ),
    }
}

/// The first flyable mission seq: ArduPilot's seq 0 is its home.
pub fn first_mission_seq(profile: Profile) -> u16 {
    u16::from(profile.is_ardupilot())
}

/// Cruise speed in AUTO, m/s.
pub fn cruise_speed_m_s(profile: Profile, p: &Params) -> f64 {
    match profile {
        Profile::ArduCopter => p.get_or("WPNAV_SPEED", 1000.0) / 100.0,
        Profile::ArduPlane => p.get_or("AIRSPEED_CRUISE", 22.0),
        Profile::Px4Quad => p.get_or("MPC_XY_CRUISE", 5.0),
    }
}

/// Waypoint acceptance radius: the item's param2 where the firmware keeps one, else the default.
pub fn wp_radius_m(profile: Profile, p: &Params, item_param2: f32) -> f64 {
    if item_param2 > 0.0 && profile != Profile::Px4Quad {
        return f64::from(item_param2);
    }
    match profile {
        Profile::ArduCopter => p.get_or("WPNAV_RADIUS", 200.0) / 100.0,
        Profile::ArduPlane => p.get_or("WP_RADIUS", 50.0),
        Profile::Px4Quad => p.get_or("NAV_ACC_RAD", 2.0),
    }
}

/// A multirotor's speed limits from its parameters.
pub fn multirotor_limits(profile: Profile, p: &Params, base: Limits) -> Limits {
    let mut lim = base;
    if profile == Profile::ArduCopter {
        lim.climb_m_s = p.get_or("WPNAV_SPEED_UP", 250.0) / 100.0;
        lim.takeoff_climb_m_s = lim.climb_m_s;
        lim.descent_m_s = p.get_or("WPNAV_SPEED_DN", 150.0) / 100.0;
        lim.land_speed_m_s = p.get_or("LAND_SPEED", 50.0) / 100.0;
        lim.accel_m_s2 = p.get_or("WPNAV_ACCEL", 250.0) / 100.0;
    } else {
        // The climbs real PX4 SIH flies in AUTO (about 1 m/s; 1.5 m/s taking off).
        lim.climb_m_s = p.get_or("MPC_Z_V_AUTO_UP", 1.0);
        lim.takeoff_climb_m_s = p.get_or("MPC_TKO_SPEED", 1.5);
        lim.accel_m_s2 = p.get_or("MPC_ACC_HOR", 1.5);
        lim.descent_m_s = p.get_or("MPC_Z_VEL_MAX_DN", 1.5);
        lim.land_speed_m_s = p.get_or("MPC_LAND_SPEED", 0.7);
    }
    lim
}

/// RTL: the altitude above the origin to return at (`home_off` = home above origin) and whether
/// the vehicle circles at the end instead of landing (ArduPlane without an auto-landing).
pub fn rtl_altitude_m(profile: Profile, p: &Params, home_off: f64, alt_now: f64) -> (f64, bool) {
    match profile {
        Profile::ArduCopter => (
            (p.get_or("RTL_ALT", 1500.0) / 100.0 + home_off).max(alt_now),
            false,
        ),
        Profile::Px4Quad => (
            (p.get_or("RTL_RETURN_ALT", 30.0) + home_off).max(alt_now),
            false,
        ),
        Profile::ArduPlane => {
            let a = p.get_or("ALT_HOLD_RTL", 10000.0);
            (
                if a < 0.0 {
                    alt_now
                } else {
                    a / 100.0 + home_off
                },
                true,
            )
        }
    }
}

/// How long RTL hovers above home before descending.
pub fn rtl_loiter_ms(profile: Profile, p: &Params) -> u64 {
    if profile == Profile::ArduCopter {
        p.get_or("RTL_LOIT_TIME", 5000.0) as u64
    } else {
        0
    }
}

/// The land detector: from touchdown to "landed", and from there to the automatic disarm.
pub fn landed_disarm_s(profile: Profile, p: &Params) -> (f64, f64) {
    match profile {
        Profile::ArduCopter => (1.0, 0.3),
        Profile::ArduPlane => (1.0, p.get_or("LAND_DISARMDELAY", 20.0)),
        Profile::Px4Quad => (1.0, p.get_or("COM_DISARM_LAND", 2.0) + 0.5),
    }
}

/// Armed on the ground without taking off: disarm after this long (0: never).
pub fn preflight_disarm_s(profile: Profile, p: &Params) -> f64 {
    match profile {
        Profile::ArduCopter => p.get_or("DISARM_DELAY", 10.0),
        Profile::Px4Quad => p.get_or("COM_DISARM_PRFLT", 10.0),
        Profile::ArduPlane => 0.0,
    }
}

/// The texts of an automatic disarm after landing (and ArduPilot's on the ground).
pub fn auto_disarm_texts(profile: Profile, after_landing: bool) -> &'static [&'static str] {
    match profile {
        Profile::ArduCopter => &["Disarming motors"],
        Profile::ArduPlane => &["Throttle disarmed", "Auto disarmed"],
        Profile::Px4Quad if after_landing => &["Disarmed by landing"],
        Profile::Px4Quad => &[],
    }
}

/// The GCS heartbeat failsafe's timeout when it is enabled (ArduPilot only).
pub fn gcs_failsafe_timeout_s(profile: Profile, p: &Params) -> Option<f64> {
    let enable = match profile {
        Profile::ArduCopter => "FS_GCS_ENABLE",
        Profile::ArduPlane => "FS_GCS_ENABL",
        Profile::Px4Quad => return None,
    };
    (p.get_or(enable, 0.0) != 0.0)
        .then(|| p.get_or("FS_GCS_TIMEOUT", p.get_or("FS_LONG_TIMEOUT", 5.0)))
}

/// How often a disarmed vehicle sends HOME_POSITION on its own, besides the stream. ArduPlane
/// re-sets home from the GPS while disarmed (its one-second loop, once more than 5 s have
/// passed) and sends it each time, unchanged or not: every 6.0 s on live ArduPlane 4.7.
pub fn disarmed_home_resend_ms(profile: Profile) -> Option<u64> {
    (profile == Profile::ArduPlane).then_some(6000)
}

/// The mode a fence breach switches to.
/// The mode a breach selects for the autopilot's fence action (PX4
/// GF_ACTION, ArduPilot FENCE_ACTION); `None` where it only reports.
pub fn fence_breach_mode(profile: Profile, action: u32) -> Option<FlightMode> {
    if profile == Profile::Px4Quad {
        return match action {
            0 | 1 => None,
            3 => Some(FlightMode::Rtl),
            4 | 5 => Some(FlightMode::Land),
            _ => Some(FlightMode::Loiter),
        };
    }
    match action {
        0 => None,
        // ArduCopter's Land; ArduPlane's 2 is also a (held) landing here.
        2 => Some(FlightMode::Land),
        // ArduCopter's Brake (or Land): a hold where it is.
        4 => Some(FlightMode::Loiter),
        _ => Some(FlightMode::Rtl),
    }
}

/// The mode DO_REPOSITION flies in.
pub fn reposition_mode(profile: Profile) -> FlightMode {
    if profile == Profile::Px4Quad {
        FlightMode::Loiter
    } else {
        FlightMode::Guided
    }
}
