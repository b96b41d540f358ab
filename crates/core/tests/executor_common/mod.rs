//! Shared harness for the executor's timeline tests, property tests and
//! benchmark: a test mission with both fence kinds, healthy telemetry, a
//! clean BIT environment, and a small reactive vehicle that answers the
//! executor's commands the way an obliging autopilot would.
//!
//! The vehicle is deliberately simple (it teleports from item to item) so
//! tests read as "the autopilot did X" rather than as physics.
//!
//! Answers echo the id of the command they answer; the rig finds the
//! latest matching command in its log (`r.accept(50, |i| matches!(i,
//! Intent::Arm))`), so a test names what it answers, not an id.

#![allow(dead_code)]

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

use mxd_core::bit::{BitEnvironment, MapObjectsPull};
use mxd_core::executor::{
    Command, CommandOutcome, Event, Executor, ExecutorConfig, FlightState, LaunchPolicy, Notice,
    OperatorAction, OperatorCommand, Output, SyncOutcome, UploadOutcome, Variant,
};
use mxd_core::intent::{Intent, OpId};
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
        items: Vec::new(),
        areas: Vec::new(),
        planned_home: None,
        plan_meta: None,
    }
}

/// [`mission`]'s fences and route flown as planned items (numbers 1-7):
/// a speed change, the waypoint 200 m north, a camera trigger distance,
/// waypoints 400 m and 500 m north that a DO_JUMP (item 6) flies once more,
/// and the last waypoint 600 m north. Its waypoints are items 2, 4, 5, 7.
pub fn planned_mission() -> Mission {
    use mxd_core::mission::item::{MissionItem, cmd};
    use mxd_core::mission::waypoints_of;
    let waypoint = |north_m| {
        MissionItem::located(
            cmd::NAV_WAYPOINT,
            [0.0, 0.0, 0.0, f64::NAN],
            &loc(north_m, 0.0, 40.0),
        )
    };
    let mut speed = MissionItem::new(cmd::DO_CHANGE_SPEED, 2);
    speed.params[..3].copy_from_slice(&[1.0, 8.0, -1.0]);
    let mut camera = MissionItem::new(cmd::DO_SET_CAM_TRIGG_DIST, 2);
    camera.params[..3].copy_from_slice(&[20.0, 0.0, 1.0]);
    let mut jump = MissionItem::new(cmd::DO_JUMP, 2);
    jump.params[..2].copy_from_slice(&[4.0, 1.0]);
    let items = vec![
        speed,
        waypoint(200.0),
        camera,
        waypoint(400.0),
        waypoint(500.0),
        jump,
        waypoint(600.0),
    ];
    Mission {
        id: MissionId("planned-mission".into()),
        waypoints: waypoints_of(&items),
        items,
        ..mission()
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

/// The plan the default configuration puts on the vehicle for
/// [`mission`]: the autopilot's backup copy of the fences, 100 m looser.
pub fn vehicle_plan(variant: Variant) -> mxd_core::mission::MissionPlan {
    let mut plan = mxd_core::mission::build::build_plan(&mission(), variant);
    plan.fences = mxd_core::geofence::backup::expanded(&plan.fences, 100.0);
    plan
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
        // What a vehicle set up for these missions reports, the backup
        // fence's values taken.
        autopilot_params: [
            ("RTL_AUTOLAND", Some(2.0)),
            ("FENCE_ENABLE", Some(1.0)),
            ("FENCE_TYPE", Some(4.0)),
            ("FENCE_ACTION", Some(1.0)),
            ("GF_ACTION", Some(3.0)),
            ("GF_PREDICT", Some(0.0)),
        ]
        .into_iter()
        .map(|(n, v)| (n.to_string(), v))
        .collect(),
        backup_fence_refused: None,
    }
}

pub fn operator(action: OperatorAction) -> Event {
    Event::Operator(OperatorCommand {
        operator_id: "op-1".into(),
        rationale: "test".into(),
        action,
    })
}

pub fn accepted(id: OpId) -> Event {
    Event::CommandFinished {
        id,
        outcome: CommandOutcome::Accepted,
    }
}

pub fn verified(id: OpId) -> Event {
    Event::MissionUploadFinished {
        id,
        outcome: UploadOutcome::Verified,
    }
}

pub fn tel(t: &Telemetry) -> Event {
    Event::Telemetry(Box::new(t.clone()))
}

/// The state changes in `cmds`, as the destination states.
pub fn states_entered(cmds: &[Output]) -> Vec<FlightState> {
    cmds.iter()
        .filter_map(|c| match c {
            Output::Notice(Notice::StateChanged { to, .. }) => Some(*to),
            _ => None,
        })
        .collect()
}

/// What `cmds` ask of the autopilot, in order: what a test usually asserts.
pub fn actions(cmds: &[Output]) -> Vec<Intent> {
    cmds.iter().filter_map(Output::intent).copied().collect()
}

/// The plans `cmds` upload, in order.
pub fn uploads(cmds: &[Output]) -> Vec<Arc<MissionPlan>> {
    cmds.iter()
        .filter_map(|c| match c {
            Output::Command(Command::UploadMission { plan, .. }) => Some(Arc::clone(plan)),
            _ => None,
        })
        .collect()
}

/// How many BIT requests `cmds` make.
pub fn bit_requests(cmds: &[Output]) -> usize {
    cmds.iter()
        .filter(|c| matches!(c, Output::Command(Command::RequestBitEnvironment { .. })))
        .count()
}

/// The missions whose post-flight push `cmds` start.
pub fn pushes(cmds: &[Output]) -> Vec<MissionId> {
    cmds.iter()
        .filter_map(|c| match c {
            Output::Command(Command::PushMapObjects { mission_id, .. }) => Some(mission_id.clone()),
            _ => None,
        })
        .collect()
}

/// Whether `cmds` start no operation at all: no intent, upload, BIT
/// request or push.
pub fn no_operations(cmds: &[Output]) -> bool {
    !cmds.iter().any(|c| c.op_id().is_some())
}

/// The id of the latest command in `cmds` that `pick` chooses.
pub fn latest_id(cmds: &[Output], pick: impl Fn(&Output) -> bool) -> Option<OpId> {
    cmds.iter().rev().find(|c| pick(c)).and_then(Output::op_id)
}

pub fn has_alert(cmds: &[Output], kind: mxd_core::executor::AlertKind) -> bool {
    cmds.iter()
        .any(|c| matches!(c, Output::Notice(Notice::Alert(a)) if a.kind == kind))
}

/// An executor, a clock and a log of everything it emitted.
pub struct Rig {
    pub ex: Executor,
    pub now: MonoTime,
    pub telemetry: Telemetry,
    pub log: Vec<Output>,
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
    pub fn at(&mut self, ms: u64, event: Event) -> Vec<Output> {
        self.now = self.now + Duration::from_millis(ms);
        self.feed(event)
    }

    pub fn feed(&mut self, event: Event) -> Vec<Output> {
        let cmds = self.ex.step(self.now, event);
        self.log.extend(cmds.iter().cloned());
        cmds
    }

    /// Change the telemetry and feed it after `ms`.
    pub fn tel(&mut self, ms: u64, f: impl FnOnce(&mut Telemetry)) -> Vec<Output> {
        f(&mut self.telemetry);
        let t = self.telemetry.clone();
        self.at(ms, Event::Telemetry(Box::new(t)))
    }

    /// The id of the latest autopilot command whose intent `pick` chooses.
    pub fn id_of(&self, pick: impl Fn(&Intent) -> bool) -> OpId {
        latest_id(&self.log, |c| c.intent().is_some_and(&pick))
            .unwrap_or_else(|| panic!("no such command was sent: {:#?}", self.log))
    }

    /// The id of the latest upload.
    pub fn upload_id(&self) -> OpId {
        latest_id(&self.log, |c| {
            matches!(c, Output::Command(Command::UploadMission { .. }))
        })
        .unwrap_or_else(|| panic!("no upload was sent: {:#?}", self.log))
    }

    /// After `ms`, answer the latest command whose intent `pick` chooses.
    pub fn answer(
        &mut self,
        ms: u64,
        pick: impl Fn(&Intent) -> bool,
        outcome: CommandOutcome,
    ) -> Vec<Output> {
        let id = self.id_of(pick);
        self.at(ms, Event::CommandFinished { id, outcome })
    }

    /// After `ms`, accept the latest command whose intent `pick` chooses.
    pub fn accept(&mut self, ms: u64, pick: impl Fn(&Intent) -> bool) -> Vec<Output> {
        self.answer(ms, pick, CommandOutcome::Accepted)
    }

    /// After `ms`, end the latest upload with `outcome`.
    pub fn upload_outcome(&mut self, ms: u64, outcome: UploadOutcome) -> Vec<Output> {
        let id = self.upload_id();
        self.at(ms, Event::MissionUploadFinished { id, outcome })
    }

    /// After `ms`, the latest upload was verified.
    pub fn verify(&mut self, ms: u64) -> Vec<Output> {
        self.upload_outcome(ms, UploadOutcome::Verified)
    }

    /// After `ms`, answer the latest BIT request with `env`.
    pub fn bit(&mut self, ms: u64, env: BitEnvironment) -> Vec<Output> {
        let id = latest_id(&self.log, |c| {
            matches!(c, Output::Command(Command::RequestBitEnvironment { .. }))
        })
        .unwrap_or_else(|| panic!("no BIT request was sent: {:#?}", self.log));
        self.at(
            ms,
            Event::BitEnvironment {
                id,
                env: Box::new(env),
            },
        )
    }

    /// After `ms`, the latest post-flight push ended with `outcome`.
    pub fn sync(&mut self, ms: u64, outcome: SyncOutcome) -> Vec<Output> {
        let id = latest_id(&self.log, |c| {
            matches!(c, Output::Command(Command::PushMapObjects { .. }))
        })
        .unwrap_or_else(|| panic!("no post-flight push was started: {:#?}", self.log));
        self.at(ms, Event::PostFlightSync { id, outcome })
    }

    /// Ticks every 100 ms for `ms`; returns everything emitted.
    pub fn ticks(&mut self, ms: u64) -> Vec<Output> {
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
        assert_eq!(
            bit_requests(&cmds),
            1,
            "HEALTH_OK requests the BIT: {cmds:?}"
        );
        self.bit(50, good_bit_env());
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
                self.accept(50, |i| matches!(i, Intent::Takeoff { .. }));
                self.tel(100, |t| {
                    t.landed = LandedState::InAir;
                    t.position = Some(position(HOME, 29.5));
                });
                self.verify(100);
                self.tel(100, |t| {
                    t.mode = Some(FlightMode::Auto);
                    t.mission_current = Some(0);
                });
            }
            Variant::FixedWing => {
                self.verify(100);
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
    pub fn fly_to(&mut self, ms: u64, north_m: f64, east_m: f64) -> Vec<Output> {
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
    /// The latest post-flight push started, answered or not.
    pub last_push: Option<OpId>,
    climbing_to_m: Option<f64>,
}

impl FakeVehicle {
    pub fn new(variant: Variant) -> FakeVehicle {
        FakeVehicle {
            t: ground_telemetry(),
            plan: None,
            replies: VecDeque::new(),
            variant,
            last_push: None,
            climbing_to_m: None,
        }
    }

    fn reply(&mut self, event: Event, effect: Effect) {
        self.replies.push_back(Reply { event, effect });
    }

    /// Queue the answers to `cmds`.
    pub fn react(&mut self, cmds: &[Output]) {
        for c in cmds {
            match c {
                Output::Command(Command::Autopilot { id, intent }) => {
                    let effect = match *intent {
                        Intent::SetMode(m) => Effect::Mode(m),
                        Intent::Arm => Effect::Arm,
                        Intent::Takeoff { alt_m } => Effect::Climb(alt_m),
                        Intent::SetCurrent { plan_index } => Effect::Current(plan_index),
                        Intent::StartLanding => Effect::StartLanding,
                        Intent::ReturnToLaunch => Effect::Mode(FlightMode::Rtl),
                        Intent::Land => Effect::Mode(FlightMode::Land),
                        _ => continue,
                    };
                    self.reply(accepted(*id), effect);
                }
                Output::Command(Command::UploadMission { id, plan, .. }) => {
                    self.reply(verified(*id), Effect::Plan(Arc::clone(plan)))
                }
                Output::Command(Command::RequestBitEnvironment { id, .. }) => {
                    self.reply(
                        Event::BitEnvironment {
                            id: *id,
                            env: Box::new(good_bit_env()),
                        },
                        Effect::None,
                    );
                }
                Output::Command(Command::PushMapObjects { id, .. }) => {
                    self.last_push = Some(*id);
                    self.reply(
                        Event::PostFlightSync {
                            id: *id,
                            outcome: SyncOutcome::Delivered,
                        },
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
            Event::CommandFinished { id, .. } => Event::CommandFinished {
                id,
                outcome: CommandOutcome::Denied {
                    reason: Some("fuzz".into()),
                },
            },
            Event::MissionUploadFinished { id, .. } => Event::MissionUploadFinished {
                id,
                outcome: UploadOutcome::Rejected {
                    reason: mxd_core::executor::MissionRejection::InvalidSequence,
                },
            },
            Event::BitEnvironment { id, mut env } => {
                env.map_objects = mxd_core::bit::MapObjectsPull::Unavailable {
                    reason: "fuzz".into(),
                };
                Event::BitEnvironment { id, env }
            }
            Event::PostFlightSync { id, .. } => Event::PostFlightSync {
                id,
                outcome: SyncOutcome::Persisted {
                    reason: "fuzz".into(),
                },
            },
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
