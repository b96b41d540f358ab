//! The simulated autopilot: arming, modes, commands, mission execution, RTL,
//! fences, failsafes, battery, streams and scenario faults, on top of the
//! kinematic model. Pure and deterministic: `handle` takes a decoded message,
//! `step` advances sim time by one fixed physics tick, and everything the
//! vehicle says is collected in an outbox. The network shell owns the clock.

// Guarding each message arm with `if targets_us(..)` reads better than match guards here.
#![allow(clippy::collapsible_match)]

use std::collections::HashMap;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;

use crate::config::{Profile, Readiness, SimConfig};
use crate::ekf;
use crate::geo::{self, GeoPoint, deg_to_e7, dist_m, point_in_polygon, to_global_deg, to_local_m};
use crate::mission::{self, Ctx, Flavor, Item, ListKind, MissionEvent, MissionServer};
use crate::mode::FlightMode;
use crate::params::Params;
use crate::physics::{self, Drift, Guidance, Kinematics, Limits, PlaneMemory};
use crate::scenario::{DenyResult, MissionKind, PilotKind, Scenario, Trigger};
use crate::streams::{self, Streams};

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

#[derive(Debug, Clone, Copy, PartialEq)]
enum RtlStage {
    Climb,
    Return,
    LoiterAbove {
        until_ms: u64,
    },
    Descend,
    /// Fixed-wing: circle the return point forever.
    Circle,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Rtl {
    stage: RtlStage,
    target: (f64, f64),
    alt_m: f64,
    start: (f64, f64),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum GuidedTarget {
    Takeoff {
        alt_m: f64,
    },
    GoTo {
        north_m: f64,
        east_m: f64,
        alt_m: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum ItemRun {
    /// Flying to / doing the item.
    Active(Guidance),
    /// Arrived; waiting until the hold time is over.
    Holding { until_ms: u64, g: Guidance },
    /// Copter NAV_LAND with a position: fly there first, then descend.
    Approach { n: f64, e: f64 },
    /// Nested RTL (NAV_RETURN_TO_LAUNCH).
    Rtl,
}

#[derive(Debug, Clone, Default)]
struct AutoExec {
    current: u16,
    run: Option<ItemRun>,
    complete: bool,
    jumps_done: HashMap<u16, u16>,
    speed_override_m_s: Option<f64>,
    px4_repeat_reached: Option<u16>,
    px4_last_repeat_ms: u64,
}

#[derive(Debug, Clone)]
enum FenceShape {
    Polygon {
        inclusion: bool,
        vertices: Vec<(f64, f64)>,
    },
    Circle {
        inclusion: bool,
        centre: (f64, f64),
        radius_m: f64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Push {
    target: (f64, f64),
    speed_m_s: f64,
}

/// One simulated vehicle.
#[derive(Debug)]
pub struct Sim {
    boot_unix_us: u64,
    profile: Profile,
    readiness: Readiness,
    origin: GeoPoint,
    home: GeoPoint,
    scenario: Scenario,
    now_ms: u64,
    kin: Kinematics,
    plane_mem: PlaneMemory,
    limits: Limits,
    armed: bool,
    mode: FlightMode,
    params: Params,
    missions: MissionServer,
    streams: Streams,
    outbox: Vec<MavMessage>,
    guided: Option<GuidedTarget>,
    hold_point: (f64, f64, f64),
    rtl: Option<Rtl>,
    auto: AutoExec,
    fence: Vec<FenceShape>,
    fence_breached: bool,
    consumed_mah: f64,
    current_a: f64,
    armed_at_ms: u64,
    airborne_since_arm: bool,
    touchdown_ms: Option<u64>,
    guided_speed_m_s: Option<f64>,
    px4_mission_valid_at_ms: Option<u64>,
    last_gcs_heartbeat_ms: Option<u64>,
    gcs_failsafe: bool,
    gps_lost_since_ms: Option<u64>,
    reject_uploads: Vec<(
        MissionKind,
        u32,
        MavMissionResult,
        crate::scenario::RejectStage,
    )>,
    deny_commands: Vec<(u16, u32, MavResult)>,
    pending_pushes: Vec<crate::scenario::Push>,
    push: Option<Push>,
    pilot_fired: Vec<bool>,
    first_upload_ms: Option<u64>,
    first_arm_ms: Option<u64>,
    announced_prearm: bool,
    announced_position: bool,
    last_reported_current: Option<u16>,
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

fn is_nav(cmd: u32) -> bool {
    matches!(cmd, 16..=22 | 31 | 93)
}

impl Sim {
    pub fn new(cfg: &SimConfig) -> Self {
        let capacity_mah = cfg.scenario.battery.capacity_mah.unwrap_or(3300.0);
        let flavor = if cfg.profile == Profile::Px4Quad {
            Flavor::Px4
        } else {
            Flavor::ArduPilot
        };
        let mode = match cfg.profile {
            Profile::ArduCopter => FlightMode::Stabilize,
            Profile::ArduPlane => FlightMode::Initialising,
            Profile::Px4Quad => FlightMode::Loiter,
        };
        let sc = &cfg.scenario;
        let mut sim = Sim {
            profile: cfg.profile,
            readiness: cfg.readiness(),
            boot_unix_us: cfg.boot_unix_us,
            origin: cfg.home,
            home: cfg.home,
            scenario: sc.clone(),
            now_ms: 0,
            kin: Kinematics::at_origin(),
            plane_mem: PlaneMemory::default(),
            limits: if cfg.profile == Profile::ArduPlane {
                Limits::plane()
            } else {
                Limits::copter()
            },
            armed: false,
            mode,
            params: Params::defaults(cfg.profile, capacity_mah),
            missions: MissionServer::new(flavor),
            streams: Streams::new(cfg.profile),
            outbox: Vec::new(),
            guided: None,
            hold_point: (0.0, 0.0, 0.0),
            rtl: None,
            auto: AutoExec::default(),
            fence: Vec::new(),
            fence_breached: false,
            consumed_mah: sc.battery.consumed_at_boot_mah.unwrap_or(0.0),
            current_a: 0.0,
            armed_at_ms: 0,
            airborne_since_arm: false,
            touchdown_ms: None,
            guided_speed_m_s: None,
            px4_mission_valid_at_ms: None,
            last_gcs_heartbeat_ms: None,
            gcs_failsafe: false,
            gps_lost_since_ms: None,
            reject_uploads: sc
                .mission_reject
                .iter()
                .map(|r| (r.kind, r.times, mission_result_from_u8(r.ack), r.stage))
                .collect(),
            deny_commands: sc
                .deny_command
                .iter()
                .map(|d| {
                    let r = match d.result {
                        DenyResult::Denied => MavResult::MAV_RESULT_DENIED,
                        DenyResult::Failed => MavResult::MAV_RESULT_FAILED,
                        DenyResult::TemporarilyRejected => {
                            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                        }
                    };
                    (d.command, d.times, r)
                })
                .collect(),
            pending_pushes: sc.push.clone(),
            push: None,
            pilot_fired: vec![false; sc.pilot.len()],
            first_upload_ms: None,
            first_arm_ms: None,
            announced_prearm: false,
            announced_position: false,
            last_reported_current: None,
        };
        sim.boot_messages();
        sim
    }

    fn is_ap(&self) -> bool {
        self.profile.is_ardupilot()
    }

    fn text(&mut self, severity: MavSeverity, text: &str) {
        // PX4 sends no STATUSTEXT on this link.
        if self.is_ap() {
            self.outbox.push(statustext(severity, text));
        }
    }

    fn boot_messages(&mut self) {
        match self.profile {
            Profile::ArduCopter => {
                self.text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "ArduCopter V4.7.0-dev (mxd-sitl)",
                );
                self.text(MavSeverity::MAV_SEVERITY_INFO, "Frame: QUAD/X");
            }
            Profile::ArduPlane => {
                self.text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "ArduPlane V4.7.0-dev (mxd-sitl)",
                );
            }
            Profile::Px4Quad => {}
        }
        if self.is_ap() {
            for i in 0..self.params.len() {
                self.push_param(i);
            }
        }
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

    /// Takes everything the vehicle has said since the last call.
    pub fn drain_outbox(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.outbox)
    }

    fn position_ready(&self) -> bool {
        self.time_s() >= self.readiness.position_s && self.gps_ok()
    }
    fn prearm_ready(&self) -> bool {
        self.time_s() >= self.readiness.prearm_s && self.gps_ok()
    }
    fn gps_ok(&self) -> bool {
        let t = self.time_s();
        !self.scenario.gps_loss.iter().any(|w| w.contains(t))
    }

    /// How long the current scenario GPS outage has lasted, if GPS is out now.
    fn gps_lost_for_s(&self) -> Option<f64> {
        let t = self.time_s();
        self.scenario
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
            readiness: self.readiness,
            gps_lost_for_s: self.gps_lost_for_s(),
            airspeed_aiding: self.profile == Profile::ArduPlane && !self.kin.on_ground,
        })
    }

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
    fn rel_home_alt(&self) -> f64 {
        self.kin.alt_m + self.origin.alt_amsl_m - self.home.alt_amsl_m
    }

    pub fn landed_state(&self) -> LandedState {
        if self.kin.on_ground {
            return LandedState::OnGround;
        }
        let landing = match self.mode {
            FlightMode::Land => true,
            FlightMode::Rtl => matches!(
                self.rtl,
                Some(Rtl {
                    stage: RtlStage::Descend,
                    ..
                })
            ),
            FlightMode::Auto => {
                matches!(self.auto.run, Some(ItemRun::Active(Guidance::Land { .. })))
                    || matches!(
                        self.rtl,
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
        if !self.airborne_since_arm {
            return LandedState::Takeoff;
        }
        LandedState::InAir
    }

    pub fn battery_remaining_pct(&self) -> u8 {
        let cap = self
            .params
            .get_or("BATT_CAPACITY", self.params.get_or("BAT1_CAPACITY", 3300.0));
        (100.0 * (1.0 - self.consumed_mah / cap))
            .clamp(0.0, 100.0)
            .floor() as u8
    }

    fn battery_voltage_v(&self) -> f64 {
        if self.scenario.battery.voltage_sag {
            let cap = self.params.get_or("BATT_CAPACITY", 3300.0);
            12.6 - 0.01 * self.current_a - 1.5 * (self.consumed_mah / cap).min(1.0)
        } else {
            12.6
        }
    }

    pub fn snapshot(&self) -> Snapshot {
        let (lat, lon) = to_global_deg(&self.origin, self.kin.north_m, self.kin.east_m);
        Snapshot {
            time_s: self.time_s(),
            lat_deg: lat,
            lon_deg: lon,
            alt_rel_m: self.rel_home_alt(),
            alt_amsl_m: self.origin.alt_amsl_m + self.kin.alt_m,
            ground_speed_m_s: self.kin.ground_speed_m_s(),
            heading_deg: self.kin.heading_rad.to_degrees().rem_euclid(360.0),
            armed: self.armed,
            mode: self.mode,
            custom_mode: self.mode.custom_mode(self.profile),
            landed: self.landed_state(),
            battery_remaining_pct: self.battery_remaining_pct(),
            consumed_mah: self.consumed_mah,
            mission_current: self.auto.current,
            mission_count: self.missions.wire_count(ListKind::Mission),
            mission_complete: self.auto.complete,
            fence_breached: self.fence_breached,
            home: self.home,
        }
    }

    // ----- inbound -----

    /// Handles one decoded message from `from`. Replies land in the outbox.
    pub fn handle(&mut self, from: MavHeader, msg: &MavMessage) {
        let ctx = self.mission_ctx();
        match msg {
            MavMessage::HEARTBEAT(_) => {
                let gcs_sysid = self.params.get_or("MAV_GCS_SYSID", 255.0) as u32;
                if from.system_id == gcs_sysid {
                    self.last_gcs_heartbeat_ms = Some(self.now_ms);
                }
            }
            MavMessage::COMMAND_LONG(c) => {
                if !self.targets_us(c.target_system) {
                    return;
                }
                let cmd = Command {
                    command: c.command,
                    p: [c.param1, c.param2, c.param3, c.param4],
                    lat_deg: f64::from(c.param5),
                    lon_deg: f64::from(c.param6),
                    alt: c.param7,
                    frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                };
                self.command(from, cmd);
            }
            MavMessage::COMMAND_INT(c) => {
                if !self.targets_us(c.target_system) {
                    return;
                }
                let cmd = Command {
                    command: c.command,
                    p: [c.param1, c.param2, c.param3, c.param4],
                    lat_deg: geo::e7_to_deg(c.x),
                    lon_deg: geo::e7_to_deg(c.y),
                    alt: c.z,
                    frame: c.frame,
                };
                self.command(from, cmd);
            }
            MavMessage::SET_MODE(m) => {
                if let Some(mode) = FlightMode::from_custom(self.profile, m.custom_mode) {
                    let _ = self.set_mode(mode);
                }
            }
            MavMessage::MISSION_COUNT(m) => {
                if !self.targets_us(m.target_system) {
                    return;
                }
                let inject = ListKind::from_wire(m.mission_type).and_then(|k| self.take_reject(k));
                let mut out = Vec::new();
                let ev = self.missions.on_count(from, m, &ctx, inject, &mut out);
                self.outbox.extend(out);
                if let Some(ev) = ev {
                    self.mission_event(ev);
                }
            }
            MavMessage::MISSION_ITEM_INT(m) => {
                if !self.targets_us(m.target_system) {
                    return;
                }
                let mut out = Vec::new();
                let ev = self.missions.on_item(from, m, true, &ctx, &mut out);
                self.outbox.extend(out);
                if let Some(ev) = ev {
                    self.mission_event(ev);
                }
            }
            MavMessage::MISSION_ITEM(m) => {
                if !self.targets_us(m.target_system) {
                    return;
                }
                let item = mission::item_from_float(m);
                let mut out = Vec::new();
                let ev = self.missions.on_item(from, &item, false, &ctx, &mut out);
                self.outbox.extend(out);
                if let Some(ev) = ev {
                    self.mission_event(ev);
                }
            }
            MavMessage::MISSION_REQUEST_LIST(m) => {
                if self.targets_us(m.target_system) {
                    self.missions
                        .on_request_list(from, m.mission_type, &mut self.outbox);
                }
            }
            MavMessage::MISSION_REQUEST_INT(m) => {
                if self.targets_us(m.target_system) {
                    self.missions.on_request_item(
                        from,
                        m.mission_type,
                        m.seq,
                        true,
                        &ctx,
                        &mut self.outbox,
                    );
                }
            }
            MavMessage::MISSION_REQUEST(m) => {
                if self.targets_us(m.target_system) {
                    self.missions.on_request_item(
                        from,
                        m.mission_type,
                        m.seq,
                        false,
                        &ctx,
                        &mut self.outbox,
                    );
                }
            }
            MavMessage::MISSION_CLEAR_ALL(m) => {
                if self.targets_us(m.target_system) {
                    let events =
                        self.missions
                            .on_clear_all(from, m.mission_type, &ctx, &mut self.outbox);
                    for ev in events {
                        self.mission_event(ev);
                    }
                }
            }
            MavMessage::MISSION_SET_CURRENT(m) => {
                if self.targets_us(m.target_system) {
                    let _ = self.set_current(m.seq);
                }
            }
            MavMessage::MISSION_ACK(_) => {}
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m) => {
                if self.targets_us(m.target_system) && self.mode == FlightMode::Guided && self.armed
                {
                    let (n, e) = to_local_m(
                        &self.origin,
                        geo::e7_to_deg(m.lat_int),
                        geo::e7_to_deg(m.lon_int),
                    );
                    let alt = self.alt_from_frame(m.coordinate_frame, f64::from(m.alt));
                    if !self.fence_allows((n, e)) {
                        self.text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "Guided: destination outside fence",
                        );
                        return;
                    }
                    self.guided = Some(GuidedTarget::GoTo {
                        north_m: n,
                        east_m: e,
                        alt_m: alt,
                    });
                }
            }
            MavMessage::PARAM_REQUEST_LIST(m) => {
                if self.targets_us(m.target_system) {
                    for i in 0..self.params.len() {
                        self.push_param(i);
                    }
                }
            }
            MavMessage::PARAM_REQUEST_READ(m) => {
                if self.targets_us(m.target_system) {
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
            }
            MavMessage::PARAM_SET(m) => {
                if self.targets_us(m.target_system)
                    && let Ok(name) = m.param_id.to_str()
                    && let Some(i) = self.params.set(name, m.param_value)
                {
                    self.push_param(i);
                }
            }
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

    fn targets_us(&self, target_system: u8) -> bool {
        target_system == 0 || target_system == 1
    }

    fn take_reject(
        &mut self,
        kind: ListKind,
    ) -> Option<(MavMissionResult, crate::scenario::RejectStage)> {
        let want = match kind {
            ListKind::Mission => MissionKind::Mission,
            ListKind::Fence => MissionKind::Fence,
            ListKind::Rally => MissionKind::Rally,
        };
        let r = self
            .reject_uploads
            .iter_mut()
            .find(|(k, times, _, _)| *k == want && *times > 0)?;
        r.1 -= 1;
        Some((r.2, r.3))
    }

    fn mission_ctx(&self) -> Ctx {
        Ctx {
            now_ms: self.now_ms,
            home: self.home,
            mission_running: self.mode == FlightMode::Auto && self.armed && !self.auto.complete,
        }
    }

    fn mission_event(&mut self, ev: MissionEvent) {
        match ev {
            MissionEvent::Uploaded {
                kind: ListKind::Mission,
                ..
            } => {
                if self.first_upload_ms.is_none() {
                    self.first_upload_ms = Some(self.now_ms);
                }
                self.auto.run = None;
                self.auto.jumps_done.clear();
                self.auto.px4_repeat_reached = None;
                if self.profile == Profile::Px4Quad {
                    self.px4_mission_valid_at_ms = Some(self.now_ms + 1000);
                    self.auto.current = 0;
                    self.auto.complete = false;
                }
            }
            MissionEvent::Cleared {
                kind: ListKind::Mission,
            } => {
                self.auto = AutoExec::default();
                self.px4_mission_valid_at_ms = None;
            }
            MissionEvent::Uploaded {
                kind: ListKind::Fence,
                ..
            }
            | MissionEvent::Cleared {
                kind: ListKind::Fence,
            } => {
                self.fence = self.parse_fence();
                self.fence_breached = false;
            }
            _ => {}
        }
    }

    fn parse_fence(&self) -> Vec<FenceShape> {
        let items = self.missions.list(ListKind::Fence);
        let mut out = Vec::new();
        let mut i = 0;
        while i < items.len() {
            let it = &items[i];
            let ne = to_local_m(&self.origin, geo::e7_to_deg(it.x), geo::e7_to_deg(it.y));
            match it.command {
                MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                | MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => {
                    let n = (it.param1 as usize).max(1);
                    let vertices = items[i..(i + n).min(items.len())]
                        .iter()
                        .map(|v| to_local_m(&self.origin, geo::e7_to_deg(v.x), geo::e7_to_deg(v.y)))
                        .collect();
                    out.push(FenceShape::Polygon {
                        inclusion: it.command == MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                        vertices,
                    });
                    i += n;
                }
                MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
                | MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION => {
                    out.push(FenceShape::Circle {
                        inclusion: it.command == MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                        centre: ne,
                        radius_m: f64::from(it.param1),
                    });
                    i += 1;
                }
                _ => i += 1,
            }
        }
        out
    }

    fn fence_enabled(&self) -> bool {
        !self.fence.is_empty() && self.params.get_or("FENCE_ENABLE", 1.0) != 0.0
    }

    /// True when `p` violates no fence (inside every inclusion zone, outside every exclusion zone).
    fn fence_allows(&self, p: (f64, f64)) -> bool {
        if !self.fence_enabled() {
            return true;
        }
        self.fence.iter().all(|f| match f {
            FenceShape::Polygon {
                inclusion,
                vertices,
            } => point_in_polygon(p, vertices) == *inclusion,
            FenceShape::Circle {
                inclusion,
                centre,
                radius_m,
            } => (dist_m(p, *centre) <= *radius_m) == *inclusion,
        })
    }

    fn push_param(&mut self, index: usize) {
        let Some(p) = self.params.by_index(index) else {
            return;
        };
        let msg = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: p.value,
            param_count: self.params.len() as u16,
            param_index: index as u16,
            param_id: p.name.into(),
            param_type: if p.integer {
                MavParamType::MAV_PARAM_TYPE_INT32
            } else {
                MavParamType::MAV_PARAM_TYPE_REAL32
            },
        });
        self.outbox.push(msg);
    }

    // ----- commands -----

    fn command(&mut self, from: MavHeader, c: Command) {
        let id = c.command as u32 as u16;
        if let Some(d) = self
            .deny_commands
            .iter_mut()
            .find(|(cmd, times, _)| *cmd == id && *times > 0)
        {
            d.1 -= 1;
            let r = d.2;
            self.outbox.push(cmd_ack(c.command, r, from));
            return;
        }
        let result = self.execute(from, &c);
        self.outbox.push(cmd_ack(c.command, result, from));
        if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE && result == MavResult::MAV_RESULT_ACCEPTED
        {
            self.send_message_by_id(c.p[0] as u32);
        }
        if c.command == MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
            && result == MavResult::MAV_RESULT_ACCEPTED
        {
            self.send_message_by_id(streams::ID_AUTOPILOT_VERSION);
        }
        if c.command == MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL
            && result == MavResult::MAV_RESULT_ACCEPTED
        {
            let mid = c.p[0] as u32;
            self.outbox
                .push(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                    interval_us: self.streams.interval_us(mid),
                    message_id: mid as u16,
                }));
        }
    }

    fn execute(&mut self, _from: MavHeader, c: &Command) -> MavResult {
        use MavResult::*;
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.p[0] >= 0.5 {
                    match self.try_arm() {
                        Ok(()) => MAV_RESULT_ACCEPTED,
                        Err(r) => r,
                    }
                } else {
                    self.try_disarm(c.p[1] == FORCE_DISARM_MAGIC)
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let mode = if self.profile == Profile::Px4Quad {
                    let custom = ((c.p[1] as u32) << 16) | ((c.p[2] as u32) << 24);
                    FlightMode::from_custom(self.profile, custom)
                } else {
                    FlightMode::from_custom(self.profile, c.p[1] as u32)
                };
                match mode {
                    Some(m) => match self.set_mode(m) {
                        Ok(()) => MAV_RESULT_ACCEPTED,
                        Err(r) => r,
                    },
                    None => MAV_RESULT_UNSUPPORTED,
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.cmd_takeoff(c),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self
                .set_mode(FlightMode::Rtl)
                .map_or_else(|r| r, |()| MAV_RESULT_ACCEPTED),
            MavCmd::MAV_CMD_NAV_LAND => {
                if self.profile == Profile::ArduPlane {
                    return MAV_RESULT_UNSUPPORTED;
                }
                self.set_mode(FlightMode::Land)
                    .map_or_else(|r| r, |()| MAV_RESULT_ACCEPTED)
            }
            MavCmd::MAV_CMD_MISSION_START => self.cmd_mission_start(c),
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT => {
                if self.set_current(c.p[0].max(0.0) as u16) {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_DO_LAND_START => {
                let idx = self
                    .missions
                    .list(ListKind::Mission)
                    .iter()
                    .position(|i| i.command == MavCmd::MAV_CMD_DO_LAND_START);
                match idx {
                    Some(i) if self.armed && !self.kin.on_ground => {
                        if self.set_mode(FlightMode::Auto).is_err() {
                            return MAV_RESULT_FAILED;
                        }
                        self.jump_to(i as u16);
                        MAV_RESULT_ACCEPTED
                    }
                    _ => MAV_RESULT_FAILED,
                }
            }
            MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
                let speed = f64::from(c.p[1]);
                if speed > 0.0 {
                    self.auto.speed_override_m_s = Some(speed);
                    self.guided_speed_m_s = Some(speed);
                }
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_REPOSITION => self.cmd_reposition(c),
            MavCmd::MAV_CMD_DO_SET_HOME => {
                if c.p[0] >= 0.5 {
                    let (lat, lon) = to_global_deg(&self.origin, self.kin.north_m, self.kin.east_m);
                    self.home = GeoPoint {
                        lat_deg: lat,
                        lon_deg: lon,
                        alt_amsl_m: self.origin.alt_amsl_m + self.kin.alt_m,
                    };
                } else {
                    self.home = GeoPoint {
                        lat_deg: c.lat_deg,
                        lon_deg: c.lon_deg,
                        alt_amsl_m: f64::from(c.alt),
                    };
                }
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                if self
                    .streams
                    .set_interval(c.p[0] as u32, c.p[1], self.now_ms)
                {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_FAILED
                }
            }
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                if self.streams.can_send(c.p[0] as u32) {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_FAILED
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = c.p[0] as u32;
                if self.streams.can_send(id) || id == streams::ID_AUTOPILOT_VERSION {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_FAILED
                }
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => MAV_RESULT_ACCEPTED,
            _ => MAV_RESULT_UNSUPPORTED,
        }
    }

    fn cmd_takeoff(&mut self, c: &Command) -> MavResult {
        match self.profile {
            Profile::ArduCopter => {
                if !self.armed || self.mode != FlightMode::Guided || !self.kin.on_ground {
                    return MavResult::MAV_RESULT_FAILED;
                }
                let alt = f64::from(c.alt);
                if alt <= 0.0 {
                    return MavResult::MAV_RESULT_FAILED;
                }
                let alt_m = alt + (self.home.alt_amsl_m - self.origin.alt_amsl_m);
                self.guided = Some(GuidedTarget::Takeoff { alt_m });
                MavResult::MAV_RESULT_ACCEPTED
            }
            Profile::ArduPlane => MavResult::MAV_RESULT_UNSUPPORTED,
            Profile::Px4Quad => {
                if !self.armed || !self.kin.on_ground {
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                let alt_m = if c.alt.is_finite() {
                    f64::from(c.alt) - self.origin.alt_amsl_m
                } else {
                    self.params.get_or("MIS_TAKEOFF_ALT", 2.5)
                        + (self.home.alt_amsl_m - self.origin.alt_amsl_m)
                };
                self.mode = FlightMode::Takeoff;
                self.guided = Some(GuidedTarget::Takeoff { alt_m });
                MavResult::MAV_RESULT_ACCEPTED
            }
        }
    }

    fn cmd_mission_start(&mut self, c: &Command) -> MavResult {
        if self.profile == Profile::Px4Quad {
            let valid = self
                .px4_mission_valid_at_ms
                .is_some_and(|t| self.now_ms >= t)
                && !self.missions.list(ListKind::Mission).is_empty();
            if !valid {
                return MavResult::MAV_RESULT_DENIED;
            }
        }
        let first = c.p[0].max(0.0) as u16;
        if self.auto.complete {
            self.auto.current = 0;
            self.auto.complete = false;
        }
        match self.set_mode(FlightMode::Auto) {
            Ok(()) => {
                if first > 0 {
                    self.jump_to(first);
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            Err(r) => r,
        }
    }

    fn cmd_reposition(&mut self, c: &Command) -> MavResult {
        if !self.armed || self.kin.on_ground {
            return MavResult::MAV_RESULT_FAILED;
        }
        let (n, e) = to_local_m(&self.origin, c.lat_deg, c.lon_deg);
        if !self.fence_allows((n, e)) {
            self.text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Guided: destination outside fence",
            );
            return MavResult::MAV_RESULT_FAILED;
        }
        let alt_m = if c.alt.is_finite() {
            self.alt_from_frame(c.frame, f64::from(c.alt))
        } else {
            self.kin.alt_m
        };
        let guided_mode = if self.profile == Profile::Px4Quad {
            FlightMode::Loiter
        } else {
            FlightMode::Guided
        };
        if self.mode != guided_mode && self.set_mode(guided_mode).is_err() {
            return MavResult::MAV_RESULT_FAILED;
        }
        if c.p[0] > 0.0 {
            self.guided_speed_m_s = Some(f64::from(c.p[0]));
        }
        self.guided = Some(GuidedTarget::GoTo {
            north_m: n,
            east_m: e,
            alt_m,
        });
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn arm_failure_text(&self) -> Option<&'static str> {
        if !self.gps_ok() {
            return Some("PreArm: GPS 1: Bad fix");
        }
        match self.profile {
            Profile::ArduCopter => {
                if !self.prearm_ready() {
                    return Some("PreArm: AHRS: waiting for home");
                }
                match self.mode {
                    FlightMode::Auto | FlightMode::Rtl | FlightMode::Land => {
                        Some("Arm: Mode not armable")
                    }
                    FlightMode::Guided | FlightMode::Loiter if !self.position_ready() => {
                        Some("Arm: Need Position Estimate")
                    }
                    _ => None,
                }
            }
            Profile::ArduPlane => {
                if !self.position_ready() || self.mode == FlightMode::Initialising {
                    Some("PreArm: AHRS: waiting for home")
                } else {
                    None
                }
            }
            Profile::Px4Quad => {
                if !self.position_ready() {
                    Some("Preflight Fail: GPS not ready")
                } else {
                    None
                }
            }
        }
    }

    fn try_arm(&mut self) -> Result<(), MavResult> {
        if self.armed {
            return Ok(());
        }
        if let Some(reason) = self.arm_failure_text() {
            self.text(MavSeverity::MAV_SEVERITY_CRITICAL, reason);
            return Err(if self.profile == Profile::Px4Quad {
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            } else {
                MavResult::MAV_RESULT_FAILED
            });
        }
        self.armed = true;
        self.armed_at_ms = self.now_ms;
        self.airborne_since_arm = false;
        self.touchdown_ms = None;
        self.guided = None;
        if self.first_arm_ms.is_none() {
            self.first_arm_ms = Some(self.now_ms);
        }
        if self.profile == Profile::ArduPlane {
            self.kin.heading_rad = 0.0;
        }
        Ok(())
    }

    fn try_disarm(&mut self, force: bool) -> MavResult {
        if !self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !self.kin.on_ground && !force {
            self.text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Disarm: vehicle is flying",
            );
            return MavResult::MAV_RESULT_FAILED;
        }
        self.disarm();
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn disarm(&mut self) {
        self.armed = false;
        self.guided = None;
        self.touchdown_ms = None;
        self.airborne_since_arm = false;
        if self.auto.run.is_some()
            && matches!(
                self.auto.run,
                Some(ItemRun::Rtl) | Some(ItemRun::Active(Guidance::Land { .. }))
            )
        {
            self.auto.run = None;
        }
    }

    /// Changes mode with the firmware's rules. Refusals speak a STATUSTEXT.
    fn set_mode(&mut self, mode: FlightMode) -> Result<(), MavResult> {
        let needs_position = matches!(
            mode,
            FlightMode::Guided | FlightMode::Auto | FlightMode::Loiter | FlightMode::Rtl
        );
        match self.profile {
            Profile::ArduCopter | Profile::Px4Quad => {
                if needs_position && !self.prearm_ready() {
                    self.text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("Mode change to {} failed: requires position", mode.name()),
                    );
                    return Err(if self.profile == Profile::Px4Quad {
                        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                    } else {
                        MavResult::MAV_RESULT_FAILED
                    });
                }
            }
            Profile::ArduPlane => {
                if self.mode == FlightMode::Initialising {
                    return Err(MavResult::MAV_RESULT_FAILED);
                }
            }
        }
        if mode == FlightMode::Auto {
            if self.profile == Profile::ArduCopter
                && self.armed
                && self.kin.on_ground
                && !self.mission_starts_with_takeoff()
            {
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Auto: Missing Takeoff Cmd",
                );
                return Err(MavResult::MAV_RESULT_FAILED);
            }
            if self.profile == Profile::Px4Quad {
                let valid = self
                    .px4_mission_valid_at_ms
                    .is_some_and(|t| self.now_ms >= t);
                if !valid {
                    return Err(MavResult::MAV_RESULT_DENIED);
                }
            }
        }
        if mode == self.mode {
            return Ok(());
        }
        self.enter_mode(mode);
        Ok(())
    }

    fn mission_starts_with_takeoff(&self) -> bool {
        let first = if self.is_ap() { 1 } else { 0 };
        self.missions
            .list(ListKind::Mission)
            .iter()
            .skip(first)
            .find(|i| is_nav(i.command as u32))
            .is_some_and(|i| i.command == MavCmd::MAV_CMD_NAV_TAKEOFF)
    }

    fn enter_mode(&mut self, mode: FlightMode) {
        self.mode = mode;
        self.hold_point = (self.kin.north_m, self.kin.east_m, self.kin.alt_m);
        self.rtl = None;
        if mode != FlightMode::Takeoff {
            self.guided = None;
        }
        self.plane_mem = PlaneMemory::default();
        match mode {
            FlightMode::Rtl => self.rtl = Some(self.new_rtl()),
            FlightMode::Auto => {
                if self.auto.complete {
                    self.auto.current = 0;
                    self.auto.complete = false;
                }
                self.auto.run = None;
                self.auto.px4_repeat_reached = None;
            }
            _ => {}
        }
    }

    fn new_rtl(&self) -> Rtl {
        let here = self.kin.pos_ne();
        let mut target = self.home_local();
        if self.is_ap() {
            let include_home = self.params.get_or("RALLY_INCL_HOME", 1.0) != 0.0;
            let mut best = if include_home {
                Some(dist_m(here, target))
            } else {
                None
            };
            for r in self.missions.list(ListKind::Rally) {
                let p = to_local_m(&self.origin, geo::e7_to_deg(r.x), geo::e7_to_deg(r.y));
                let d = dist_m(here, p);
                if best.is_none_or(|b| d < b) {
                    best = Some(d);
                    target = p;
                }
            }
        }
        let home_off = self.home.alt_amsl_m - self.origin.alt_amsl_m;
        let (alt_m, stage) = match self.profile {
            Profile::ArduCopter => (
                (self.params.get_or("RTL_ALT", 1500.0) / 100.0 + home_off).max(self.kin.alt_m),
                RtlStage::Climb,
            ),
            Profile::Px4Quad => (
                (self.params.get_or("RTL_RETURN_ALT", 60.0) + home_off).max(self.kin.alt_m),
                RtlStage::Climb,
            ),
            Profile::ArduPlane => {
                let p = self.params.get_or("ALT_HOLD_RTL", 10000.0);
                let alt = if p < 0.0 {
                    self.kin.alt_m
                } else {
                    p / 100.0 + home_off
                };
                (alt, RtlStage::Circle)
            }
        };
        Rtl {
            stage,
            target,
            alt_m,
            start: here,
        }
    }

    // ----- mission navigation -----

    fn first_index(&self) -> u16 {
        if self.is_ap() { 1 } else { 0 }
    }

    fn set_current(&mut self, seq: u16) -> bool {
        let count = self.missions.wire_count(ListKind::Mission);
        if seq >= count || count == 0 {
            return false;
        }
        self.jump_to(seq.max(self.first_index()));
        true
    }

    fn jump_to(&mut self, seq: u16) {
        self.auto.current = seq;
        self.auto.run = None;
        self.auto.complete = false;
        self.auto.px4_repeat_reached = None;
        self.rtl = None;
    }

    fn item_target(&self, it: &Item) -> (f64, f64, f64) {
        let (n, e) = if it.x == 0 && it.y == 0 {
            self.kin.pos_ne()
        } else {
            to_local_m(&self.origin, geo::e7_to_deg(it.x), geo::e7_to_deg(it.y))
        };
        let alt = if it.z == 0.0 && it.command != MavCmd::MAV_CMD_NAV_LAND {
            self.kin.alt_m
        } else {
            self.alt_from_frame(it.frame, f64::from(it.z))
        };
        (n, e, alt)
    }

    fn cruise_speed(&self) -> f64 {
        match self.profile {
            Profile::ArduCopter => self.params.get_or("WPNAV_SPEED", 1000.0) / 100.0,
            Profile::ArduPlane => self.params.get_or("AIRSPEED_CRUISE", 22.0),
            Profile::Px4Quad => self.params.get_or("MPC_XY_CRUISE", 5.0),
        }
    }

    fn wp_radius(&self, it: &Item) -> f64 {
        if it.param2 > 0.0 && self.profile != Profile::Px4Quad {
            return f64::from(it.param2);
        }
        match self.profile {
            Profile::ArduCopter => self.params.get_or("WPNAV_RADIUS", 200.0) / 100.0,
            Profile::ArduPlane => self.params.get_or("WP_RADIUS", 90.0),
            Profile::Px4Quad => self.params.get_or("NAV_ACC_RAD", 2.0),
        }
    }

    fn loiter_radius(&self, it: Option<&Item>) -> f64 {
        if let Some(it) = it
            && it.param3.abs() > 1.0
        {
            return f64::from(it.param3.abs());
        }
        self.params.get_or("WP_LOITER_RAD", 80.0)
    }

    fn hold_guidance(&self, n: f64, e: f64, alt: f64, it: Option<&Item>) -> Guidance {
        if self.profile == Profile::ArduPlane {
            Guidance::Loiter {
                north_m: n,
                east_m: e,
                alt_m: alt,
                radius_m: self.loiter_radius(it),
            }
        } else {
            Guidance::GoTo {
                north_m: n,
                east_m: e,
                alt_m: alt,
                speed_m_s: self.cruise_speed(),
            }
        }
    }

    fn send_reached(&mut self, seq: u16) {
        self.outbox.push(MavMessage::MISSION_ITEM_REACHED(
            MISSION_ITEM_REACHED_DATA { seq },
        ));
    }

    fn auto_guidance(&mut self) -> Guidance {
        if !self.armed {
            return Guidance::Idle;
        }
        let items: Vec<Item> = self.missions.list(ListKind::Mission).to_vec();
        if self.auto.current < self.first_index() {
            self.auto.current = self.first_index();
        }
        for _ in 0..64 {
            if self.auto.complete {
                return self.hold_guidance(
                    self.hold_point.0,
                    self.hold_point.1,
                    self.hold_point.2,
                    None,
                );
            }
            let cur = self.auto.current;
            let Some(it) = items.get(usize::from(cur)).cloned() else {
                self.mission_end(items.len());
                if self.mode != FlightMode::Auto {
                    return self.mode_guidance_simple();
                }
                continue;
            };
            let cmd = it.command as u32;
            if !is_nav(cmd) {
                self.do_command(&it);
                if self.auto.current == cur {
                    self.auto.current = cur + 1;
                }
                continue;
            }
            if self.auto.run.is_none() {
                let run = self.start_item(&it);
                self.auto.run = Some(run);
            }
            match self.verify_item(&it) {
                Some(g) => return g,
                None => {
                    self.send_reached(cur);
                    self.auto.run = None;
                    self.rtl = None;
                    if self.auto.current == cur {
                        self.auto.current = cur + 1;
                    }
                    if !self.armed {
                        return Guidance::Idle;
                    }
                }
            }
        }
        self.hold_guidance(self.kin.north_m, self.kin.east_m, self.kin.alt_m, None)
    }

    fn mode_guidance_simple(&self) -> Guidance {
        self.hold_guidance(self.kin.north_m, self.kin.east_m, self.kin.alt_m, None)
    }

    fn do_command(&mut self, it: &Item) {
        match it.command {
            MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
                if it.param2 > 0.0 {
                    self.auto.speed_override_m_s = Some(f64::from(it.param2));
                }
            }
            MavCmd::MAV_CMD_DO_JUMP => {
                let target = it.param1.max(0.0) as u16;
                let repeat = it.param2 as i32;
                let done = self.auto.jumps_done.entry(it.seq).or_insert(0);
                if repeat < 0 || i32::from(*done) < repeat {
                    *done += 1;
                    self.auto.current = target.max(self.first_index());
                    self.auto.run = None;
                }
            }
            _ => {}
        }
    }

    fn start_item(&mut self, it: &Item) -> ItemRun {
        let (n, e, alt) = self.item_target(it);
        let speed = self
            .auto
            .speed_override_m_s
            .unwrap_or_else(|| self.cruise_speed());
        match it.command {
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                self.plane_mem = PlaneMemory::default();
                let alt = self.alt_from_frame(it.frame, f64::from(it.z));
                ItemRun::Active(Guidance::Takeoff { alt_m: alt })
            }
            MavCmd::MAV_CMD_NAV_LAND => {
                self.plane_mem = PlaneMemory::default();
                if self.profile.is_multirotor() && dist_m(self.kin.pos_ne(), (n, e)) > 2.0 {
                    ItemRun::Approach { n, e }
                } else {
                    ItemRun::Active(Guidance::Land {
                        north_m: n,
                        east_m: e,
                    })
                }
            }
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                self.rtl = Some(self.new_rtl());
                ItemRun::Rtl
            }
            MavCmd::MAV_CMD_NAV_LOITER_UNLIM
            | MavCmd::MAV_CMD_NAV_LOITER_TIME
            | MavCmd::MAV_CMD_NAV_LOITER_TURNS
            | MavCmd::MAV_CMD_NAV_WAYPOINT => ItemRun::Active(Guidance::GoTo {
                north_m: n,
                east_m: e,
                alt_m: alt,
                speed_m_s: speed,
            }),
            MavCmd::MAV_CMD_NAV_DELAY => ItemRun::Holding {
                until_ms: self.now_ms + (it.param1.max(0.0) * 1000.0) as u64,
                g: self.hold_guidance(self.kin.north_m, self.kin.east_m, self.kin.alt_m, None),
            },
            _ => ItemRun::Active(Guidance::GoTo {
                north_m: n,
                east_m: e,
                alt_m: alt,
                speed_m_s: speed,
            }),
        }
    }

    /// Returns the guidance while the item runs, or None when it is complete.
    fn verify_item(&mut self, it: &Item) -> Option<Guidance> {
        let run = self.auto.run?;
        let (n, e, alt) = self.item_target_fixed(it);
        match run {
            ItemRun::Active(g) => match it.command {
                MavCmd::MAV_CMD_NAV_TAKEOFF => {
                    let Guidance::Takeoff { alt_m } = g else {
                        return None;
                    };
                    let tol = if self.profile == Profile::ArduPlane {
                        1.0
                    } else {
                        0.3
                    };
                    if !self.kin.on_ground && self.kin.alt_m >= alt_m - tol {
                        None
                    } else {
                        Some(g)
                    }
                }
                MavCmd::MAV_CMD_NAV_LAND => {
                    if self.kin.on_ground
                        && self.airborne_since_arm
                        && self.kin.ground_speed_m_s() < 0.5
                    {
                        None
                    } else {
                        Some(g)
                    }
                }
                MavCmd::MAV_CMD_NAV_LOITER_UNLIM => {
                    if self.arrived(it, n, e, alt) {
                        let hg = self.hold_guidance(n, e, alt, Some(it));
                        self.auto.run = Some(ItemRun::Holding {
                            until_ms: u64::MAX,
                            g: hg,
                        });
                        Some(hg)
                    } else {
                        Some(g)
                    }
                }
                _ => {
                    if self.arrived(it, n, e, alt) {
                        let hold_s = match it.command {
                            MavCmd::MAV_CMD_NAV_WAYPOINT if self.profile != Profile::ArduPlane => {
                                f64::from(it.param1.max(0.0))
                            }
                            MavCmd::MAV_CMD_NAV_LOITER_TIME => f64::from(it.param1.max(0.0)),
                            MavCmd::MAV_CMD_NAV_LOITER_TURNS => {
                                let r = self.loiter_radius(Some(it));
                                let v = self.cruise_speed().max(1.0);
                                f64::from(it.param1.max(0.0)) * std::f64::consts::TAU * r / v
                            }
                            _ => 0.0,
                        };
                        if hold_s <= 0.0 {
                            return None;
                        }
                        let hg = self.hold_guidance(n, e, alt, Some(it));
                        self.auto.run = Some(ItemRun::Holding {
                            until_ms: self.now_ms + (hold_s * 1000.0) as u64,
                            g: hg,
                        });
                        Some(hg)
                    } else {
                        Some(g)
                    }
                }
            },
            ItemRun::Holding { until_ms, g } => {
                if self.now_ms >= until_ms {
                    None
                } else {
                    Some(g)
                }
            }
            ItemRun::Approach { n, e } => {
                if dist_m(self.kin.pos_ne(), (n, e)) <= 1.0 {
                    let g = Guidance::Land {
                        north_m: n,
                        east_m: e,
                    };
                    self.auto.run = Some(ItemRun::Active(g));
                    Some(g)
                } else {
                    Some(Guidance::GoTo {
                        north_m: n,
                        east_m: e,
                        alt_m: self.kin.alt_m,
                        speed_m_s: self.cruise_speed(),
                    })
                }
            }
            ItemRun::Rtl => {
                if !self.armed {
                    return None;
                }
                Some(self.rtl_guidance())
            }
        }
    }

    /// Item target with `0,0` / zero altitude frozen at item start (stored in the run's guidance).
    fn item_target_fixed(&self, it: &Item) -> (f64, f64, f64) {
        if let Some(ItemRun::Active(Guidance::GoTo {
            north_m,
            east_m,
            alt_m,
            ..
        })) = self.auto.run
        {
            return (north_m, east_m, alt_m);
        }
        if let Some(ItemRun::Holding {
            g:
                Guidance::GoTo {
                    north_m,
                    east_m,
                    alt_m,
                    ..
                },
            ..
        }) = self.auto.run
        {
            return (north_m, east_m, alt_m);
        }
        if let Some(ItemRun::Holding {
            g:
                Guidance::Loiter {
                    north_m,
                    east_m,
                    alt_m,
                    ..
                },
            ..
        }) = self.auto.run
        {
            return (north_m, east_m, alt_m);
        }
        self.item_target(it)
    }

    fn arrived(&self, it: &Item, n: f64, e: f64, alt: f64) -> bool {
        let r = self.wp_radius(it);
        let dh = dist_m(self.kin.pos_ne(), (n, e));
        if self.profile == Profile::ArduPlane {
            dh <= r
        } else {
            (dh * dh + (alt - self.kin.alt_m).powi(2)).sqrt() <= r
        }
    }

    fn mission_end(&mut self, len: usize) {
        self.auto.complete = true;
        self.auto.run = None;
        self.hold_point = (self.kin.north_m, self.kin.east_m, self.kin.alt_m);
        if self.auto.current as usize >= len && len > 0 {
            self.auto.current = (len - 1) as u16;
        }
        match self.profile {
            Profile::ArduCopter => {}
            Profile::ArduPlane => {
                if self.armed && !self.kin.on_ground {
                    self.text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "Mission complete, changing mode to RTL",
                    );
                    self.enter_mode(FlightMode::Rtl);
                }
            }
            Profile::Px4Quad => {
                if len > 0 {
                    self.auto.px4_repeat_reached = Some((len - 1) as u16);
                    self.auto.px4_last_repeat_ms = self.now_ms;
                }
                if self.armed && !self.kin.on_ground {
                    self.enter_mode(FlightMode::Loiter);
                }
            }
        }
    }

    fn rtl_guidance(&mut self) -> Guidance {
        let Some(mut rtl) = self.rtl else {
            return self.mode_guidance_simple();
        };
        let speed = self.cruise_speed();
        let g = loop {
            match rtl.stage {
                RtlStage::Climb => {
                    if self.kin.alt_m >= rtl.alt_m - 0.5 {
                        rtl.stage = RtlStage::Return;
                        continue;
                    }
                    break Guidance::GoTo {
                        north_m: rtl.start.0,
                        east_m: rtl.start.1,
                        alt_m: rtl.alt_m,
                        speed_m_s: speed,
                    };
                }
                RtlStage::Return => {
                    if dist_m(self.kin.pos_ne(), rtl.target) <= 2.0 {
                        let loiter_ms = if self.profile == Profile::ArduCopter {
                            self.params.get_or("RTL_LOIT_TIME", 5000.0) as u64
                        } else {
                            0
                        };
                        rtl.stage = RtlStage::LoiterAbove {
                            until_ms: self.now_ms + loiter_ms,
                        };
                        continue;
                    }
                    break Guidance::GoTo {
                        north_m: rtl.target.0,
                        east_m: rtl.target.1,
                        alt_m: rtl.alt_m,
                        speed_m_s: speed,
                    };
                }
                RtlStage::LoiterAbove { until_ms } => {
                    if self.now_ms >= until_ms {
                        rtl.stage = RtlStage::Descend;
                        continue;
                    }
                    break Guidance::GoTo {
                        north_m: rtl.target.0,
                        east_m: rtl.target.1,
                        alt_m: rtl.alt_m,
                        speed_m_s: speed,
                    };
                }
                RtlStage::Descend => {
                    break Guidance::Land {
                        north_m: rtl.target.0,
                        east_m: rtl.target.1,
                    };
                }
                RtlStage::Circle => {
                    let r = match self.params.get_or("RTL_RADIUS", 0.0) {
                        x if x.abs() > 1.0 => x.abs(),
                        _ => self.params.get_or("WP_LOITER_RAD", 80.0),
                    };
                    break Guidance::Loiter {
                        north_m: rtl.target.0,
                        east_m: rtl.target.1,
                        alt_m: rtl.alt_m,
                        radius_m: r,
                    };
                }
            }
        };
        self.rtl = Some(rtl);
        g
    }

    fn guidance(&mut self) -> Guidance {
        if !self.armed {
            return Guidance::Idle;
        }
        let speed = self.guided_speed_m_s.unwrap_or_else(|| self.cruise_speed());
        match self.mode {
            FlightMode::Stabilize | FlightMode::Initialising => {
                if self.kin.on_ground {
                    Guidance::Idle
                } else {
                    self.hold_guidance(
                        self.hold_point.0,
                        self.hold_point.1,
                        self.hold_point.2,
                        None,
                    )
                }
            }
            FlightMode::Manual => {
                if self.kin.on_ground {
                    Guidance::Idle
                } else {
                    let h = self.kin.heading_rad;
                    Guidance::GoTo {
                        north_m: self.kin.north_m + 1000.0 * h.cos(),
                        east_m: self.kin.east_m + 1000.0 * h.sin(),
                        alt_m: self.kin.alt_m,
                        speed_m_s: self.cruise_speed(),
                    }
                }
            }
            FlightMode::Guided | FlightMode::Loiter | FlightMode::Takeoff => match self.guided {
                Some(GuidedTarget::Takeoff { alt_m }) => {
                    if !self.kin.on_ground && self.kin.alt_m >= alt_m - 0.3 {
                        self.guided = None;
                        self.hold_point = (self.kin.north_m, self.kin.east_m, alt_m);
                        if self.mode == FlightMode::Takeoff {
                            self.mode = FlightMode::Loiter;
                        }
                        self.hold_guidance(self.hold_point.0, self.hold_point.1, alt_m, None)
                    } else {
                        Guidance::Takeoff { alt_m }
                    }
                }
                Some(GuidedTarget::GoTo {
                    north_m,
                    east_m,
                    alt_m,
                }) => {
                    if self.kin.on_ground {
                        Guidance::Idle
                    } else if self.profile == Profile::ArduPlane {
                        Guidance::Loiter {
                            north_m,
                            east_m,
                            alt_m,
                            radius_m: self.loiter_radius(None),
                        }
                    } else {
                        Guidance::GoTo {
                            north_m,
                            east_m,
                            alt_m,
                            speed_m_s: speed,
                        }
                    }
                }
                None => {
                    if self.kin.on_ground {
                        Guidance::Idle
                    } else {
                        self.hold_guidance(
                            self.hold_point.0,
                            self.hold_point.1,
                            self.hold_point.2,
                            None,
                        )
                    }
                }
            },
            FlightMode::Land => {
                if self.profile == Profile::ArduPlane {
                    self.hold_guidance(
                        self.hold_point.0,
                        self.hold_point.1,
                        self.hold_point.2,
                        None,
                    )
                } else if self.kin.on_ground && !self.airborne_since_arm {
                    Guidance::Idle
                } else {
                    Guidance::Land {
                        north_m: self.hold_point.0,
                        east_m: self.hold_point.1,
                    }
                }
            }
            FlightMode::Rtl => {
                if self.kin.on_ground && !self.airborne_since_arm {
                    Guidance::Idle
                } else {
                    self.rtl_guidance()
                }
            }
            FlightMode::Auto => self.auto_guidance(),
        }
    }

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
        self.pilot_actions();
        self.scenario_pushes();

        let g = self.guidance();
        let drift = self.drift();
        if let Some(p) = self.push {
            let here = self.kin.pos_ne();
            let d = dist_m(here, p.target);
            if d <= 1.0 {
                self.push = None;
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
                &mut self.plane_mem,
                &g,
                &self.limits,
                cruise,
                drift,
                STEP_S,
            );
        } else {
            let mut lim = self.limits;
            if self.profile == Profile::ArduCopter {
                lim.climb_m_s = self.params.get_or("WPNAV_SPEED_UP", 250.0) / 100.0;
                lim.descent_m_s = self.params.get_or("WPNAV_SPEED_DN", 150.0) / 100.0;
                lim.land_speed_m_s = self.params.get_or("LAND_SPEED", 50.0) / 100.0;
                lim.accel_m_s2 = self.params.get_or("WPNAV_ACCEL", 250.0) / 100.0;
            } else {
                lim.climb_m_s = self.params.get_or("MPC_Z_VEL_MAX_UP", 3.0);
                lim.descent_m_s = self.params.get_or("MPC_Z_VEL_MAX_DN", 1.5);
                lim.land_speed_m_s = self.params.get_or("MPC_LAND_SPEED", 0.7);
            }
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
    }

    fn drift(&self) -> Drift {
        let Some(w) = self.scenario.wind else {
            return Drift::default();
        };
        let to = (w.from_deg + 180.0).to_radians();
        let d = Drift {
            vn_m_s: w.speed_m_s * to.cos(),
            ve_m_s: w.speed_m_s * to.sin(),
        };
        let position_hold = self.gps_ok();
        if self.profile == Profile::ArduPlane || !position_hold {
            if self.kin.on_ground {
                Drift::default()
            } else {
                d
            }
        } else {
            Drift::default()
        }
    }

    fn after_physics(&mut self) {
        if !self.armed {
            return;
        }
        if self.kin.alt_m > 1.0 && !self.kin.on_ground {
            self.airborne_since_arm = true;
        }
        // Touchdown after flight: disarm like ArduPilot's land detector / PX4 COM_DISARM_LAND.
        if self.kin.on_ground && self.airborne_since_arm {
            let stopped = self.kin.ground_speed_m_s() < 0.5;
            if stopped && self.touchdown_ms.is_none() {
                self.touchdown_ms = Some(self.now_ms);
            }
            let delay_ms = match self.profile {
                Profile::ArduCopter => 1000,
                Profile::ArduPlane => {
                    (self.params.get_or("LAND_DISARMDELAY", 20.0) * 1000.0) as u64
                }
                Profile::Px4Quad => (self.params.get_or("COM_DISARM_LAND", 2.0) * 1000.0) as u64,
            };
            if let Some(t) = self.touchdown_ms
                && self.now_ms >= t + delay_ms
            {
                if self.profile == Profile::ArduPlane
                    && let Some(ItemRun::Active(Guidance::Land { .. })) = self.auto.run
                {
                    // Let the NAV_LAND item complete first.
                    return;
                }
                self.disarm();
                if self.is_ap() {
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "Disarming motors");
                }
            }
            return;
        }
        // Armed on the ground without taking off: DISARM_DELAY (copter) / COM_DISARM_PRFLT (PX4).
        if self.kin.on_ground && !self.airborne_since_arm && self.kin.vu_m_s <= 0.0 {
            let delay_s = match self.profile {
                Profile::ArduCopter => self.params.get_or("DISARM_DELAY", 10.0),
                Profile::Px4Quad => self.params.get_or("COM_DISARM_PRFLT", 10.0),
                Profile::ArduPlane => 0.0,
            };
            let taking_off = matches!(self.guided, Some(GuidedTarget::Takeoff { .. }))
                || (self.mode == FlightMode::Auto && self.auto.run.is_some());
            if taking_off {
                self.armed_at_ms = self.now_ms;
            }
            if delay_s > 0.0 && self.now_ms >= self.armed_at_ms + (delay_s * 1000.0) as u64 {
                self.disarm();
                if self.is_ap() {
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "Disarming motors");
                }
            }
        }
    }

    fn battery(&mut self) {
        let base_a = if !self.armed {
            0.0
        } else if self.kin.on_ground {
            if self.profile == Profile::ArduPlane && self.kin.airspeed_m_s > 0.5 {
                25.0
            } else {
                2.0
            }
        } else if self.profile == Profile::ArduPlane {
            15.0
        } else {
            28.0
        };
        self.current_a = base_a * self.scenario.battery.drain_multiplier.unwrap_or(1.0);
        self.consumed_mah += self.current_a * STEP_S / 3.6;
    }

    fn failsafes(&mut self) {
        let flying = self.armed && !self.kin.on_ground;
        // Fence.
        if flying && self.fence_enabled() {
            let ok = self.fence_allows(self.kin.pos_ne());
            if !ok && !self.fence_breached {
                self.fence_breached = true;
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "Fence Breached");
                let action = self.params.get_or("FENCE_ACTION", 1.0);
                if action != 0.0 && !matches!(self.mode, FlightMode::Rtl | FlightMode::Land) {
                    let target = if self.profile == Profile::Px4Quad {
                        FlightMode::Loiter
                    } else {
                        FlightMode::Rtl
                    };
                    self.enter_mode(target);
                }
            } else if ok {
                self.fence_breached = false;
            }
        }
        // GCS heartbeat failsafe: only MAV_GCS_SYSID traffic counts.
        let fs_name = if self.profile == Profile::ArduPlane {
            "FS_GCS_ENABL"
        } else {
            "FS_GCS_ENABLE"
        };
        if self.is_ap() && flying && self.params.get_or(fs_name, 0.0) != 0.0 {
            let timeout_s = self
                .params
                .get_or("FS_GCS_TIMEOUT", self.params.get_or("FS_LONG_TIMEOUT", 5.0));
            if let Some(last) = self.last_gcs_heartbeat_ms {
                let lost = self.now_ms.saturating_sub(last) as f64 > timeout_s * 1000.0;
                if lost && !self.gcs_failsafe {
                    self.gcs_failsafe = true;
                    self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "GCS Failsafe On");
                    if !matches!(self.mode, FlightMode::Rtl | FlightMode::Land) {
                        self.enter_mode(FlightMode::Rtl);
                    }
                } else if !lost && self.gcs_failsafe {
                    self.gcs_failsafe = false;
                    self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "GCS Failsafe Cleared");
                }
            }
        }
        // GPS loss: multirotors lose position hold and land after 5 s without GPS.
        if self.gps_ok() {
            self.gps_lost_since_ms = None;
        } else {
            let since = *self.gps_lost_since_ms.get_or_insert(self.now_ms);
            if flying
                && self.profile.is_multirotor()
                && self.now_ms >= since + 5000
                && self.mode != FlightMode::Land
            {
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "EKF Failsafe: changed to LAND Mode",
                );
                self.enter_mode(FlightMode::Land);
            }
        }
    }

    fn readiness_events(&mut self) {
        if self.profile == Profile::ArduPlane
            && self.mode == FlightMode::Initialising
            && self.now_ms >= PLANE_INIT_MS
        {
            self.mode = FlightMode::Manual;
        }
        if !self.announced_prearm && self.time_s() >= self.readiness.prearm_s {
            self.announced_prearm = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 origin set");
        }
        if !self.announced_position && self.time_s() >= self.readiness.position_s {
            self.announced_position = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS");
        }
    }

    fn pilot_actions(&mut self) {
        for i in 0..self.scenario.pilot.len() {
            if self.pilot_fired[i] {
                continue;
            }
            let action = self.scenario.pilot[i].clone();
            let base_ms = match action.at {
                Trigger::Boot(_) => Some(0),
                Trigger::Ready(_) => Some((self.readiness.position_s * 1000.0) as u64),
                Trigger::MissionUploaded(_) => self.first_upload_ms,
                Trigger::Armed(_) => self.first_arm_ms,
            };
            let Some(base) = base_ms else { continue };
            if self.now_ms < base + action.at.delay().as_millis() as u64 {
                continue;
            }
            self.pilot_fired[i] = true;
            match action.action {
                PilotKind::Arm => {
                    let _ = self.try_arm();
                }
                PilotKind::Disarm => {
                    let _ = self.try_disarm(false);
                }
                PilotKind::Mode => {
                    if let Some(m) = action.mode.as_deref().and_then(FlightMode::from_name) {
                        let _ = self.set_mode(m);
                    }
                }
            }
        }
    }

    fn scenario_pushes(&mut self) {
        let now = self.now_ms;
        let mut i = 0;
        while i < self.pending_pushes.len() {
            if now >= self.pending_pushes[i].at.as_millis() as u64 {
                let p = self.pending_pushes.remove(i);
                self.push = Some(Push {
                    target: to_local_m(&self.origin, p.lat, p.lon),
                    speed_m_s: p.speed_m_s.max(0.1),
                });
            } else {
                i += 1;
            }
        }
    }

    fn report_current(&mut self) {
        let cur = self.auto.current;
        if self.last_reported_current != Some(cur) {
            self.last_reported_current = Some(cur);
            if !self.missions.list(ListKind::Mission).is_empty() {
                self.send_message_by_id(streams::ID_MISSION_CURRENT);
            }
        }
        if let Some(seq) = self.auto.px4_repeat_reached
            && self.now_ms >= self.auto.px4_last_repeat_ms + 1000
        {
            self.auto.px4_last_repeat_ms = self.now_ms;
            self.send_reached(seq);
        }
    }

    fn periodic(&mut self) {
        for id in self.streams.due(self.now_ms) {
            self.send_message_by_id(id);
        }
        if self.is_ap() && self.now_ms.is_multiple_of(10_000) {
            self.outbox.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: (self.now_ms * 1_000_000) as i64,
                target_system: 0,
                target_component: 0,
            }));
        }
    }

    // ----- outbound message builders -----

    fn send_message_by_id(&mut self, id: u32) {
        if let Some(m) = self.build(id) {
            self.outbox.push(m);
        }
    }

    fn sensors(&self) -> (MavSysStatusSensor, MavSysStatusSensor, MavSysStatusSensor) {
        use MavSysStatusSensor as S;
        let mut present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S::MAV_SYS_STATUS_SENSOR_3D_MAG
            | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | S::MAV_SYS_STATUS_SENSOR_GPS
            | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | S::MAV_SYS_STATUS_AHRS
            | S::MAV_SYS_STATUS_SENSOR_BATTERY
            | S::MAV_SYS_STATUS_PREARM_CHECK;
        if self.profile == Profile::ArduPlane {
            present |= S::MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE;
        }
        if !self.fence.is_empty() {
            present |= S::MAV_SYS_STATUS_GEOFENCE;
        }
        let mut enabled = present;
        if !self.armed {
            enabled.remove(S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS);
        }
        if !self.fence_enabled() {
            enabled.remove(S::MAV_SYS_STATUS_GEOFENCE);
        }
        let mut health = present;
        if !self.gps_ok() {
            health.remove(S::MAV_SYS_STATUS_SENSOR_GPS);
        }
        // AHRS health is the EKF's own health (`AP_AHRS::healthy`), which GPS loss does not touch.
        if self.ekf_report().stage == ekf::EkfStage::Uninitialised {
            health.remove(S::MAV_SYS_STATUS_AHRS);
        }
        let prearm_ok = self.armed
            || (self.prearm_ready()
                && self
                    .arm_failure_text()
                    .is_none_or(|t| t.starts_with("Arm:")));
        if !prearm_ok {
            health.remove(S::MAV_SYS_STATUS_PREARM_CHECK);
        }
        if self.fence_breached {
            health.remove(S::MAV_SYS_STATUS_GEOFENCE);
        }
        (present, enabled, health)
    }

    fn build(&self, id: u32) -> Option<MavMessage> {
        let (lat, lon) = to_global_deg(&self.origin, self.kin.north_m, self.kin.east_m);
        let alt_amsl = self.origin.alt_amsl_m + self.kin.alt_m;
        let heading_deg = self.kin.heading_rad.to_degrees().rem_euclid(360.0);
        let time_boot_ms = self.now_ms as u32;
        let remaining = self.battery_remaining_pct() as i8;
        let voltage_mv = (self.battery_voltage_v() * 1000.0) as u16;
        let current_ca = (self.current_a * 100.0) as i16;
        Some(match id {
            streams::ID_HEARTBEAT => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: self.mode.custom_mode(self.profile),
                mavtype: if self.profile == Profile::ArduPlane {
                    MavType::MAV_TYPE_FIXED_WING
                } else {
                    MavType::MAV_TYPE_QUADROTOR
                },
                autopilot: if self.profile == Profile::Px4Quad {
                    MavAutopilot::MAV_AUTOPILOT_PX4
                } else {
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
                },
                base_mode: self.mode.base_mode(self.profile, self.armed),
                system_status: if self.armed {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                },
                mavlink_version: 3,
            }),
            streams::ID_SYS_STATUS => {
                let (present, enabled, health) = self.sensors();
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: present,
                    onboard_control_sensors_enabled: enabled,
                    onboard_control_sensors_health: health,
                    load: 200,
                    voltage_battery: voltage_mv,
                    current_battery: current_ca,
                    battery_remaining: remaining,
                    ..Default::default()
                })
            }
            streams::ID_SYSTEM_TIME => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: self.boot_unix_us + self.now_ms * 1000,
                time_boot_ms,
            }),
            streams::ID_GPS_RAW_INT => {
                let ok = self.gps_ok();
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec: self.now_ms * 1000,
                    lat: if ok { deg_to_e7(lat) } else { 0 },
                    lon: if ok { deg_to_e7(lon) } else { 0 },
                    alt: if ok { (alt_amsl * 1000.0) as i32 } else { 0 },
                    eph: if ok { 121 } else { u16::MAX },
                    epv: if ok { 200 } else { u16::MAX },
                    vel: (self.kin.ground_speed_m_s() * 100.0) as u16,
                    cog: (self
                        .kin
                        .ve_m_s
                        .atan2(self.kin.vn_m_s)
                        .to_degrees()
                        .rem_euclid(360.0)
                        * 100.0) as u16,
                    fix_type: if ok {
                        GpsFixType::GPS_FIX_TYPE_3D_FIX
                    } else {
                        GpsFixType::GPS_FIX_TYPE_NO_FIX
                    },
                    satellites_visible: if ok { 10 } else { 0 },
                    ..Default::default()
                })
            }
            streams::ID_ATTITUDE => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                roll: self.kin.roll_rad as f32,
                pitch: self.kin.pitch_rad as f32,
                yaw: geo::wrap_pi(self.kin.heading_rad) as f32,
                rollspeed: 0.0,
                pitchspeed: 0.0,
                yawspeed: self.kin.yaw_rate_rad_s as f32,
            }),
            streams::ID_GLOBAL_POSITION_INT => {
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat: deg_to_e7(lat),
                    lon: deg_to_e7(lon),
                    alt: (alt_amsl * 1000.0).round() as i32,
                    relative_alt: (self.rel_home_alt() * 1000.0).round() as i32,
                    vx: (self.kin.vn_m_s * 100.0) as i16,
                    vy: (self.kin.ve_m_s * 100.0) as i16,
                    vz: (-self.kin.vu_m_s * 100.0) as i16,
                    hdg: (heading_deg * 100.0) as u16,
                })
            }
            streams::ID_MISSION_CURRENT => {
                let count = self.missions.wire_count(ListKind::Mission);
                let state = if count == 0 || (self.is_ap() && count <= 1) {
                    MissionState::MISSION_STATE_NO_MISSION
                } else if self.auto.complete {
                    MissionState::MISSION_STATE_COMPLETE
                } else if self.mode == FlightMode::Auto && self.armed {
                    MissionState::MISSION_STATE_ACTIVE
                } else if self.auto.current > self.first_index() {
                    MissionState::MISSION_STATE_PAUSED
                } else {
                    MissionState::MISSION_STATE_NOT_STARTED
                };
                MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                    seq: self.auto.current,
                    total: count,
                    mission_state: state,
                    mission_mode: u8::from(self.mode == FlightMode::Auto),
                    ..Default::default()
                })
            }
            streams::ID_VFR_HUD => MavMessage::VFR_HUD(VFR_HUD_DATA {
                airspeed: self.kin.airspeed_m_s as f32,
                groundspeed: self.kin.ground_speed_m_s() as f32,
                alt: alt_amsl as f32,
                climb: self.kin.vu_m_s as f32,
                heading: heading_deg as i16,
                throttle: if self.armed && !self.kin.on_ground {
                    45
                } else {
                    0
                },
            }),
            streams::ID_BATTERY_STATUS => {
                let mut voltages = [u16::MAX; 10];
                voltages[0] = voltage_mv;
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: self.consumed_mah as i32,
                    energy_consumed: (self.consumed_mah * 12.6 * 3.6 / 100.0) as i32,
                    temperature: i16::MAX,
                    voltages,
                    current_battery: current_ca,
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                    battery_remaining: remaining,
                    charge_state: match remaining {
                        r if r <= 10 => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_CRITICAL,
                        r if r <= 20 => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_LOW,
                        _ => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
                    },
                    ..Default::default()
                })
            }
            streams::ID_HOME_POSITION => {
                let (hn, he) = self.home_local();
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: deg_to_e7(self.home.lat_deg),
                    longitude: deg_to_e7(self.home.lon_deg),
                    altitude: (self.home.alt_amsl_m * 1000.0).round() as i32,
                    x: hn as f32,
                    y: he as f32,
                    z: -(self.home.alt_amsl_m - self.origin.alt_amsl_m) as f32,
                    q: [1.0, 0.0, 0.0, 0.0],
                    time_usec: self.now_ms * 1000,
                    ..Default::default()
                })
            }
            streams::ID_EXTENDED_SYS_STATE => {
                MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                    vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                    landed_state: match self.landed_state() {
                        LandedState::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                        LandedState::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                        LandedState::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
                        LandedState::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
                    },
                })
            }
            streams::ID_EKF_STATUS_REPORT => {
                if !self.is_ap() {
                    return None;
                }
                let r = self.ekf_report();
                MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                    velocity_variance: r.velocity_variance,
                    pos_horiz_variance: r.pos_horiz_variance,
                    pos_vert_variance: r.pos_vert_variance,
                    compass_variance: r.compass_variance,
                    terrain_alt_variance: 0.0,
                    flags: r.flags,
                    airspeed_variance: r.airspeed_variance,
                })
            }
            streams::ID_AUTOPILOT_VERSION => {
                use MavProtocolCapability as C;
                MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                    capabilities: C::MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                        | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                        | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                        | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                        | C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                        | C::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                        | C::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
                    flight_sw_version: if self.is_ap() {
                        0x0407_00ff
                    } else {
                        0x010f_00ff
                    },
                    ..Default::default()
                })
            }
            _ => return None,
        })
    }
}

fn mission_result_from_u8(code: u8) -> MavMissionResult {
    use MavMissionResult::*;
    match code {
        0 => MAV_MISSION_ACCEPTED,
        2 => MAV_MISSION_UNSUPPORTED_FRAME,
        3 => MAV_MISSION_UNSUPPORTED,
        4 => MAV_MISSION_NO_SPACE,
        5 => MAV_MISSION_INVALID,
        13 => MAV_MISSION_INVALID_SEQUENCE,
        14 => MAV_MISSION_DENIED,
        15 => MAV_MISSION_OPERATION_CANCELLED,
        _ => MAV_MISSION_ERROR,
    }
}
