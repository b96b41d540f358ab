//! The simulated autopilot: arming, modes, commands, mission execution, RTL,
//! fences, failsafes, battery, streams and scenario faults, on top of the
//! kinematic model. Pure and deterministic: `handle` takes a decoded message,
//! `step` advances sim time by one fixed physics tick, and everything the
//! vehicle says is collected in an outbox. The network shell owns the clock.
//! [`Sim`] keeps the clock, the outbox, the kinematics, the parameters and the mission lists;
//! the rest is one struct per seam, each defined by the child module that keeps it.

// Guarding each message arm with `if targets_us(..)` reads better than match guards here.
#![allow(clippy::collapsible_match)]

mod auto;
mod commands;
mod failsafe;
mod guidance;
mod rtl;
mod scripted;
mod telemetry;

use std::collections::HashMap;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;

use crate::config::{Profile, Readiness, SimConfig};
use crate::ekf;
use crate::firmware;
use crate::geo::{self, GeoPoint, deg_to_e7, dist_m, point_in_polygon, to_global_deg, to_local_m};
use crate::mission::{self, Ctx, Item, ListKind, MissionEvent, MissionServer};
use crate::mode::FlightMode;
use crate::params::Params;
use crate::physics::{self, Drift, Guidance, Kinematics, Limits, PlaneMemory};
use crate::scenario::{DenyResult, MissionKind, PilotKind, RejectStage, Scenario, Trigger};
use crate::streams::{self, Streams};

use auto::{AutoExec, ItemRun};
use commands::Arming;
use failsafe::Failsafe;
use guidance::{GuidedTarget, Nav};
use rtl::{Rtl, RtlStage};
use scripted::{Boot, Scripted};
use telemetry::Telemetry;

/// Fixed physics step: 50 Hz in sim time.
pub const STEP_MS: u64 = 20;
const STEP_S: f64 = STEP_MS as f64 / 1000.0;
const FORCE_DISARM_MAGIC: f32 = 21196.0;
const PLANE_INIT_MS: u64 = 2000;

/// EXTENDED_SYS_STATE landed state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LandedState {
    OnGround,
    Takeoff,
    InAir,
    Landing,
}

/// What the vehicle is doing, for tests and the runner (not sent on the wire).
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub time_s: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Height above home.
    pub alt_rel_m: f64,
    pub alt_amsl_m: f64,
    pub ground_speed_m_s: f64,
    pub heading_deg: f64,
    pub armed: bool,
    pub mode: FlightMode,
    pub custom_mode: u32,
    pub landed: LandedState,
    pub battery_remaining_pct: u8,
    pub consumed_mah: f64,
    pub mission_current: u16,
    pub mission_count: u16,
    pub mission_complete: bool,
    pub fence_breached: bool,
    pub home: GeoPoint,
}

/// One simulated vehicle: its clock and link, the kinematic state, and one
/// struct per seam, each owned by the child module that keeps it.
#[derive(Debug)]
pub struct Sim {
    profile: Profile,
    now_ms: u64,
    /// Everything said since the network shell last drained it.
    outbox: Vec<MavMessage>,
    kin: Kinematics,
    place: Place,
    params: Params,
    /// The mission, fence and rally lists and their transfer protocol.
    missions: MissionServer,
    boot: Boot,
    arming: Arming,
    nav: Nav,
    auto: AutoExec,
    failsafe: Failsafe,
    scripted: Scripted,
    telemetry: Telemetry,
    /// MAVLink 2 signing of the vehicle's link (ArduPilot only).
    signing: crate::signing::Signing,
}

/// The fixed origin of the local frame and the vehicle's home.
#[derive(Debug, Clone, Copy)]
struct Place {
    origin: GeoPoint,
    home: GeoPoint,
}

impl Place {
    /// Home in the local frame (north, east metres from the origin).
    fn home_local(&self) -> (f64, f64) {
        to_local_m(&self.origin, self.home.lat_deg, self.home.lon_deg)
    }

    /// Converts an item/command altitude to height above the origin.
    fn alt_from_frame(&self, frame: MavFrame, z: f64) -> f64 {
        match frame {
            MavFrame::MAV_FRAME_GLOBAL | MavFrame::MAV_FRAME_GLOBAL_INT => {
                z - self.origin.alt_amsl_m
            }
            _ => z + (self.home.alt_amsl_m - self.origin.alt_amsl_m),
        }
    }
}

fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text.into(),
        ..Default::default()
    })
}

fn cmd_ack(command: MavCmd, result: MavResult, to: MavHeader) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        target_system: to.system_id as u8,
        target_component: to.component_id,
        ..Default::default()
    })
}

/// A command in either COMMAND_LONG or COMMAND_INT form; lat/lon already in degrees.
#[derive(Debug, Clone, Copy)]
struct Command {
    command: MavCmd,
    p: [f32; 4],
    lat_deg: f64,
    lon_deg: f64,
    alt: f32,
    frame: MavFrame,
}

impl Command {
    fn from_long(c: &COMMAND_LONG_DATA) -> Self {
        Command {
            command: c.command,
            p: [c.param1, c.param2, c.param3, c.param4],
            lat_deg: f64::from(c.param5),
            lon_deg: f64::from(c.param6),
            alt: c.param7,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        }
    }

    fn from_int(c: &COMMAND_INT_DATA) -> Self {
        Command {
            command: c.command,
            p: [c.param1, c.param2, c.param3, c.param4],
            lat_deg: geo::e7_to_deg(c.x),
            lon_deg: geo::e7_to_deg(c.y),
            alt: c.z,
            frame: c.frame,
        }
    }
}

/// ArduCopter flies a spline waypoint (82) like a waypoint on a curve; it
/// is a navigation item, never run on the way like a DO item.
fn is_nav(cmd: u32) -> bool {
    matches!(cmd, 16..=22 | 31 | 82 | 93)
}

impl Sim {
    pub fn new(cfg: &SimConfig) -> Self {
        let capacity_mah = cfg.scenario.battery.capacity_mah.unwrap_or(3300.0);
        let mode = firmware::boot_mode(cfg.profile);
        let sc = &cfg.scenario;
        let mut sim = Sim {
            profile: cfg.profile,
            now_ms: 0,
            outbox: Vec::new(),
            kin: Kinematics::at_origin(),
            place: Place {
                origin: cfg.home,
                home: cfg.home,
            },
            params: Params::defaults(cfg.profile, capacity_mah),
            missions: MissionServer::new(cfg.profile),
            boot: Boot::new(cfg.boot_unix_us, cfg.readiness()),
            arming: Arming::default(),
            nav: Nav::new(cfg.profile, mode),
            auto: AutoExec::default(),
            failsafe: Failsafe::new(sc),
            scripted: Scripted::new(sc),
            telemetry: Telemetry::new(cfg.profile),
            signing: crate::signing::Signing::default(),
        };
        for r in &cfg.scenario.mission_request_order {
            let kind = match r.kind {
                MissionKind::Mission => ListKind::Mission,
                MissionKind::Fence => ListKind::Fence,
                MissionKind::Rally => ListKind::Rally,
            };
            sim.missions.set_request_order(kind, r.order.clone());
        }
        for (name, value) in &cfg.scenario.params {
            sim.params.set(name, *value);
        }
        sim.boot_messages();
        sim
    }

    fn is_ap(&self) -> bool {
        self.profile.is_ardupilot()
    }

    /// A STATUSTEXT; one longer than 50 characters goes out in chunks sharing an id.
    fn text(&mut self, severity: MavSeverity, text: &str) {
        // PX4 ends the texts it translates from events with a tab.
        let text = if self.is_ap() {
            text.to_string()
        } else {
            format!("{text}\t")
        };
        if text.len() <= 50 {
            self.outbox.push(statustext(severity, &text));
            return;
        }
        self.telemetry.text_id = self.telemetry.text_id.wrapping_add(1).max(1);
        let bytes = text.as_bytes();
        for (i, chunk) in bytes.chunks(50).enumerate() {
            self.outbox.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: String::from_utf8_lossy(chunk).as_ref().into(),
                id: self.telemetry.text_id,
                chunk_seq: i as u8,
            }));
        }
    }

    fn boot_messages(&mut self) {
        for t in firmware::boot_texts(self.profile) {
            self.text(MavSeverity::MAV_SEVERITY_INFO, t);
        }
        if self.is_ap() {
            for i in 0..self.params.len() {
                self.push_param(i);
            }
        }
    }

    // ----- MAVLink 2 signing -----

    /// SETUP_SIGNING, from the link or the USB cable: ArduPilot keeps the key
    /// and signs from then on, but not while armed. PX4 ignores it.
    pub fn setup_signing(&mut self, key: [u8; 32], initial_timestamp: u64) {
        if !self.is_ap() {
            return;
        }
        if self.arming.armed {
            self.text(
                MavSeverity::MAV_SEVERITY_ALERT,
                "ERROR: Won't setup signing when armed",
            );
            return;
        }
        self.signing.setup(key, initial_timestamp);
    }

    pub fn signing(&self) -> &crate::signing::Signing {
        &self.signing
    }

    /// Whether the vehicle takes this frame (STX to the end of its signature)
    /// before reading it.
    pub fn accept_frame(&mut self, raw: &[u8]) -> Result<(), crate::signing::Refused> {
        self.signing.check(raw)
    }

    /// One frame as the vehicle puts it on the wire: signed once it has a key.
    pub fn sign_frame(&mut self, frame: Vec<u8>) -> Vec<u8> {
        if !self.signing.active() {
            return frame;
        }
        self.signing
            .on_gps_time(self.boot.unix_us + self.now_ms * 1_000);
        self.signing.sign(frame)
    }

    // ----- time and state accessors -----

    pub fn time_ms(&self) -> u64 {
        self.now_ms
    }
    pub fn time_s(&self) -> f64 {
        self.now_ms as f64 / 1000.0
    }
    pub fn profile(&self) -> Profile {
        self.profile
    }

    /// The mission, fence or rally list as stored (ArduPilot's mission slot 0 holds what was
    /// uploaded there; a download shows the home instead).
    pub fn stored(&self, kind: ListKind) -> &[Item] {
        self.missions.list(kind)
    }

    /// Before its first message the vehicle neither talks nor listens (PX4's MAVLink module
    /// starts after the others).
    fn silent(&self) -> bool {
        self.time_s() < self.boot.readiness.first_message_s
    }

    /// Takes everything the vehicle has said since the last call.
    pub fn drain_outbox(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.outbox)
    }

    fn prearm_ready(&self) -> bool {
        self.time_s() >= self.boot.readiness.prearm_s && self.gps_ok()
    }
    fn gps_ok(&self) -> bool {
        let t = self.time_s();
        !self
            .scripted
            .scenario
            .gps_loss
            .iter()
            .any(|w| w.contains(t))
    }

    /// How long the current scenario GPS outage has lasted, if GPS is out now.
    fn gps_lost_for_s(&self) -> Option<f64> {
        let t = self.time_s();
        self.scripted
            .scenario
            .gps_loss
            .iter()
            .filter(|w| w.contains(t))
            .map(|w| t - w.start.as_secs_f64())
            .reduce(f64::max)
    }

    /// The estimator's state as EKF_STATUS_REPORT shows it.
    pub fn ekf_report(&self) -> ekf::EkfReport {
        ekf::report(&ekf::EkfInputs {
            time_s: self.time_s(),
            readiness: self.boot.readiness,
            gps_lost_for_s: self.gps_lost_for_s(),
            airspeed_aiding: self.profile == Profile::ArduPlane && !self.kin.on_ground,
        })
    }

    fn rel_home_alt(&self) -> f64 {
        self.kin.alt_m + self.place.origin.alt_amsl_m - self.place.home.alt_amsl_m
    }

    pub fn landed_state(&self) -> LandedState {
        if self.kin.on_ground {
            // Touched down but not yet declared landed: still landing.
            if self.arming.armed
                && self.arming.airborne_since_arm
                && self.arming.landed_ms.is_none()
            {
                return LandedState::Landing;
            }
            return LandedState::OnGround;
        }
        let landing = match self.nav.mode {
            FlightMode::Land => true,
            FlightMode::Rtl => matches!(
                self.nav.rtl,
                Some(Rtl {
                    stage: RtlStage::Descend,
                    ..
                })
            ),
            FlightMode::Auto => {
                matches!(self.auto.run, Some(ItemRun::Active(Guidance::Land { .. })))
                    || matches!(
                        self.nav.rtl,
                        Some(Rtl {
                            stage: RtlStage::Descend,
                            ..
                        })
                    )
            }
            _ => false,
        };
        if landing {
            return LandedState::Landing;
        }
        if !self.arming.airborne_since_arm {
            return LandedState::Takeoff;
        }
        LandedState::InAir
    }

    pub fn battery_remaining_pct(&self) -> u8 {
        let cap = self
            .params
            .get_or("BATT_CAPACITY", self.params.get_or("BAT1_CAPACITY", 3300.0));
        (100.0 * (1.0 - self.failsafe.consumed_mah / cap))
            .clamp(0.0, 100.0)
            .floor() as u8
    }

    fn battery_voltage_v(&self) -> f64 {
        if self.scripted.scenario.battery.voltage_sag {
            let cap = self.params.get_or("BATT_CAPACITY", 3300.0);
            12.6 - 0.01 * self.failsafe.current_a
                - 1.5 * (self.failsafe.consumed_mah / cap).min(1.0)
        } else {
            12.6
        }
    }

    pub fn snapshot(&self) -> Snapshot {
        let (lat, lon) = to_global_deg(&self.place.origin, self.kin.north_m, self.kin.east_m);
        Snapshot {
            time_s: self.time_s(),
            lat_deg: lat,
            lon_deg: lon,
            alt_rel_m: self.rel_home_alt(),
            alt_amsl_m: self.place.origin.alt_amsl_m + self.kin.alt_m,
            ground_speed_m_s: self.kin.ground_speed_m_s(),
            heading_deg: self.kin.heading_rad.to_degrees().rem_euclid(360.0),
            armed: self.arming.armed,
            mode: self.nav.mode,
            custom_mode: self.nav.mode.custom_mode(self.profile),
            landed: self.landed_state(),
            battery_remaining_pct: self.battery_remaining_pct(),
            consumed_mah: self.failsafe.consumed_mah,
            mission_current: self.auto.current,
            mission_count: self.missions.wire_count(ListKind::Mission),
            mission_complete: self.auto.complete,
            fence_breached: self.failsafe.fence_breached,
            home: self.place.home,
        }
    }

    // ----- inbound -----

    /// Handles one decoded message from `from`. Replies land in the outbox.
    pub fn handle(&mut self, from: MavHeader, msg: &MavMessage) {
        if self.silent() {
            return;
        }
        match msg {
            MavMessage::HEARTBEAT(_) => {
                let gcs_sysid = self.params.get_or("MAV_GCS_SYSID", 255.0) as u32;
                if from.system_id == gcs_sysid {
                    self.failsafe.last_gcs_heartbeat_ms = Some(self.now_ms);
                }
            }
            MavMessage::COMMAND_LONG(c) => {
                if self.targets_us(c.target_system) {
                    self.command(from, Command::from_long(c));
                }
            }
            MavMessage::COMMAND_INT(c) => {
                if self.targets_us(c.target_system) {
                    self.command(from, Command::from_int(c));
                }
            }
            MavMessage::SETUP_SIGNING(m) if self.is_ap() && self.targets_us(m.target_system) => {
                self.setup_signing(m.secret_key, m.initial_timestamp);
            }
            MavMessage::SET_MODE(m) => {
                if let Some(mode) = FlightMode::from_custom(self.profile, m.custom_mode) {
                    let _ = self.set_mode(mode);
                }
                if self.profile == Profile::Px4Quad {
                    // PX4 handles the message as a DO_SET_MODE and acknowledges it so.
                    self.outbox.push(cmd_ack(
                        MavCmd::MAV_CMD_DO_SET_MODE,
                        MavResult::MAV_RESULT_ACCEPTED,
                        from,
                    ));
                }
            }
            MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_ITEM(_)
            | MavMessage::MISSION_REQUEST_LIST(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_CLEAR_ALL(_)
            | MavMessage::MISSION_SET_CURRENT(_)
            | MavMessage::MISSION_ACK(_) => self.mission_message(from, msg),
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m) => {
                if self.targets_us(m.target_system)
                    && self.nav.mode == FlightMode::Guided
                    && self.arming.armed
                {
                    self.guided_position_target(m);
                }
            }
            MavMessage::PARAM_REQUEST_LIST(_)
            | MavMessage::PARAM_REQUEST_READ(_)
            | MavMessage::PARAM_SET(_) => self.param_message(msg),
            MavMessage::TIMESYNC(t) => {
                if t.tc1 == 0 {
                    self.outbox.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: (self.now_ms * 1_000_000) as i64,
                        ts1: t.ts1,
                        target_system: from.system_id as u8,
                        target_component: from.component_id,
                    }));
                }
            }
            _ => {}
        }
    }

    /// The mission item protocol, for the server; an upload or a clear can change the mission
    /// being flown or the fence.
    fn mission_message(&mut self, from: MavHeader, msg: &MavMessage) {
        let ctx = self.mission_ctx();
        let mut out = Vec::new();
        let ev = match msg {
            MavMessage::MISSION_COUNT(m) if self.targets_us(m.target_system) => {
                let inject =
                    ListKind::from_wire(m.mission_type).and_then(|k| self.scripted.take_reject(k));
                self.missions.on_count(from, m, &ctx, inject, &mut out)
            }
            MavMessage::MISSION_ITEM_INT(m) if self.targets_us(m.target_system) => self
                .missions
                .on_item(from, mission::ItemMsg::Int(m), &ctx, &mut out),
            MavMessage::MISSION_ITEM(m) if self.targets_us(m.target_system) => self
                .missions
                .on_item(from, mission::ItemMsg::Float(m), &ctx, &mut out),
            MavMessage::MISSION_REQUEST_LIST(m) if self.targets_us(m.target_system) => {
                self.missions
                    .on_request_list(from, m.mission_type, &ctx, &mut self.outbox);
                None
            }
            MavMessage::MISSION_REQUEST_INT(m) if self.targets_us(m.target_system) => {
                self.missions.on_request_item(
                    from,
                    m.mission_type,
                    m.seq,
                    true,
                    &ctx,
                    &mut self.outbox,
                );
                None
            }
            MavMessage::MISSION_REQUEST(m) if self.targets_us(m.target_system) => {
                self.missions.on_request_item(
                    from,
                    m.mission_type,
                    m.seq,
                    false,
                    &ctx,
                    &mut self.outbox,
                );
                None
            }
            MavMessage::MISSION_CLEAR_ALL(m) if self.targets_us(m.target_system) => {
                let events =
                    self.missions
                        .on_clear_all(from, m.mission_type, &ctx, &mut self.outbox);
                for ev in events {
                    self.mission_event(ev);
                }
                None
            }
            MavMessage::MISSION_SET_CURRENT(m) if self.targets_us(m.target_system) => {
                let _ = self.set_current(m.seq);
                None
            }
            MavMessage::MISSION_ACK(m) if self.targets_us(m.target_system) => {
                self.missions.on_ack(from, m);
                None
            }
            _ => None,
        };
        self.outbox.extend(out);
        if let Some(ev) = ev {
            self.mission_event(ev);
        }
    }

    /// A guided go-to, unless the fence forbids the destination.
    fn guided_position_target(&mut self, m: &SET_POSITION_TARGET_GLOBAL_INT_DATA) {
        let (n, e) = to_local_m(
            &self.place.origin,
            geo::e7_to_deg(m.lat_int),
            geo::e7_to_deg(m.lon_int),
        );
        let alt = self
            .place
            .alt_from_frame(m.coordinate_frame, f64::from(m.alt));
        if !self.fence_allows((n, e)) {
            self.text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Guided: destination outside fence",
            );
            return;
        }
        self.nav.guided = Some(GuidedTarget::GoTo {
            north_m: n,
            east_m: e,
            alt_m: alt,
        });
    }

    /// The parameter protocol: the whole list, one by index or name, or a set (echoed back).
    fn param_message(&mut self, msg: &MavMessage) {
        match msg {
            MavMessage::PARAM_REQUEST_LIST(m) if self.targets_us(m.target_system) => {
                for i in 0..self.params.len() {
                    self.push_param(i);
                }
            }
            MavMessage::PARAM_REQUEST_READ(m) if self.targets_us(m.target_system) => {
                let idx = if m.param_index >= 0 {
                    Some(m.param_index as usize)
                } else {
                    m.param_id
                        .to_str()
                        .ok()
                        .and_then(|n| self.params.index_of(n))
                };
                if let Some(i) = idx.filter(|&i| i < self.params.len()) {
                    self.push_param(i);
                }
            }
            MavMessage::PARAM_SET(m) if self.targets_us(m.target_system) => {
                let Ok(name) = m.param_id.to_str() else {
                    return;
                };
                // PX4 carries an integer's bits in the float field.
                let integer = self
                    .params
                    .index_of(name)
                    .and_then(|i| self.params.by_index(i))
                    .is_some_and(|p| p.integer);
                let value = if self.profile == Profile::Px4Quad && integer {
                    m.param_value.to_bits() as i32 as f32
                } else {
                    m.param_value
                };
                if let Some(i) = self.params.set(name, value) {
                    self.push_param(i);
                }
            }
            _ => {}
        }
    }

    fn targets_us(&self, target_system: u8) -> bool {
        target_system == 0 || target_system == 1
    }

    fn mission_ctx(&self) -> Ctx {
        Ctx {
            now_ms: self.now_ms,
            home: self.place.home,
            mission_running: self.nav.mode == FlightMode::Auto
                && self.arming.armed
                && !self.auto.complete,
        }
    }

    fn mission_event(&mut self, ev: MissionEvent) {
        match ev {
            MissionEvent::Uploaded {
                kind: ListKind::Mission,
                ..
            } => {
                if self.scripted.first_upload_ms.is_none() {
                    self.scripted.first_upload_ms = Some(self.now_ms);
                }
                self.auto.run = None;
                self.auto.started = false;
                self.auto.jumps_done.clear();
                self.auto.do_queue.clear();
                self.auto.do_active = None;
                if self.profile == Profile::Px4Quad {
                    // Real PX4 took the new mission for MISSION_START within 0.8 s.
                    self.auto.px4_mission_valid_at_ms = Some(self.now_ms + 600);
                    self.auto.current = 0;
                    self.auto.complete = false;
                }
            }
            MissionEvent::Cleared {
                kind: ListKind::Mission,
            } => {
                self.auto = AutoExec {
                    leg: self.auto.leg,
                    ..AutoExec::default()
                };
            }
            MissionEvent::Uploaded {
                kind: ListKind::Fence,
                ..
            }
            | MissionEvent::Cleared {
                kind: ListKind::Fence,
            } => {
                self.failsafe
                    .load_fence(self.missions.list(ListKind::Fence), &self.place.origin);
            }
            _ => {}
        }
    }

    // ----- commands -----

    // ----- mission navigation -----

    // ----- stepping -----

    /// Advances sim time by whole physics steps covering `dt_s`.
    pub fn advance(&mut self, dt_s: f64) {
        let steps = (dt_s * 1000.0 / STEP_MS as f64).round() as u64;
        for _ in 0..steps {
            self.step();
        }
    }

    /// One fixed physics step of [`STEP_MS`].
    pub fn step(&mut self) {
        self.now_ms += STEP_MS;
        let ctx = self.mission_ctx();
        let mut out = Vec::new();
        self.missions.update(&ctx, &mut out);
        self.outbox.extend(out);

        self.readiness_events();
        self.slow_commands_due();
        self.pilot_actions();
        self.scenario_pushes();

        let mut g = self.guidance();
        if matches!(g, Guidance::Takeoff { .. })
            && self.now_ms < self.arming.spool_until_ms
            && self.kin.on_ground
        {
            // Motors spooling up: still on the ground.
            g = Guidance::Idle;
        }
        let drift = self.drift();
        if let Some(p) = self.scripted.push {
            let here = self.kin.pos_ne();
            let d = dist_m(here, p.target);
            if d <= 1.0 {
                self.scripted.push = None;
            } else {
                let b = geo::bearing_rad(here, p.target);
                let step = (p.speed_m_s * STEP_S).min(d);
                self.kin.north_m += step * b.cos();
                self.kin.east_m += step * b.sin();
                self.kin.vn_m_s = p.speed_m_s * b.cos();
                self.kin.ve_m_s = p.speed_m_s * b.sin();
            }
        } else if self.profile == Profile::ArduPlane {
            let cruise = self
                .auto
                .speed_override_m_s
                .unwrap_or_else(|| self.cruise_speed());
            physics::step_fixed_wing(
                &mut self.kin,
                &mut self.nav.plane_mem,
                &g,
                &self.nav.limits,
                cruise,
                drift,
                STEP_S,
            );
        } else {
            let lim = firmware::multirotor_limits(self.profile, &self.params, self.nav.limits);
            let g = match g {
                Guidance::GoTo {
                    north_m,
                    east_m,
                    alt_m,
                    speed_m_s,
                } => Guidance::GoTo {
                    north_m,
                    east_m,
                    alt_m,
                    speed_m_s: speed_m_s.min(20.0),
                },
                other => other,
            };
            physics::step_multirotor(&mut self.kin, &g, &lim, drift, STEP_S);
        }

        self.after_physics();
        self.battery();
        self.failsafes();
        self.report_current();
        self.periodic();
        if self.silent() {
            self.outbox.clear();
        }
    }

    // ----- outbound message builders -----
}

fn mission_result_from_u8(code: u8) -> MavMissionResult {
    use MavMissionResult::*;
    match code {
        0 => MAV_MISSION_ACCEPTED,
        1 => MAV_MISSION_ERROR,
        2 => MAV_MISSION_UNSUPPORTED_FRAME,
        3 => MAV_MISSION_UNSUPPORTED,
        4 => MAV_MISSION_NO_SPACE,
        5 => MAV_MISSION_INVALID,
        6 => MAV_MISSION_INVALID_PARAM1,
        7 => MAV_MISSION_INVALID_PARAM2,
        8 => MAV_MISSION_INVALID_PARAM3,
        9 => MAV_MISSION_INVALID_PARAM4,
        10 => MAV_MISSION_INVALID_PARAM5_X,
        11 => MAV_MISSION_INVALID_PARAM6_Y,
        12 => MAV_MISSION_INVALID_PARAM7,
        13 => MAV_MISSION_INVALID_SEQUENCE,
        14 => MAV_MISSION_DENIED,
        15 => MAV_MISSION_OPERATION_CANCELLED,
        _ => MAV_MISSION_ERROR,
    }
}
