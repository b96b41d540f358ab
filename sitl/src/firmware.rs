//! Each autopilot's observable quirks in one place: when its estimator, GPS and home become
//! ready after boot, the SYS_STATUS bits it reports, its arming checks and the texts that
//! explain a refusal, its answers to commands it does not take. The rest of the simulated vehicle
//! asks here instead of testing the profile itself. Every value was measured on real SITL (see
//! `sitl/conformance/fixtures/<profile>/recording.json`) unless its comment says otherwise.

use mavlink::dialects::ardupilotmega::{GpsFixType, MavResult, MavSysStatusSensor as S};

use crate::config::{Profile, Timing};
use crate::mode::FlightMode;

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

/// Ground-detection delay: from touchdown to the autopilot's own "landed" (EXTENDED_SYS_STATE
/// ON_GROUND), and from there to the automatic disarm.
pub fn land_detect_s(profile: Profile) -> (f64, f64) {
    match profile {
        Profile::ArduCopter => (1.0, 0.3),
        Profile::Px4Quad => (1.0, 2.5),
        Profile::ArduPlane => (1.0, 20.0),
    }
}
