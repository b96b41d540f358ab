//! Shared harness for the executor's timeline tests, property tests and
//! benchmark: a test mission with both fence kinds, healthy telemetry, a
//! clean BIT environment, and a small reactive vehicle that answers the
//! executor's commands the way an obliging autopilot would.
//!
//! The vehicle is deliberately simple (it teleports from item to item) so
//! tests read as "the autopilot did X" rather than as physics.

#![allow(dead_code)]

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

use mxd_core::bit::{BitEnvironment, MapObjectsPull};
use mxd_core::executor::{
    Command, CommandKind, CommandOutcome, Event, Executor, ExecutorConfig, FlightState,
    LaunchPolicy, OperatorAction, OperatorCommand, UploadOutcome, Variant,
};
use mxd_core::mission::build::landing_index;
use mxd_core::mission::{
    Fence, FenceKind, FenceShape, Mission, MissionId, MissionPlan, PlanItem, Waypoint,
    WaypointAction,
};
use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_core::telemetry::{
    AutopilotKind, FlightMode, GlobalPosition, GpsFixType, GpsStatus, LandedState, Telemetry,
};
use mxd_core::time::MonoTime;

pub const HOME: LatLon = LatLon::new(-35.363261, 149.165230);

/// `HOME` moved `north_m` metres north and `east_m` east.
pub fn offset(north_m: f64, east_m: f64) -> LatLon {
    let p = if north_m != 0.0 {
        HOME.destination(0.0, north_m)
    } else {
        HOME
    };
    if east_m != 0.0 {
        p.destination(90.0, east_m)
    } else {
        p
    }
}

pub fn loc(north_m: f64, east_m: f64, alt_m: f64) -> Location {
    let p = offset(north_m, east_m);
    Location::new(p.lat_deg, p.lon_deg, alt_m, AltFrame::Relative)
}

/// A square inclusion fence of ±1 km around home, a 60 m exclusion circle
/// 400 m east of home and a 50 m exclusion square 500 m north-west.
/// The route (three waypoints north of home) stays clear of both.
pub fn mission() -> Mission {
    let corner = |n, e| offset(n, e);
    Mission {
        id: MissionId("test-mission".into()),
        takeoff_alt_m: 30.0,
        waypoints: vec![
            wp(1, loc(200.0, 0.0, 40.0), Some(8.0)),
            wp(2, loc(400.0, 0.0, 40.0), None),
            wp(3, loc(600.0, 0.0, 40.0), Some(6.0)),
        ],
        fences: vec![
            Fence {
                kind: FenceKind::Inclusion,
                shape: FenceShape::Polygon {
                    vertices: vec![
                        corner(-1000.0, -1000.0),
                        corner(-1000.0, 1000.0),
                        corner(1000.0, 1000.0),
                        corner(1000.0, -1000.0),
                    ],
                },
            },
            Fence {
                kind: FenceKind::Exclusion,
                shape: FenceShape::Circle {
                    center: offset(0.0, 400.0),
                    radius_m: 60.0,
                },
            },
            Fence {
                kind: FenceKind::Exclusion,
                shape: FenceShape::Polygon {
                    vertices: vec![
                        corner(475.0, -525.0),
                        corner(475.0, -475.0),
                        corner(525.0, -475.0),
                        corner(525.0, -525.0),
                    ],
                },
            },
        ],
        return_point: Location::new(HOME.lat_deg, HOME.lon_deg, 0.0, AltFrame::Relative),
    }
}

fn wp(id: u32, location: Location, speed_m_s: Option<f64>) -> Waypoint {
    Waypoint {
        id,
        location,
        speed_m_s,
        hold: Duration::ZERO,
        action: WaypointAction::FlyThrough,
    }
}

/// A mission whose inclusion fence has `vertices` vertices (a circle-ish
/// polygon of radius 1.2 km), for the benchmark.
pub fn mission_with_fence_vertices(vertices: usize) -> Mission {
    let mut m = mission();
    let ring = (0..vertices)
        .map(|i| HOME.destination(360.0 * i as f64 / vertices as f64, 1200.0))
        .collect();
    m.fences[0] = Fence {
        kind: FenceKind::Inclusion,
        shape: FenceShape::Polygon { vertices: ring },
    };
    m
}

pub fn config(variant: Variant) -> ExecutorConfig {
    ExecutorConfig {
        variant,
        ..ExecutorConfig::default()
    }
}

pub fn auto_launch(variant: Variant) -> ExecutorConfig {
    ExecutorConfig {
        variant,
        launch: LaunchPolicy::Auto,
        ..ExecutorConfig::default()
    }
}

/// Telemetry of a healthy vehicle on the ground at home.
pub fn ground_telemetry() -> Telemetry {
    Telemetry {
        position: Some(position(HOME, 0.0)),
        mode: Some(FlightMode::Loiter),
        armed: false,
        landed: LandedState::OnGround,
        battery_remaining_pct: Some(95.0),
        battery_voltage_v: Some(16.4),
        gps: Some(GpsStatus {
            fix: GpsFixType::Fix3d,
            satellites_visible: 14,
        }),
        unhealthy_sensors: vec![],
        sys_status_seen: true,
        mission_current: None,
        gps_time_unix_ms: Some(1_700_000_000_000),
        ..Telemetry::default()
    }
}

pub fn position(p: LatLon, alt_rel_m: f64) -> GlobalPosition {
    GlobalPosition {
        lat_deg: p.lat_deg,
        lon_deg: p.lon_deg,
        alt_amsl_m: 584.0 + alt_rel_m,
        alt_rel_m,
        vel_north_m_s: 0.0,
        vel_east_m_s: 0.0,
        vel_down_m_s: 0.0,
        heading_deg: None,
    }
}

pub fn good_bit_env() -> BitEnvironment {
    BitEnvironment {
        map_objects: MapObjectsPull::Fresh,
        store_free_bytes: Some(10 * 1024 * 1024 * 1024),
        wall_clock_offset_ms: Some(12),
        operator_link_up: true,
        scan_controller_ready: true,
        telemetry_stream_ready: true,
        // What a vehicle set up for these missions reports.
        autopilot_params: [("RTL_AUTOLAND", Some(2.0)), ("FENCE_ENABLE", Some(1.0))]
            .into_iter()
            .map(|(n, v)| (n.to_string(), v))
            .collect(),
    }
}

pub fn operator(action: OperatorAction) -> Event {
    Event::Operator(OperatorCommand {
        operator_id: "op-1".into(),
        rationale: "test".into(),
        action,
    })
}

pub fn accepted(command: CommandKind) -> Event {
    Event::CommandFinished {
        command,
        outcome: CommandOutcome::Accepted,
    }
}

pub fn verified() -> Event {
    Event::MissionUploadFinished {
        outcome: UploadOutcome::Verified,
    }
}

pub fn tel(t: &Telemetry) -> Event {
    Event::Telemetry(Box::new(t.clone()))
}

/// The state changes in `cmds`, as the destination states.
pub fn states_entered(cmds: &[Command]) -> Vec<FlightState> {
    cmds.iter()
        .filter_map(|c| match c {
            Command::StateChanged { to, .. } => Some(*to),
            _ => None,
        })
        .collect()
}

/// The autopilot-facing and lifecycle commands in `cmds`, without alerts,
/// audits, health and state notifications: what a test usually asserts.
pub fn actions(cmds: &[Command]) -> Vec<Command> {
    cmds.iter()
        .filter(|c| {
            !matches!(
                c,
                Command::Alert(_)
                    | Command::Audit(_)
                    | Command::HealthChanged { .. }
                    | Command::StateChanged { .. }
                    | Command::MissionProgress { .. }
            )
        })
        .cloned()
        .collect()
}

pub fn has_alert(cmds: &[Command], kind: mxd_core::executor::AlertKind) -> bool {
    cmds.iter()
        .any(|c| matches!(c, Command::Alert(a) if a.kind == kind))
}

/// An executor, a clock and a log of everything it emitted.
pub struct Rig {
    pub ex: Executor,
    pub now: MonoTime,
    pub telemetry: Telemetry,
    pub log: Vec<Command>,
}

impl Rig {
    pub fn new(cfg: ExecutorConfig) -> Rig {
        Rig::with_mission(cfg, mission())
    }

    pub fn with_mission(cfg: ExecutorConfig, m: Mission) -> Rig {
        Rig {
            ex: Executor::new(cfg, m, MonoTime::ZERO),
            now: MonoTime::ZERO,
            telemetry: ground_telemetry(),
            log: vec![],
        }
    }

    pub fn state(&self) -> FlightState {
        self.ex.state()
    }

    /// Advance the clock by `ms` and feed `event`.
    pub fn at(&mut self, ms: u64, event: Event) -> Vec<Command> {
        self.now = self.now + Duration::from_millis(ms);
        self.feed(event)
    }

    pub fn feed(&mut self, event: Event) -> Vec<Command> {
        let cmds = self.ex.step(self.now, event);
        self.log.extend(cmds.iter().cloned());
        cmds
    }

    /// Change the telemetry and feed it after `ms`.
    pub fn tel(&mut self, ms: u64, f: impl FnOnce(&mut Telemetry)) -> Vec<Command> {
        f(&mut self.telemetry);
        let t = self.telemetry.clone();
        self.at(ms, Event::Telemetry(Box::new(t)))
    }

    /// Ticks every 100 ms for `ms`; returns everything emitted.
    pub fn ticks(&mut self, ms: u64) -> Vec<Command> {
        let mut all = vec![];
        for _ in 0..ms / 100 {
            all.extend(self.at(100, Event::Tick));
        }
        all
    }

    /// Link up, healthy telemetry, the BIT passes: BIT_OK.
    pub fn reach_bit_ok(&mut self) {
        self.at(
            0,
            Event::AutopilotLinkUp {
                autopilot: AutopilotKind::ArduPilot,
            },
        );
        self.at(10, Event::OperatorHeartbeat);
        let cmds = self.tel(100, |_| {});
        assert!(
            cmds.contains(&Command::RequestBitEnvironment),
            "HEALTH_OK requests the BIT: {cmds:?}"
        );
        self.at(50, Event::BitEnvironment(Box::new(good_bit_env())));
        assert_eq!(self.state(), FlightState::BitOk, "{:#?}", self.log);
    }

    /// From BIT_OK to FLY_MISSION with an obliging autopilot.
    pub fn reach_fly_mission(&mut self) {
        self.reach_bit_ok();
        match self.ex.variant() {
            Variant::Multirotor => {
                if self.ex.config().launch == LaunchPolicy::Operator {
                    self.at(100, operator(OperatorAction::Launch));
                }
                self.tel(100, |t| t.mode = Some(FlightMode::Guided));
                self.tel(100, |t| t.armed = true);
                self.at(50, accepted(CommandKind::Takeoff));
                self.tel(100, |t| {
                    t.landed = LandedState::InAir;
                    t.position = Some(position(HOME, 29.5));
                });
                self.at(100, verified());
                self.tel(100, |t| {
                    t.mode = Some(FlightMode::Auto);
                    t.mission_current = Some(0);
                });
            }
            Variant::FixedWing => {
                self.at(100, verified());
                assert_eq!(self.state(), FlightState::WaitAuto);
                self.tel(100, |t| t.armed = true);
                self.tel(100, |t| {
                    t.mode = Some(FlightMode::Auto);
                    t.mission_current = Some(0);
                });
                self.tel(100, |t| {
                    t.landed = LandedState::InAir;
                    t.position = Some(position(HOME, 30.0));
                    t.mission_current = Some(1);
                });
            }
        }
        for _ in 0..3 {
            self.at(100, Event::OperatorHeartbeat);
        }
        assert_eq!(self.state(), FlightState::FlyMission, "{:#?}", self.log);
    }

    /// Put the vehicle at `p` (north/east metres), airborne.
    pub fn fly_to(&mut self, ms: u64, north_m: f64, east_m: f64) -> Vec<Command> {
        self.tel(ms, |t| {
            t.position = Some(position(offset(north_m, east_m), 40.0))
        })
    }
}

/// What delivering a reply does to the vehicle.
#[derive(Clone, Debug)]
pub enum Effect {
    None,
    Mode(FlightMode),
    Arm,
    Climb(f64),
    Plan(Arc<MissionPlan>),
    Current(u16),
    StartLanding,
}

/// An answer the vehicle will give, and what it does once given.
#[derive(Clone, Debug)]
pub struct Reply {
    pub event: Event,
    pub effect: Effect,
}

/// An obliging autopilot: answers commands, flies the plan item by item,
/// lands and disarms. The property tests use it to drive runs deep into the
/// lifecycle and inject faults by denying or dropping its replies.
#[derive(Clone, Debug)]
pub struct FakeVehicle {
    pub t: Telemetry,
    pub plan: Option<Arc<MissionPlan>>,
    pub replies: VecDeque<Reply>,
    pub variant: Variant,
    climbing_to_m: Option<f64>,
}

impl FakeVehicle {
    pub fn new(variant: Variant) -> FakeVehicle {
        FakeVehicle {
            t: ground_telemetry(),
            plan: None,
            replies: VecDeque::new(),
            variant,
            climbing_to_m: None,
        }
    }

    fn reply(&mut self, event: Event, effect: Effect) {
        self.replies.push_back(Reply { event, effect });
    }

    /// Queue the answers to `cmds`.
    pub fn react(&mut self, cmds: &[Command]) {
        for c in cmds {
            match c {
                Command::SetMode(m) => {
                    self.reply(accepted(CommandKind::SetMode(*m)), Effect::Mode(*m))
                }
                Command::Arm => self.reply(accepted(CommandKind::Arm), Effect::Arm),
                Command::Takeoff { alt_m } => {
                    self.reply(accepted(CommandKind::Takeoff), Effect::Climb(*alt_m))
                }
                Command::UploadMission(plan) => {
                    self.reply(verified(), Effect::Plan(Arc::clone(plan)))
                }
                Command::SetCurrent { plan_index } => {
                    self.reply(
                        accepted(CommandKind::SetCurrent),
                        Effect::Current(*plan_index),
                    );
                }
                Command::StartLanding => {
                    self.reply(accepted(CommandKind::StartLanding), Effect::StartLanding)
                }
                Command::ReturnToLaunch => {
                    self.reply(
                        accepted(CommandKind::ReturnToLaunch),
                        Effect::Mode(FlightMode::Rtl),
                    );
                }
                Command::Land => {
                    self.reply(accepted(CommandKind::Land), Effect::Mode(FlightMode::Land))
                }
                Command::RequestBitEnvironment => {
                    self.reply(
                        Event::BitEnvironment(Box::new(good_bit_env())),
                        Effect::None,
                    );
                }
                Command::PushMapObjects { .. } => {
                    self.reply(
                        Event::PostFlightSync(mxd_core::executor::SyncOutcome::Delivered),
                        Effect::None,
                    );
                }
                _ => {}
            }
        }
    }

    /// Deliver the next reply, applying its effect.
    pub fn deliver(&mut self) -> Option<Event> {
        let r = self.replies.pop_front()?;
        match r.effect {
            Effect::None => {}
            Effect::Mode(m) => self.t.mode = Some(m),
            Effect::Arm => self.t.armed = true,
            Effect::Climb(alt_m) => self.climbing_to_m = Some(alt_m),
            Effect::Plan(p) => self.plan = Some(p),
            Effect::Current(i) => self.t.mission_current = Some(i),
            Effect::StartLanding => {
                let li = self
                    .plan
                    .as_ref()
                    .and_then(|p| landing_index(p, self.variant))
                    .unwrap_or(0);
                self.t.mode = Some(FlightMode::Auto);
                self.t.mission_current = Some(li);
            }
        }
        Some(r.event)
    }

    /// Answer the next reply with a refusal instead; nothing takes effect.
    pub fn refuse(&mut self) -> Option<Event> {
        let r = self.replies.pop_front()?;
        Some(match r.event {
            Event::CommandFinished { command, .. } => Event::CommandFinished {
                command,
                outcome: mxd_core::executor::CommandOutcome::Denied {
                    reason: Some("fuzz".into()),
                },
            },
            Event::MissionUploadFinished { .. } => Event::MissionUploadFinished {
                outcome: mxd_core::executor::UploadOutcome::Rejected {
                    reason: mxd_core::executor::MissionRejection::InvalidSequence,
                },
            },
            Event::BitEnvironment(mut env) => {
                env.map_objects = mxd_core::bit::MapObjectsPull::Unavailable {
                    reason: "fuzz".into(),
                };
                Event::BitEnvironment(env)
            }
            Event::PostFlightSync(_) => {
                Event::PostFlightSync(mxd_core::executor::SyncOutcome::Persisted {
                    reason: "fuzz".into(),
                })
            }
            other => other,
        })
    }

    /// Lose the next reply: the executor's deadline must notice.
    pub fn lose(&mut self) {
        self.replies.pop_front();
    }

    /// The fixed-wing pilot: arm and pick AUTO once the executor waits.
    pub fn pilot(&mut self, state: FlightState) {
        if state == FlightState::WaitAuto && !self.t.armed {
            self.t.armed = true;
            self.t.mode = Some(FlightMode::Auto);
            self.t.mission_current = Some(0);
        }
    }

    /// One slice of flight: climb, fly to the next item, descend, land.
    /// Returns MISSION_ITEM_REACHED when an item was reached.
    pub fn fly(&mut self) -> Option<Event> {
        let pos = self.t.position.unwrap_or(position(HOME, 0.0));
        if let Some(target) = self.climbing_to_m.take() {
            if self.t.armed {
                self.t.landed = LandedState::InAir;
                self.t.position = Some(GlobalPosition {
                    alt_rel_m: target,
                    ..pos
                });
            }
            return None;
        }
        if !self.t.armed {
            return None;
        }
        match self.t.mode {
            Some(FlightMode::Auto) => {
                let plan = self.plan.clone()?;
                let current = usize::from(self.t.mission_current.unwrap_or(0));
                let item = plan.items.get(current)?;
                let location = match item {
                    PlanItem::Waypoint { location, .. } | PlanItem::LoiterTime { location, .. } => {
                        Some(*location)
                    }
                    PlanItem::Land { location } => {
                        self.touch_down(location.lat_lon());
                        return None;
                    }
                    PlanItem::Takeoff { alt_m } => {
                        self.t.landed = LandedState::InAir;
                        self.t.position = Some(GlobalPosition {
                            alt_rel_m: *alt_m,
                            ..pos
                        });
                        None
                    }
                    _ => None,
                };
                if let Some(l) = location {
                    self.t.position = Some(position(l.lat_lon(), l.alt_m));
                }
                let reached = u16::try_from(current).ok()?;
                if current + 1 < plan.items.len() {
                    self.t.mission_current = Some(reached + 1);
                }
                location.map(|_| Event::WaypointReached {
                    plan_index: reached,
                })
            }
            Some(FlightMode::Rtl) => {
                self.touch_down(HOME);
                None
            }
            Some(FlightMode::Land) => {
                self.touch_down(LatLon::new(pos.lat_deg, pos.lon_deg));
                None
            }
            _ => None,
        }
    }

    fn touch_down(&mut self, at: LatLon) {
        self.t.position = Some(position(at, 0.0));
        self.t.landed = LandedState::OnGround;
        self.t.armed = false;
    }
}
