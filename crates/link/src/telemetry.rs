//! Telemetry: asking for the streams and folding them into `Telemetry`.
//!
//! ArduPilot sends nothing on a fresh port until asked, and only sends
//! EXTENDED_SYS_STATE via MAV_CMD_SET_MESSAGE_INTERVAL, so the link requests
//! every stream it needs and asks again when one does not show up. Incoming
//! messages are folded into the autopilot-agnostic `Telemetry` snapshot
//! (units converted, "unknown" sentinels turned into `None`, wire seqs turned
//! into plan indices) and into discrete events: a waypoint reached once per
//! item even though PX4 repeats the last one, and every STATUSTEXT.
//!
//! The geofence check runs on GLOBAL_POSITION_INT, so its period bounds how
//! late mxd sees a crossing. While the vehicle is armed the link asks for as
//! much of it as the carrier takes ([`armed_position_rate_hz`]: 50 Hz on
//! UDP/TCP and on a serial link of 80 000 baud or more, a quarter of a slower
//! link's bytes), and for the ground rate (10 Hz) again once it disarms.

use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{
    EKF_STATUS_REPORT_DATA, EkfStatusFlags, GLOBAL_POSITION_INT_DATA, GpsFixType as WireFix,
    HOME_POSITION_DATA, MavCmd, MavLandedState, MavMessage, MavModeFlag, MavSeverity,
    MavSysStatusSensor, SYS_STATUS_DATA, WIND_DATA,
};
use mxd_core::mission::landing::Wind;
use mxd_core::position::{AltFrame, Location};
use mxd_core::telemetry::{
    Attitude, AutopilotKind, GlobalPosition, GpsFixType, GpsStatus, LandedState, Sensor, Telemetry,
};
use mxd_core::time::MonoTime;

use crate::command::OutgoingCommand;
use crate::identity::{AUTOPILOT_COMPONENT_ID, VehicleIdentity};
use crate::mission::SeqMap;
use crate::modes::{VehicleClass, decode_mode};

/// STATUSTEXT severity (MAV_SEVERITY).
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Severity {
    Emergency,
    Alert,
    Critical,
    Error,
    Warning,
    Notice,
    Info,
    Debug,
}

impl From<MavSeverity> for Severity {
    fn from(s: MavSeverity) -> Severity {
        match s {
            MavSeverity::MAV_SEVERITY_EMERGENCY => Severity::Emergency,
            MavSeverity::MAV_SEVERITY_ALERT => Severity::Alert,
            MavSeverity::MAV_SEVERITY_CRITICAL => Severity::Critical,
            MavSeverity::MAV_SEVERITY_ERROR => Severity::Error,
            MavSeverity::MAV_SEVERITY_WARNING => Severity::Warning,
            MavSeverity::MAV_SEVERITY_NOTICE => Severity::Notice,
            MavSeverity::MAV_SEVERITY_INFO => Severity::Info,
            MavSeverity::MAV_SEVERITY_DEBUG => Severity::Debug,
        }
    }
}

/// Something that happened on the link, for the actor to forward.
#[derive(Clone, Debug, PartialEq)]
pub enum LinkEvent {
    /// The autopilot's heartbeat arrived (first time, after a loss, or with a new identity).
    Up {
        autopilot: AutopilotKind,
        vehicle: VehicleClass,
        sysid: u8,
    },
    /// No autopilot heartbeat within the timeout.
    Lost,
    /// MISSION_ITEM_REACHED, as a plan index, once per item.
    WaypointReached {
        plan_index: u16,
    },
    StatusText {
        severity: Severity,
        text: String,
    },
    /// Something that claimed to be the autopilot was refused: a datagram
    /// from another address than the pinned peer, a heartbeat from another
    /// vehicle than the locked one, or an unsigned or badly signed frame
    /// once signing is on. Said once per source; the counts are in
    /// `LinkStats`.
    Refused {
        what: String,
    },
}

/// One requested stream.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct StreamRate {
    pub message_id: u32,
    pub rate_hz: f64,
    /// The rate while the vehicle is armed, if different.
    pub armed_rate_hz: Option<f64>,
    /// Asked for only from this autopilot; `None`: from every one.
    pub only_from: Option<AutopilotKind>,
}

impl StreamRate {
    /// The rate to ask for with the vehicle armed or not.
    pub fn rate_for(&self, armed: bool) -> f64 {
        match self.armed_rate_hz {
            Some(hz) if armed => hz,
            _ => self.rate_hz,
        }
    }
}

/// What carries the link, as far as its bandwidth goes.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Carrier {
    /// UDP, TCP or in memory: more than any stream set needs.
    Network,
    /// A serial line at this baud rate (8N1: ten bits a byte).
    Serial { baud: u32 },
}

impl Carrier {
    pub fn of(spec: &crate::conn::ConnectionSpec) -> Carrier {
        match spec {
            crate::conn::ConnectionSpec::Serial { baud, .. } => Carrier::Serial { baud: *baud },
            _ => Carrier::Network,
        }
    }
}

/// The most GLOBAL_POSITION_INT mxd asks for: ArduCopter checks its own
/// fence at 25 Hz, and the simulated vehicle and ArduPilot's SITL step at
/// 50 Hz or faster.
pub const MAX_POSITION_RATE_HZ: f64 = 50.0;

/// Bytes of one GLOBAL_POSITION_INT frame on the wire (MAVLink 2, unsigned,
/// 28-byte payload).
const POSITION_FRAME_BYTES: f64 = 40.0;

/// The GLOBAL_POSITION_INT rate while armed: [`MAX_POSITION_RATE_HZ`] on a
/// network, and on a serial line at most a quarter of its bytes (the rest
/// stays for the other streams, commands and a mission upload in flight):
/// 50 Hz from 80 000 baud (115 200 and up), 36 Hz at 57 600, 12 Hz at 19 200;
/// never below the ground rate.
pub fn armed_position_rate_hz(carrier: Carrier, ground_rate_hz: f64) -> f64 {
    let cap = match carrier {
        Carrier::Network => MAX_POSITION_RATE_HZ,
        Carrier::Serial { baud } => {
            let bytes_per_s = f64::from(baud) / 10.0;
            (bytes_per_s / 4.0 / POSITION_FRAME_BYTES)
                .floor()
                .min(MAX_POSITION_RATE_HZ)
        }
    };
    cap.max(ground_rate_hz)
}

/// The default stream set and rates.
pub fn default_streams() -> Vec<StreamRate> {
    use mavlink::MessageData;
    use mavlink::dialects::ardupilotmega::{
        ATTITUDE_DATA, BATTERY_STATUS_DATA, EKF_STATUS_REPORT_DATA, EXTENDED_SYS_STATE_DATA,
        GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, HOME_POSITION_DATA, MISSION_CURRENT_DATA,
        SYS_STATUS_DATA, SYSTEM_TIME_DATA, VFR_HUD_DATA, WIND_DATA,
    };
    let s = |message_id: u32, rate_hz: f64| StreamRate {
        message_id,
        rate_hz,
        armed_rate_hz: None,
        only_from: None,
    };
    vec![
        StreamRate {
            armed_rate_hz: Some(armed_position_rate_hz(Carrier::Network, 10.0)),
            ..s(GLOBAL_POSITION_INT_DATA::ID, 10.0)
        },
        s(ATTITUDE_DATA::ID, 10.0),
        s(SYS_STATUS_DATA::ID, 2.0),
        s(BATTERY_STATUS_DATA::ID, 1.0),
        s(GPS_RAW_INT_DATA::ID, 2.0),
        s(VFR_HUD_DATA::ID, 4.0),
        s(EXTENDED_SYS_STATE_DATA::ID, 2.0),
        s(MISSION_CURRENT_DATA::ID, 2.0),
        s(HOME_POSITION_DATA::ID, 0.5),
        s(SYSTEM_TIME_DATA::ID, 1.0),
        // Whether the EKF has an absolute position yet. PX4 answers a
        // request for it with UNSUPPORTED: ArduPilot only.
        StreamRate {
            only_from: Some(AutopilotKind::ArduPilot),
            ..s(EKF_STATUS_REPORT_DATA::ID, 1.0)
        },
        // The wind a plane's landing is turned into; ArduPilot's dialect.
        StreamRate {
            only_from: Some(AutopilotKind::ArduPilot),
            ..s(WIND_DATA::ID, 1.0)
        },
    ]
}

/// The SET_MESSAGE_INTERVAL command for a stream at `rate_hz`.
pub fn interval_command(stream: &StreamRate, rate_hz: f64) -> OutgoingCommand {
    let interval_us = if rate_hz > 0.0 {
        (1e6 / rate_hz) as f32
    } else {
        -1.0
    };
    OutgoingCommand::long(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [stream.message_id as f32, interval_us, 0., 0., 0., 0., 0.],
    )
}

#[derive(Copy, Clone, Debug, PartialEq)]
pub struct StreamConfig {
    pub streams_check_interval: Duration,
    /// Re-requests per stream per link-up before giving up on it.
    pub max_rerequests: u8,
}

impl Default for StreamConfig {
    fn default() -> StreamConfig {
        StreamConfig {
            streams_check_interval: Duration::from_secs(5),
            max_rerequests: 5,
        }
    }
}

/// Requests streams and re-requests the ones that do not show up.
#[derive(Debug)]
pub struct StreamRequester {
    streams: Vec<StreamRate>,
    config: StreamConfig,
    last_seen: Vec<Option<MonoTime>>,
    rerequests: Vec<u8>,
    /// Streams this autopilot is asked for (see `StreamRate::only_from`).
    active: Vec<bool>,
    next_check: Option<MonoTime>,
    /// The vehicle was armed at the last look: the rates asked for are the armed ones.
    armed: bool,
    up: bool,
}

impl StreamRequester {
    pub fn new(streams: Vec<StreamRate>, config: StreamConfig) -> StreamRequester {
        let n = streams.len();
        StreamRequester {
            streams,
            config,
            last_seen: vec![None; n],
            rerequests: vec![0; n],
            active: vec![true; n],
            next_check: None,
            armed: false,
            up: false,
        }
    }

    /// The rate asked for now for a message id, if it is a stream this autopilot is asked for.
    pub fn rate_hz(&self, message_id: u32) -> Option<f64> {
        self.streams
            .iter()
            .zip(&self.active)
            .find(|(s, active)| s.message_id == message_id && **active)
            .map(|(s, _)| s.rate_for(self.armed))
    }

    /// The vehicle's armed state as the latest HEARTBEAT says: on a change,
    /// the requests for the streams whose rate depends on it.
    pub fn on_armed(&mut self, armed: bool) -> Vec<OutgoingCommand> {
        if armed == self.armed {
            return Vec::new();
        }
        self.armed = armed;
        if !self.up {
            return Vec::new();
        }
        let mut out = Vec::new();
        for (i, s) in self.streams.iter().enumerate() {
            if self.active[i] && s.armed_rate_hz.is_some_and(|hz| hz != s.rate_hz) {
                out.push(interval_command(s, s.rate_for(armed)));
            }
        }
        out
    }

    /// All requests for this autopilot, on (re)connection.
    pub fn on_link_up(&mut self, now: MonoTime, autopilot: AutopilotKind) -> Vec<OutgoingCommand> {
        self.rerequests.iter_mut().for_each(|r| *r = 0);
        self.up = true;
        self.next_check = Some(now + self.config.streams_check_interval);
        for (active, s) in self.active.iter_mut().zip(&self.streams) {
            *active = s.only_from.is_none_or(|only| only == autopilot);
        }
        self.streams
            .iter()
            .zip(&self.active)
            .filter(|(_, active)| **active)
            .map(|(s, _)| interval_command(s, s.rate_for(self.armed)))
            .collect()
    }

    pub fn on_link_lost(&mut self) {
        self.up = false;
        self.next_check = None;
    }

    pub fn on_message(&mut self, message_id: u32, now: MonoTime) {
        if let Some(i) = self.streams.iter().position(|s| s.message_id == message_id) {
            self.last_seen[i] = Some(now);
        }
    }

    pub fn deadline(&self) -> Option<MonoTime> {
        self.next_check
    }

    /// Re-requests for streams silent for more than three periods (at least the check interval).
    pub fn tick(&mut self, now: MonoTime) -> Vec<OutgoingCommand> {
        let Some(at) = self.next_check else {
            return Vec::new();
        };
        if now < at {
            return Vec::new();
        }
        self.next_check = Some(now + self.config.streams_check_interval);
        let mut out = Vec::new();
        for (i, s) in self.streams.iter().enumerate() {
            let rate_hz = s.rate_for(self.armed);
            if rate_hz <= 0.0 || !self.active[i] {
                continue;
            }
            let allowed =
                Duration::from_secs_f64(3.0 / rate_hz).max(self.config.streams_check_interval);
            let silent = self.last_seen[i].is_none_or(|t| now.saturating_since(t) > allowed);
            if silent && self.rerequests[i] < self.config.max_rerequests {
                self.rerequests[i] += 1;
                out.push(interval_command(s, rate_hz));
            }
        }
        out
    }
}

/// The subsystem of each MAV_SYS_STATUS_SENSOR bit, by bit number.
fn sensor_of_bit(bit: u8) -> Sensor {
    match bit {
        0 | 17 => Sensor::Gyro,
        1 | 18 => Sensor::Accel,
        2 | 19 => Sensor::Mag,
        3 => Sensor::Baro,
        4 => Sensor::Airspeed,
        5 => Sensor::Gps,
        6 => Sensor::OpticalFlow,
        7 => Sensor::VisionPosition,
        8 => Sensor::LaserPosition,
        9 => Sensor::ExternalGroundTruth,
        10 => Sensor::AngularRateControl,
        11 => Sensor::AttitudeStabilization,
        12 => Sensor::YawPosition,
        13 => Sensor::AltitudeControl,
        14 => Sensor::PositionControl,
        15 => Sensor::Motors,
        16 => Sensor::RcReceiver,
        20 => Sensor::Geofence,
        21 => Sensor::Ekf,
        22 => Sensor::Terrain,
        23 => Sensor::ReverseMotor,
        24 => Sensor::Logging,
        25 => Sensor::Battery,
        26 => Sensor::Proximity,
        27 => Sensor::Satcom,
        28 => Sensor::PreArm,
        29 => Sensor::ObstacleAvoidance,
        30 => Sensor::Propulsion,
        bit => Sensor::Unknown { bit },
    }
}

/// Subsystems present, enabled and not healthy, sorted, each once. Bit 31
/// (EXTENSION_USED) says SYS_STATUS has a second word, not a sensor.
pub fn unhealthy_sensors(
    present: MavSysStatusSensor,
    enabled: MavSysStatusSensor,
    health: MavSysStatusSensor,
) -> Vec<Sensor> {
    let bad = (present & enabled & !health).bits();
    let mut out: Vec<Sensor> = (0..31u8)
        .filter(|bit| bad & (1 << bit) != 0)
        .map(sensor_of_bit)
        .collect();
    out.sort();
    out.dedup();
    out
}

fn fix_type(t: WireFix) -> GpsFixType {
    match t {
        WireFix::GPS_FIX_TYPE_NO_GPS | WireFix::GPS_FIX_TYPE_NO_FIX => GpsFixType::NoFix,
        WireFix::GPS_FIX_TYPE_2D_FIX => GpsFixType::Fix2d,
        WireFix::GPS_FIX_TYPE_3D_FIX | WireFix::GPS_FIX_TYPE_STATIC | WireFix::GPS_FIX_TYPE_PPP => {
            GpsFixType::Fix3d
        }
        WireFix::GPS_FIX_TYPE_DGPS => GpsFixType::Dgps,
        WireFix::GPS_FIX_TYPE_RTK_FLOAT => GpsFixType::RtkFloat,
        WireFix::GPS_FIX_TYPE_RTK_FIXED => GpsFixType::RtkFixed,
    }
}

fn landed(s: MavLandedState) -> LandedState {
    match s {
        MavLandedState::MAV_LANDED_STATE_UNDEFINED => LandedState::Unknown,
        MavLandedState::MAV_LANDED_STATE_ON_GROUND => LandedState::OnGround,
        MavLandedState::MAV_LANDED_STATE_IN_AIR => LandedState::InAir,
        MavLandedState::MAV_LANDED_STATE_TAKEOFF => LandedState::Takeoff,
        MavLandedState::MAV_LANDED_STATE_LANDING => LandedState::Landing,
    }
}

pub fn statustext_string(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).trim().to_string()
}

/// Folds the vehicle's messages into `Telemetry` and events.
#[derive(Debug, Default)]
pub struct TelemetryFolder {
    telemetry: Telemetry,
    vehicle: Option<VehicleIdentity>,
    home: Option<Location>,
    last_reached: Option<u16>,
    /// Sensors SYS_STATUS reports unhealthy, before the EKF report is merged in.
    sys_status_unhealthy: Vec<Sensor>,
    /// From EKF_STATUS_REPORT: the EKF has an absolute horizontal position.
    /// ArduPilot's SYS_STATUS calls the AHRS healthy well before that, and a
    /// copter refuses to arm in GUIDED ("Need Position Estimate") until it.
    ekf_absolute_position: Option<bool>,
    /// The EKF has had an absolute position at least once. Before that
    /// ArduPilot sends positions relative to an origin it does not have
    /// (lat/lon at or near 0, 0).
    ekf_had_absolute_position: bool,
}

/// Within this many degrees of (0, 0) a position is taken for an estimate
/// without an origin: ArduPilot reports a few metres off Null Island
/// before its EKF has one.
const NULL_ISLAND_DEG: f64 = 1e-3;

/// Whether a reported lat/lon (1e-7 degrees) is a position on Earth rather
/// than an estimate waiting for its origin.
fn on_earth(lat_e7: i32, lon_e7: i32) -> bool {
    (f64::from(lat_e7) / 1e7).abs() >= NULL_ISLAND_DEG
        || (f64::from(lon_e7) / 1e7).abs() >= NULL_ISLAND_DEG
}

/// Where the wind comes from, degrees (ArduPilot sends -180..180); `None`
/// for a reading that is not a wind.
fn wind(w: &WIND_DATA) -> Option<Wind> {
    let (from_deg, speed_m_s) = (f64::from(w.direction), f64::from(w.speed));
    (from_deg.is_finite() && speed_m_s.is_finite() && speed_m_s >= 0.0).then(|| Wind {
        from_deg: from_deg.rem_euclid(360.0),
        speed_m_s,
    })
}

impl TelemetryFolder {
    fn merge_unhealthy(&mut self) {
        let mut unhealthy = self.sys_status_unhealthy.clone();
        // ArduPilot streams EKF_STATUS_REPORT only once asked, and the request can be lost:
        // until a report shows an absolute position, its EKF is held unhealthy, or the gate
        // would pass on SYS_STATUS, well before a copter can arm in GUIDED. PX4 sends none.
        let ekf_without_position = match self.ekf_absolute_position {
            Some(absolute) => !absolute,
            None => self
                .vehicle
                .is_some_and(|v| v.autopilot == AutopilotKind::ArduPilot),
        };
        if ekf_without_position && !unhealthy.contains(&Sensor::Ekf) {
            unhealthy.push(Sensor::Ekf);
        }
        self.telemetry.unhealthy_sensors = unhealthy;
    }

    pub fn new() -> TelemetryFolder {
        TelemetryFolder::default()
    }

    /// Whether the EKF (if it reports at all) has ever had an absolute position.
    fn ekf_origin_known(&self) -> bool {
        self.ekf_absolute_position.is_none() || self.ekf_had_absolute_position
    }

    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    /// HOME_POSITION, AMSL.
    pub fn home(&self) -> Option<Location> {
        self.home
    }

    /// Whether the link's frames are signed; returns whether that changed.
    pub fn set_signing(&mut self, signing: mxd_core::telemetry::LinkSigning) -> bool {
        let changed = self.telemetry.link_signing != signing;
        self.telemetry.link_signing = signing;
        changed
    }

    pub fn set_vehicle(&mut self, vehicle: Option<VehicleIdentity>) {
        self.vehicle = vehicle;
    }

    /// A new mission was uploaded: the same index may be reached again.
    pub fn on_mission_replaced(&mut self) {
        self.last_reached = None;
    }

    fn seq_map(&self) -> SeqMap {
        SeqMap::for_autopilot(self.vehicle.map_or(AutopilotKind::Other, |v| v.autopilot))
    }

    /// Folds one message; returns whether the snapshot changed and any event.
    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> (bool, Option<LinkEvent>) {
        let Some(vehicle) = self.vehicle else {
            return (false, None);
        };
        if header.system_id != u32::from(vehicle.system_id) {
            return (false, None);
        }
        if let MavMessage::STATUSTEXT(st) = msg {
            let text = statustext_string(st.text.as_slice());
            return (
                false,
                Some(LinkEvent::StatusText {
                    severity: st.severity.into(),
                    text,
                }),
            );
        }
        if header.component_id != AUTOPILOT_COMPONENT_ID {
            return (false, None);
        }
        let t = &mut self.telemetry;
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                t.mode = Some(decode_mode(
                    vehicle.autopilot,
                    vehicle.vehicle,
                    hb.custom_mode,
                ));
                t.armed = hb
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            }
            MavMessage::GLOBAL_POSITION_INT(p) => return (self.fold_position(p), None),
            MavMessage::ATTITUDE(a) => {
                t.attitude = Some(Attitude {
                    roll_rad: f64::from(a.roll),
                    pitch_rad: f64::from(a.pitch),
                    yaw_rad: f64::from(a.yaw),
                });
            }
            MavMessage::EKF_STATUS_REPORT(e) => self.fold_ekf_status(e),
            MavMessage::SYS_STATUS(s) => self.fold_sys_status(s),
            MavMessage::BATTERY_STATUS(b) if b.id == 0 => {
                t.battery_remaining_pct =
                    (b.battery_remaining >= 0).then(|| f64::from(b.battery_remaining));
            }
            MavMessage::GPS_RAW_INT(g) => {
                t.gps = Some(GpsStatus {
                    fix: fix_type(g.fix_type),
                    satellites_visible: if g.satellites_visible == u8::MAX {
                        0
                    } else {
                        g.satellites_visible
                    },
                });
            }
            MavMessage::VFR_HUD(v) => {
                t.airspeed_m_s = Some(f64::from(v.airspeed));
                t.groundspeed_m_s = Some(f64::from(v.groundspeed));
                t.climb_m_s = Some(f64::from(v.climb));
            }
            MavMessage::EXTENDED_SYS_STATE(e) => t.landed = landed(e.landed_state),
            MavMessage::MISSION_CURRENT(m) => self.fold_mission_current(m.seq),
            MavMessage::MISSION_ITEM_REACHED(r) => return (false, self.fold_reached(r.seq)),
            MavMessage::HOME_POSITION(h) => {
                self.fold_home(h);
                return (false, None);
            }
            MavMessage::SYSTEM_TIME(s) => {
                t.gps_time_unix_ms = (s.time_unix_usec > 0).then_some(s.time_unix_usec / 1000);
            }
            MavMessage::WIND(w) => t.wind = wind(w),
            _ => return (false, None),
        }
        (true, None)
    }

    /// GLOBAL_POSITION_INT; returns whether the snapshot changed.
    fn fold_position(&mut self, p: &GLOBAL_POSITION_INT_DATA) -> bool {
        let origin_known = self.ekf_origin_known();
        let t = &mut self.telemetry;
        if !(origin_known && on_earth(p.lat, p.lon)) {
            // An estimate without an origin: no position at all.
            let changed = t.position.is_some();
            t.position = None;
            return changed;
        }
        t.position = Some(GlobalPosition {
            lat_deg: f64::from(p.lat) / 1e7,
            lon_deg: f64::from(p.lon) / 1e7,
            alt_amsl_m: f64::from(p.alt) / 1000.0,
            alt_rel_m: f64::from(p.relative_alt) / 1000.0,
            vel_north_m_s: f64::from(p.vx) / 100.0,
            vel_east_m_s: f64::from(p.vy) / 100.0,
            vel_down_m_s: f64::from(p.vz) / 100.0,
            heading_deg: (p.hdg != u16::MAX).then(|| f64::from(p.hdg) / 100.0),
        });
        true
    }

    fn fold_ekf_status(&mut self, e: &EKF_STATUS_REPORT_DATA) {
        let absolute = e.flags.contains(EkfStatusFlags::EKF_POS_HORIZ_ABS)
            && !e.flags.contains(EkfStatusFlags::EKF_UNINITIALIZED);
        self.ekf_absolute_position = Some(absolute);
        self.ekf_had_absolute_position |= absolute;
        self.merge_unhealthy();
    }

    fn fold_sys_status(&mut self, s: &SYS_STATUS_DATA) {
        self.telemetry.sys_status_seen = true;
        self.sys_status_unhealthy = unhealthy_sensors(
            s.onboard_control_sensors_present,
            s.onboard_control_sensors_enabled,
            s.onboard_control_sensors_health,
        );
        let t = &mut self.telemetry;
        t.battery_remaining_pct =
            (s.battery_remaining >= 0).then(|| f64::from(s.battery_remaining));
        t.battery_voltage_v =
            (s.voltage_battery != u16::MAX).then(|| f64::from(s.voltage_battery) / 1000.0);
        self.merge_unhealthy();
    }

    fn fold_mission_current(&mut self, seq: u16) {
        // PX4 reports seq 65535 while it has no valid mission (for a moment
        // after every upload): no current item, not one past the end.
        let plan = (seq != u16::MAX)
            .then(|| self.seq_map().to_plan(seq))
            .flatten();
        // The vehicle went back to an item already reached (a restart or a jump
        // back): it may be reached again. Staying on it is not going back: PX4
        // reports its last item current while it repeats that item's REACHED.
        if let (Some(p), Some(r)) = (plan, self.last_reached)
            && p <= r
            && self.telemetry.mission_current != plan
        {
            self.last_reached = None;
        }
        self.telemetry.mission_current = plan;
    }

    /// MISSION_ITEM_REACHED, once per item (PX4 repeats it).
    fn fold_reached(&mut self, seq: u16) -> Option<LinkEvent> {
        let plan_index = self.seq_map().to_plan(seq)?;
        if self.last_reached == Some(plan_index) {
            return None;
        }
        self.last_reached = Some(plan_index);
        Some(LinkEvent::WaypointReached { plan_index })
    }

    fn fold_home(&mut self, h: &HOME_POSITION_DATA) {
        if !(self.ekf_origin_known() && on_earth(h.latitude, h.longitude)) {
            return;
        }
        self.home = Some(Location::new(
            f64::from(h.latitude) / 1e7,
            f64::from(h.longitude) / 1e7,
            f64::from(h.altitude) / 1000.0,
            AltFrame::Amsl,
        ));
    }

    /// Home AMSL altitude for PX4 takeoff: HOME_POSITION, else position minus relative altitude.
    pub fn home_amsl_m(&self) -> Option<f64> {
        self.home
            .map(|h| h.alt_m)
            .or_else(|| self.telemetry.position.map(|p| p.alt_amsl_m - p.alt_rel_m))
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::*;

    use super::*;

    fn folder(autopilot: AutopilotKind) -> TelemetryFolder {
        let mut f = TelemetryFolder::new();
        f.set_vehicle(Some(VehicleIdentity {
            system_id: 1,
            component_id: 1,
            autopilot,
            vehicle: VehicleClass::Copter,
        }));
        f
    }

    fn h() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        }
    }

    #[test]
    fn sys_status_unhealthy_sensors_and_unknown_battery() {
        use MavSysStatusSensor as S;
        let mut f = folder(AutopilotKind::ArduPilot);
        let present = S::MAV_SYS_STATUS_SENSOR_GPS
            | S::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S::MAV_SYS_STATUS_AHRS
            | S::MAV_SYS_STATUS_SENSOR_3D_MAG;
        let enabled = S::MAV_SYS_STATUS_SENSOR_GPS
            | S::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S::MAV_SYS_STATUS_AHRS;
        let health = S::MAV_SYS_STATUS_SENSOR_3D_GYRO;
        let msg = MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            onboard_control_sensors_present: present,
            onboard_control_sensors_enabled: enabled,
            onboard_control_sensors_health: health,
            battery_remaining: -1,
            voltage_battery: 12_600,
            ..Default::default()
        });
        assert_eq!(f.on_message(&h(), &msg), (true, None));
        let t = f.telemetry();
        assert!(t.sys_status_seen);
        assert_eq!(
            t.unhealthy_sensors,
            vec![Sensor::Gps, Sensor::Ekf],
            "mag is disabled, so not reported"
        );
        assert_eq!(t.battery_remaining_pct, None);
        assert_eq!(t.battery_voltage_v, Some(12.6));
    }

    /// SYS_STATUS with the AHRS (the EKF's bit) present, enabled and healthy.
    fn ahrs_healthy() -> MavMessage {
        use MavSysStatusSensor as S;
        MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            onboard_control_sensors_present: S::MAV_SYS_STATUS_AHRS,
            onboard_control_sensors_enabled: S::MAV_SYS_STATUS_AHRS,
            onboard_control_sensors_health: S::MAV_SYS_STATUS_AHRS,
            battery_remaining: 100,
            ..Default::default()
        })
    }

    #[test]
    fn ekf_without_absolute_position_keeps_the_ekf_unhealthy() {
        let mut f = folder(AutopilotKind::ArduPilot);
        let all_healthy = ahrs_healthy();
        let ekf = |flags| {
            MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                flags,
                ..Default::default()
            })
        };
        f.on_message(&h(), &all_healthy);
        assert_eq!(
            f.telemetry().unhealthy_sensors,
            vec![Sensor::Ekf],
            "no EKF report yet (its stream request lost on a lossy link): not known good"
        );
        // Aligned, constant-position mode: what ArduPilot reports between the
        // pre-arm bit and the EKF using GPS.
        let const_pos = EkfStatusFlags::EKF_ATTITUDE
            | EkfStatusFlags::EKF_VELOCITY_VERT
            | EkfStatusFlags::EKF_POS_VERT_ABS
            | EkfStatusFlags::EKF_CONST_POS_MODE;
        f.on_message(&h(), &ekf(const_pos));
        assert_eq!(f.telemetry().unhealthy_sensors, vec![Sensor::Ekf]);
        f.on_message(&h(), &all_healthy);
        assert_eq!(
            f.telemetry().unhealthy_sensors,
            vec![Sensor::Ekf],
            "a later SYS_STATUS must not hide the EKF report"
        );
        f.on_message(&h(), &ekf(const_pos | EkfStatusFlags::EKF_POS_HORIZ_ABS));
        assert!(f.telemetry().unhealthy_sensors.is_empty());
    }

    #[test]
    fn a_px4_vehicle_needs_no_ekf_report_to_be_healthy() {
        // PX4 refuses the EKF_STATUS_REPORT stream; its SYS_STATUS health is the whole story.
        let mut f = folder(AutopilotKind::Px4);
        f.on_message(&h(), &ahrs_healthy());
        assert!(f.telemetry().unhealthy_sensors.is_empty());
    }

    #[test]
    fn every_sys_status_bit_has_a_name_and_terrain_is_one() {
        use MavSysStatusSensor as S;
        // What real ArduPlane SITL reports once it is ready to arm.
        let present = S::MAV_SYS_STATUS_TERRAIN | S::MAV_SYS_STATUS_PREARM_CHECK;
        let bad = unhealthy_sensors(present, present, S::MAV_SYS_STATUS_PREARM_CHECK);
        assert_eq!(bad, vec![Sensor::Terrain]);
        let all = MavSysStatusSensor::all();
        let named = unhealthy_sensors(all, all, MavSysStatusSensor::empty());
        assert!(
            !named.iter().any(|s| matches!(s, Sensor::Unknown { .. })),
            "{named:?}"
        );
        assert_eq!(named.len(), 28, "31 bits, gyro/accel/mag counted once");
    }

    #[test]
    fn positions_before_the_ekf_has_an_origin_are_no_position() {
        let mut f = folder(AutopilotKind::ArduPilot);
        let at = |lat, lon| {
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                lat,
                lon,
                alt: 20,
                relative_alt: 20,
                ..Default::default()
            })
        };
        // Real ArduPlane before its fix: a few metres off (0, 0).
        f.on_message(&h(), &at(990, -343));
        assert_eq!(f.telemetry().position, None);
        f.on_message(&h(), &at(0, 0));
        assert_eq!(f.telemetry().position, None);
        // An EKF in constant-position mode has no origin either, wherever
        // it says it is.
        let ekf = |flags| {
            MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                flags,
                ..Default::default()
            })
        };
        f.on_message(&h(), &ekf(EkfStatusFlags::EKF_CONST_POS_MODE));
        f.on_message(&h(), &at(-353_632_610, 1_491_652_300));
        assert_eq!(f.telemetry().position, None);
        f.on_message(&h(), &ekf(EkfStatusFlags::EKF_POS_HORIZ_ABS));
        f.on_message(&h(), &at(-353_632_610, 1_491_652_300));
        assert!(f.telemetry().position.is_some());
        // Losing GPS later keeps the dead-reckoned position.
        f.on_message(&h(), &ekf(EkfStatusFlags::EKF_CONST_POS_MODE));
        f.on_message(&h(), &at(-353_632_700, 1_491_652_300));
        assert!(f.telemetry().position.is_some());
        // But a reset to (0, 0) is never a position.
        f.on_message(&h(), &at(0, 0));
        assert_eq!(f.telemetry().position, None);
    }

    #[test]
    fn ardupilots_wind_is_where_it_blows_from_in_0_to_360() {
        let mut f = folder(AutopilotKind::ArduPilot);
        let wind = |direction, speed| {
            MavMessage::WIND(WIND_DATA {
                direction,
                speed,
                speed_z: 0.0,
            })
        };
        // ArduPilot reports -180..180: a wind from 236° comes as -124.
        f.on_message(&h(), &wind(-124.0, 5.8));
        let w = f.telemetry().wind.expect("a wind");
        assert!((w.from_deg - 236.0).abs() < 1e-3, "{w:?}");
        assert!((w.speed_m_s - 5.8).abs() < 1e-6);
        f.on_message(&h(), &wind(10.0, f32::NAN));
        assert_eq!(f.telemetry().wind, None, "a speed that is no speed");
    }

    #[test]
    fn px4_mission_current_65535_is_no_current_item() {
        let mut f = folder(AutopilotKind::Px4);
        let current = |seq| {
            MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                seq,
                ..Default::default()
            })
        };
        f.on_message(&h(), &current(4));
        assert_eq!(f.telemetry().mission_current, Some(4));
        f.on_message(&h(), &current(u16::MAX));
        assert_eq!(f.telemetry().mission_current, None);
    }

    #[test]
    fn position_mode_gps_landed_and_time_are_decoded() {
        let mut f = folder(AutopilotKind::ArduPilot);
        let msgs = [
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 3,
                base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                    | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                ..Default::default()
            }),
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                lat: -353_632_621,
                lon: 1_491_652_374,
                alt: 604_000,
                relative_alt: 20_000,
                vx: 150,
                hdg: u16::MAX,
                ..Default::default()
            }),
            MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                fix_type: WireFix::GPS_FIX_TYPE_RTK_FIXED,
                satellites_visible: 14,
                ..Default::default()
            }),
            MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
                ..Default::default()
            }),
            MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: 1_700_000_000_123_456,
                time_boot_ms: 0,
            }),
            MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                seq: 3,
                ..Default::default()
            }),
        ];
        for m in &msgs {
            f.on_message(&h(), m);
        }
        let t = f.telemetry();
        assert_eq!(t.mode, Some(mxd_core::telemetry::FlightMode::Auto));
        assert!(t.armed);
        let p = t.position.unwrap();
        assert!((p.lat_deg + 35.3632621).abs() < 1e-9 && (p.alt_rel_m - 20.0).abs() < 1e-9);
        assert_eq!(p.vel_north_m_s, 1.5);
        assert_eq!(p.heading_deg, None);
        assert_eq!(
            t.gps,
            Some(GpsStatus {
                fix: mxd_core::telemetry::GpsFixType::RtkFixed,
                satellites_visible: 14
            })
        );
        assert_eq!(t.landed, LandedState::InAir);
        assert_eq!(t.gps_time_unix_ms, Some(1_700_000_000_123));
        assert_eq!(
            t.mission_current,
            Some(2),
            "ArduPilot seq 3 is plan index 2"
        );
        assert_eq!(f.home_amsl_m(), Some(584.0));
    }

    #[test]
    fn waypoint_reached_is_reported_once_per_item() {
        let mut f = folder(AutopilotKind::Px4);
        let reached = |seq| MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq });
        let mut events = Vec::new();
        for seq in [0, 0, 1, 1, 1, 2] {
            if let (_, Some(e)) = f.on_message(&h(), &reached(seq)) {
                events.push(e);
            }
        }
        let idx: Vec<u16> = events
            .iter()
            .map(|e| match e {
                LinkEvent::WaypointReached { plan_index } => *plan_index,
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(idx, vec![0, 1, 2]);
        let mut ap = folder(AutopilotKind::ArduPilot);
        assert_eq!(
            ap.on_message(&h(), &reached(0)).1,
            None,
            "ArduPilot seq 0 is home"
        );
        assert_eq!(
            ap.on_message(&h(), &reached(1)).1,
            Some(LinkEvent::WaypointReached { plan_index: 0 })
        );
    }

    #[test]
    fn a_repeated_reached_of_the_current_item_is_not_a_new_event() {
        let mut f = folder(AutopilotKind::Px4);
        let reached = |seq| MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq });
        let current = |seq| {
            MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                seq,
                ..Default::default()
            })
        };
        // PX4 at the end of a mission: the last item stays current, its REACHED repeats.
        let mut events = Vec::new();
        for m in [
            current(1),
            reached(1),
            current(2),
            reached(2),
            current(2),
            reached(2),
            current(2),
            reached(2),
        ] {
            if let (_, Some(e)) = f.on_message(&h(), &m) {
                events.push(e);
            }
        }
        assert_eq!(
            events,
            vec![
                LinkEvent::WaypointReached { plan_index: 1 },
                LinkEvent::WaypointReached { plan_index: 2 },
            ]
        );
        // Going back to an item already reached makes it new again.
        assert_eq!(f.on_message(&h(), &current(1)).1, None);
        assert_eq!(
            f.on_message(&h(), &reached(1)).1,
            Some(LinkEvent::WaypointReached { plan_index: 1 })
        );
    }

    #[test]
    fn other_systems_and_components_are_ignored_but_statustext_is_an_event() {
        let mut f = folder(AutopilotKind::ArduPilot);
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let gcs = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        assert_eq!(f.on_message(&gcs, &hb), (false, None));
        let st = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_WARNING,
            text: "PreArm: GPS".into(),
            ..Default::default()
        });
        let other_comp = MavHeader {
            system_id: 1,
            component_id: 100,
            sequence: 0,
        };
        assert_eq!(
            f.on_message(&other_comp, &st).1,
            Some(LinkEvent::StatusText {
                severity: Severity::Warning,
                text: "PreArm: GPS".into()
            })
        );
    }

    #[test]
    fn silent_streams_are_requested_again_a_bounded_number_of_times() {
        let streams = vec![
            StreamRate {
                message_id: 33,
                rate_hz: 10.0,
                armed_rate_hz: None,
                only_from: None,
            },
            StreamRate {
                message_id: 245,
                rate_hz: 2.0,
                armed_rate_hz: None,
                only_from: None,
            },
        ];
        let mut r = StreamRequester::new(streams, StreamConfig::default());
        assert_eq!(
            r.on_link_up(MonoTime::ZERO, AutopilotKind::ArduPilot).len(),
            2
        );
        let mut t = MonoTime::ZERO;
        let mut rerequested_245 = 0;
        for _ in 0..20 {
            t = t + Duration::from_secs(5);
            r.on_message(33, t);
            let out = r.tick(t);
            assert!(
                out.iter().all(
                    |c| matches!(c, OutgoingCommand::Long { params, .. } if params[0] == 245.0)
                )
            );
            rerequested_245 += out.len();
        }
        assert_eq!(rerequested_245, 5);
    }

    #[test]
    fn px4_is_never_asked_for_ekf_status_report() {
        use mavlink::MessageData;
        let ekf = EKF_STATUS_REPORT_DATA::ID as f32;
        let asks_ekf = |cmds: &[OutgoingCommand]| {
            cmds.iter()
                .any(|c| matches!(c, OutgoingCommand::Long { params, .. } if params[0] == ekf))
        };
        let mut r = StreamRequester::new(default_streams(), StreamConfig::default());
        assert!(asks_ekf(
            &r.on_link_up(MonoTime::ZERO, AutopilotKind::ArduPilot)
        ));
        let mut r = StreamRequester::new(default_streams(), StreamConfig::default());
        assert!(!asks_ekf(&r.on_link_up(MonoTime::ZERO, AutopilotKind::Px4)));
        let mut t = MonoTime::ZERO;
        for _ in 0..10 {
            t = t + Duration::from_secs(5);
            assert!(!asks_ekf(&r.tick(t)), "re-requested from PX4");
        }
    }

    #[test]
    fn the_armed_position_rate_is_what_the_carrier_takes() {
        assert_eq!(armed_position_rate_hz(Carrier::Network, 10.0), 50.0);
        assert_eq!(
            armed_position_rate_hz(Carrier::Serial { baud: 921_600 }, 10.0),
            50.0
        );
        assert_eq!(
            armed_position_rate_hz(Carrier::Serial { baud: 115_200 }, 10.0),
            50.0
        );
        assert_eq!(
            armed_position_rate_hz(Carrier::Serial { baud: 57_600 }, 10.0),
            36.0
        );
        assert_eq!(
            armed_position_rate_hz(Carrier::Serial { baud: 19_200 }, 10.0),
            12.0
        );
        assert_eq!(
            armed_position_rate_hz(Carrier::Serial { baud: 9_600 }, 10.0),
            10.0
        );
        let spec = crate::conn::ConnectionSpec::parse("serial:/dev/ttyAMA0:57600").unwrap();
        assert_eq!(Carrier::of(&spec), Carrier::Serial { baud: 57_600 });
        let spec = crate::conn::ConnectionSpec::parse("udpin:0.0.0.0:14550").unwrap();
        assert_eq!(Carrier::of(&spec), Carrier::Network);
    }

    fn position_interval_us(cmds: &[OutgoingCommand]) -> Option<f32> {
        cmds.iter().find_map(|c| match c {
            OutgoingCommand::Long { params, .. } if params[0] == 33.0 => Some(params[1]),
            _ => None,
        })
    }

    #[test]
    fn the_position_stream_goes_to_50_hz_when_armed_and_back_to_10_on_disarm() {
        let mut r = StreamRequester::new(default_streams(), StreamConfig::default());
        let up = r.on_link_up(MonoTime::ZERO, AutopilotKind::ArduPilot);
        assert_eq!(position_interval_us(&up), Some(100_000.0));
        assert!(r.on_armed(false).is_empty());
        let armed = r.on_armed(true);
        assert_eq!(
            armed.len(),
            1,
            "only the position stream changes: {armed:?}"
        );
        assert_eq!(position_interval_us(&armed), Some(20_000.0));
        assert_eq!(r.rate_hz(33), Some(50.0));
        assert!(r.on_armed(true).is_empty(), "asked once per change");
        // A reconnection while armed asks for the armed rate at once.
        r.on_link_lost();
        let up = r.on_link_up(MonoTime::ZERO, AutopilotKind::ArduPilot);
        assert_eq!(position_interval_us(&up), Some(20_000.0));
        assert_eq!(position_interval_us(&r.on_armed(false)), Some(100_000.0));
        assert_eq!(r.rate_hz(33), Some(10.0));
    }

    #[test]
    fn a_silent_armed_position_stream_is_asked_again_at_the_armed_rate() {
        let mut r = StreamRequester::new(default_streams(), StreamConfig::default());
        r.on_link_up(MonoTime::ZERO, AutopilotKind::ArduPilot);
        r.on_armed(true);
        let out = r.tick(MonoTime::ZERO + Duration::from_secs(5));
        assert_eq!(position_interval_us(&out), Some(20_000.0));
    }

    #[test]
    fn arming_before_the_link_is_up_sends_nothing_until_it_is() {
        let mut r = StreamRequester::new(default_streams(), StreamConfig::default());
        assert!(r.on_armed(true).is_empty());
        let up = r.on_link_up(MonoTime::ZERO, AutopilotKind::Px4);
        assert_eq!(position_interval_us(&up), Some(20_000.0));
    }
}
