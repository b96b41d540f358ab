//! Property-based fuzzing of the executor: random event sequences, with
//! random time advances, against both variants, checking the safety rules
//! after every single step.
//!
//! The generator is biased towards the "right next event" (an obliging
//! autopilot answering the last command, flying the plan, the fixed-wing
//! pilot arming and picking AUTO) with faults mixed in: refusals, lost
//! answers, autopilot and operator link loss, fence breaches, battery drops,
//! operator commands, hints, target-follow changes, failed post-flight
//! pushes, and a vehicle already flying when the executor starts. Without
//! the bias the runs would rarely leave CONNECTED and the properties would
//! hold vacuously; `generated_runs_reach_deep_states` checks that they do not.
//!
//! The case count comes from PROPTEST_CASES (CI sets 2000); failures are
//! persisted next to this file and committed.

mod executor_common;

use std::time::Duration;

use executor_common::*;
use mxd_core::executor::{
    Event, Executor, ExecutorConfig, FlightState, LaunchPolicy, Notice, OperatorAction, Output,
    TargetFollowEvent, Variant,
};
use mxd_core::failsafe::FailsafeAction;
use mxd_core::geofence::FenceSet;
use mxd_core::health::{Component, ComponentHealth};
use mxd_core::intent::Intent;
use mxd_core::telemetry::{AutopilotKind, FlightMode, LandedState};
use mxd_core::time::MonoTime;
use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::{Config as ProptestConfig, FileFailurePersistence, TestRunner};

/// How the vehicle is found when the executor starts.
#[derive(Clone, Copy, Debug)]
enum Start {
    OnGround,
    /// Armed and airborne in this mode: the executor must adopt the flight.
    Airborne(FlightMode),
    ArmedOnGround,
}

#[derive(Clone, Debug)]
enum Step {
    /// The right next thing: deliver the vehicle's next answer, or fly a
    /// slice and report telemetry. Preceded by an operator heartbeat.
    Oblige,
    Tick,
    Refuse,
    Lose,
    AutopilotLinkLost,
    AutopilotLinkUp,
    /// Telemetry at this position (metres north, east of home).
    Position(f64, f64),
    Battery(f64),
    Operator(OperatorAction),
    Hint(f64, f64),
    Follow(TargetFollowEvent),
    PeerRed,
    SyncFails,
    UnknownLandedState,
    /// A pilot at another ground station selects this mode, once the
    /// executor is landing the vehicle (after a failsafe, or the mission's
    /// own landing).
    PilotMode(FlightMode),
}

#[derive(Clone, Debug)]
struct Run {
    variant: Variant,
    launch: LaunchPolicy,
    start: Start,
    steps: Vec<(u64, Step)>,
}

fn dt_ms() -> impl Strategy<Value = u64> {
    prop_oneof![
        30 => 0u64..250,
        6 => 250u64..3_000,
        1 => 3_000u64..40_000,
    ]
}

fn operator_action() -> impl Strategy<Value = OperatorAction> {
    prop_oneof![
        10 => Just(OperatorAction::Launch),
        6 => Just(OperatorAction::AcknowledgeDegraded),
        4 => (0.0f64..40.0).prop_map(|floor_pct| OperatorAction::OverrideBattery { floor_pct }),
        1 => Just(OperatorAction::Abort),
        1 => Just(OperatorAction::ReturnToLaunch),
    ]
}

fn step() -> impl Strategy<Value = Step> {
    let metres = -1_300.0f64..1_300.0;
    prop_oneof![
        60 => Just(Step::Oblige),
        4 => Just(Step::Tick),
        3 => Just(Step::Refuse),
        2 => Just(Step::Lose),
        1 => Just(Step::AutopilotLinkLost),
        2 => Just(Step::AutopilotLinkUp),
        2 => (metres.clone(), metres.clone()).prop_map(|(n, e)| Step::Position(n, e)),
        3 => prop_oneof![4 => 60.0f64..100.0, 1 => 0.0f64..60.0].prop_map(Step::Battery),
        3 => operator_action().prop_map(Step::Operator),
        2 => (metres.clone(), metres).prop_map(|(n, e)| Step::Hint(n, e)),
        2 => prop_oneof![
            Just(TargetFollowEvent::Started),
            Just(TargetFollowEvent::Released),
            Just(TargetFollowEvent::Lost),
            Just(TargetFollowEvent::TimedOut),
        ]
        .prop_map(Step::Follow),
        1 => Just(Step::PeerRed),
        1 => Just(Step::SyncFails),
        1 => Just(Step::UnknownLandedState),
        6 => prop_oneof![
            Just(FlightMode::Loiter),
            Just(FlightMode::Other { custom_mode: 17 }),
            Just(FlightMode::Manual),
            Just(FlightMode::Guided),
        ]
        .prop_map(Step::PilotMode),
    ]
}

fn start() -> impl Strategy<Value = Start> {
    prop_oneof![
        12 => Just(Start::OnGround),
        1 => Just(Start::ArmedOnGround),
        3 => prop_oneof![
            Just(FlightMode::Auto),
            Just(FlightMode::Guided),
            Just(FlightMode::Loiter),
            Just(FlightMode::Rtl),
            Just(FlightMode::Land),
            Just(FlightMode::Manual),
        ]
        .prop_map(Start::Airborne),
    ]
}

fn run() -> impl Strategy<Value = Run> {
    (
        prop_oneof![Just(Variant::Multirotor), Just(Variant::FixedWing)],
        prop_oneof![Just(LaunchPolicy::Operator), Just(LaunchPolicy::Auto)],
        start(),
        prop::collection::vec((dt_ms(), step()), 10..400),
    )
        .prop_map(|(variant, launch, start, steps)| Run {
            variant,
            launch,
            start,
            steps,
        })
}

/// Everything a run observed, for the properties and the depth check.
#[derive(Default, Debug)]
struct Outcome {
    deepest: Vec<FlightState>,
    reached_fly_mission: bool,
    reached_done: bool,
    saw_takeover: bool,
}

/// Replays `run`, checking every property after every step. Returns the
/// first violated property as an error message.
fn replay(run: &Run) -> Result<Outcome, String> {
    let cfg = ExecutorConfig {
        variant: run.variant,
        launch: run.launch,
        ..ExecutorConfig::default()
    };
    let max_attempts = cfg.retry.max_attempts;
    let sync_timeout = cfg.post_flight_sync_timeout;
    let m = mission();
    let fences = FenceSet::new(&m.fences);
    let mut ex = Executor::new(cfg, m, MonoTime::ZERO);
    let mut v = FakeVehicle::new(run.variant);
    let mut now = MonoTime::ZERO;
    let mut out = Outcome::default();
    let mut checker = Checker::default();

    match run.start {
        Start::OnGround => {}
        Start::ArmedOnGround => v.t.armed = true,
        Start::Airborne(mode) => {
            v.t.armed = true;
            v.t.landed = LandedState::InAir;
            v.t.mode = Some(mode);
            v.t.position = Some(position(offset(300.0, 0.0), 40.0));
            v.t.mission_current = Some(2);
            checker.adopted_airborne = true;
        }
    }
    let feed =
        |ex: &mut Executor, v: &mut FakeVehicle, checker: &mut Checker, now: MonoTime, e: Event| {
            let before = Before::of(ex);
            let is_telemetry = matches!(e, Event::Telemetry(_));
            let cmds = ex.step(now, e.clone());
            checker.check(
                ex,
                &before,
                &e,
                is_telemetry,
                &cmds,
                now,
                &fences,
                max_attempts,
                sync_timeout,
            )?;
            v.react(&cmds);
            Ok::<_, String>(cmds)
        };

    feed(
        &mut ex,
        &mut v,
        &mut checker,
        now,
        Event::AutopilotLinkUp {
            autopilot: AutopilotKind::ArduPilot,
        },
    )?;
    feed(&mut ex, &mut v, &mut checker, now, Event::OperatorHeartbeat)?;
    let first = tel(&v.t);
    feed(&mut ex, &mut v, &mut checker, now, first)?;

    for (dt, s) in &run.steps {
        now = now + Duration::from_millis(*dt);
        let event = match s {
            Step::Oblige => {
                feed(&mut ex, &mut v, &mut checker, now, Event::OperatorHeartbeat)?;
                v.pilot(ex.state());
                match v.deliver() {
                    Some(e) => e,
                    None => match v.fly() {
                        Some(reached) => {
                            feed(&mut ex, &mut v, &mut checker, now, reached)?;
                            tel(&v.t)
                        }
                        None => tel(&v.t),
                    },
                }
            }
            Step::Tick => Event::Tick,
            Step::Refuse => v.refuse().unwrap_or(Event::Tick),
            Step::Lose => {
                v.lose();
                Event::Tick
            }
            Step::AutopilotLinkLost => Event::AutopilotLinkLost,
            Step::AutopilotLinkUp => Event::AutopilotLinkUp {
                autopilot: AutopilotKind::Px4,
            },
            Step::Position(n, e) => {
                let alt = v.t.position.map_or(0.0, |p| p.alt_rel_m);
                v.t.position = Some(position(offset(*n, *e), alt));
                tel(&v.t)
            }
            Step::Battery(pct) => {
                v.t.battery_remaining_pct = Some(*pct);
                tel(&v.t)
            }
            Step::Operator(action) => operator(action.clone()),
            Step::Hint(n, e) => Event::MiddleWaypointHint {
                hint_id: 1,
                target: loc(*n, *e, 35.0),
            },
            Step::Follow(f) => Event::TargetFollow(*f),
            Step::PeerRed => {
                Event::PeerHealth(ComponentHealth::red(Component::MissionClient, "fuzz"))
            }
            Step::SyncFails => {
                v.replies
                    .retain(|r| !matches!(r.event, Event::PostFlightSync { .. }));
                Event::PostFlightSync {
                    id: v.last_push.unwrap_or_default(),
                    outcome: mxd_core::executor::SyncOutcome::Persisted {
                        reason: "fuzz".into(),
                    },
                }
            }
            Step::UnknownLandedState => {
                v.t.landed = LandedState::Unknown;
                tel(&v.t)
            }
            Step::PilotMode(mode) => {
                if ex.state() == FlightState::Land {
                    v.t.mode = Some(*mode);
                }
                tel(&v.t)
            }
        };
        feed(&mut ex, &mut v, &mut checker, now, event)?;
        out.deepest.push(ex.state());
        out.reached_fly_mission |= ex.state() == FlightState::FlyMission;
        out.reached_done |= ex.state() == FlightState::Done;
        out.saw_takeover |= ex.failsafe_taken_over().is_some();
    }
    Ok(out)
}

/// What the executor looked like just before a step.
struct Before {
    state: FlightState,
    commanded: FailsafeAction,
    latched: FailsafeAction,
    taken_over: Option<FlightMode>,
}

impl Before {
    fn of(ex: &Executor) -> Before {
        Before {
            state: ex.state(),
            commanded: ex.failsafe_commanded(),
            latched: ex.failsafes().latched(),
            taken_over: ex.failsafe_taken_over(),
        }
    }
}

#[derive(Default)]
struct Checker {
    /// Every operation id seen: each attempt must get a fresh one.
    ids: std::collections::BTreeSet<mxd_core::intent::OpId>,
    adopted_airborne: bool,
    override_granted: bool,
    sync_entered_at: Option<MonoTime>,
}

impl Checker {
    #[allow(clippy::too_many_arguments)]
    fn check(
        &mut self,
        ex: &Executor,
        before: &Before,
        event: &Event,
        is_telemetry: bool,
        cmds: &[Output],
        now: MonoTime,
        fences: &FenceSet,
        max_attempts: u32,
        sync_timeout: Duration,
    ) -> Result<(), String> {
        let state = ex.state();
        let fw = ex.variant() == Variant::FixedWing;
        let ctx = || {
            format!(
                "after {event:?} at {now:?} ({} → {state}): {cmds:?}",
                before.state
            )
        };

        // Never ARMED / WAIT_AUTO / TAKE_OFF, and never Arm or Takeoff
        // commanded, without BIT_OK, unless the flight was adopted.
        let arms = |c: &Output| matches!(c.intent(), Some(Intent::Arm | Intent::Takeoff { .. }));
        for c in cmds {
            if let Some(id) = c.op_id()
                && !self.ids.insert(id)
            {
                return Err(format!("{id} handed out twice, {}", ctx()));
            }
            match c {
                Output::Notice(Notice::StateChanged {
                    to: FlightState::Armed | FlightState::WaitAuto | FlightState::TakeOff,
                    ..
                }) if !ex.bit_passed() && !self.adopted_airborne => {
                    return Err(format!("reached {state} without BIT_OK, {}", ctx()));
                }
                c if arms(c) && !ex.bit_passed() => {
                    return Err(format!("armed or took off without BIT_OK, {}", ctx()));
                }
                c if arms(c) && self.adopted_airborne => {
                    return Err(format!(
                        "an adopted airborne flight armed or took off, {}",
                        ctx()
                    ));
                }
                c if arms(c) && fw => {
                    return Err(format!("the executor armed a fixed-wing, {}", ctx()));
                }
                Output::Notice(Notice::Audit(a))
                    if a.accepted
                        && matches!(a.command, OperatorAction::OverrideBattery { .. }) =>
                {
                    self.override_granted = true;
                }
                _ => {}
            }
        }

        if ex.following_target() && state != FlightState::FlyMission {
            return Err(format!(
                "target-follow accepted outside FLY_MISSION, {}",
                ctx()
            ));
        }

        if let Some((t, attempts)) = ex.pending_attempts()
            && attempts > max_attempts
        {
            return Err(format!(
                "{t} attempted {attempts} times (max {max_attempts}), {}",
                ctx()
            ));
        }

        if ex.failsafes().latched() < before.latched {
            return Err(format!(
                "the latched failsafe action de-escalated, {}",
                ctx()
            ));
        }
        if ex.failsafe_commanded() < before.commanded {
            return Err(format!(
                "the commanded failsafe action de-escalated, {}",
                ctx()
            ));
        }

        // After a takeover of an obeyed failsafe, a mode is commanded only
        // on a worse event: a breach (past the backup distance) or a more
        // severe failsafe.
        let breach = match event {
            Event::Telemetry(t) => t.position.is_some_and(|p| {
                fences
                    .check_point(mxd_core::position::LatLon::new(p.lat_deg, p.lon_deg))
                    .is_err()
            }),
            _ => false,
        };
        let changes_mode = |i: &Intent| {
            matches!(
                i,
                Intent::SetMode(_) | Intent::ReturnToLaunch | Intent::Land | Intent::StartLanding
            )
        };
        if let Some(mode) = before.taken_over
            && actions(cmds).iter().any(changes_mode)
            && !breach
            && ex.failsafe_commanded() <= before.commanded
        {
            return Err(format!(
                "a mode was commanded over a takeover in {mode:?} without a worse event, {}",
                ctx()
            ));
        }

        let Event::Telemetry(t) = event else {
            return self.check_sync(ex, now, sync_timeout, &ctx);
        };
        debug_assert!(is_telemetry);
        let active = ex.failsafes_active();
        let intents = actions(cmds);
        let landing_level = |i: &Intent| matches!(i, Intent::Land | Intent::StartLanding);
        if breach
            && active
            && before.commanded < FailsafeAction::Rtl
            && before.state != FlightState::Land
        {
            let answered = intents
                .iter()
                .any(|i| *i == Intent::ReturnToLaunch || landing_level(i));
            if !answered {
                return Err(format!(
                    "a fence breach got no RTL in the same step, {}",
                    ctx()
                ));
            }
        }
        let floor = ex.config().battery.hard_floor_pct;
        let low = t.battery_remaining_pct.is_some_and(|p| p <= floor);
        if low && active && !self.override_granted {
            if ex.failsafe_commanded() != FailsafeAction::Land {
                return Err(format!("battery at the hard floor did not land, {}", ctx()));
            }
            let already_land_mode = t.mode == Some(FlightMode::Land);
            if before.commanded < FailsafeAction::Land
                && !fw
                && !already_land_mode
                && !intents.contains(&Intent::Land)
            {
                return Err(format!(
                    "battery at the hard floor: no Land command, {}",
                    ctx()
                ));
            }
        }
        self.check_sync(ex, now, sync_timeout, &ctx)
    }

    fn check_sync(
        &mut self,
        ex: &Executor,
        now: MonoTime,
        timeout: Duration,
        ctx: &dyn Fn() -> String,
    ) -> Result<(), String> {
        match ex.state() {
            FlightState::PostFlightSync => {
                let since = *self.sync_entered_at.get_or_insert(now);
                if now.saturating_since(since) >= timeout {
                    return Err(format!("POST_FLIGHT_SYNC outlived its timeout, {}", ctx()));
                }
            }
            _ => self.sync_entered_at = None,
        }
        Ok(())
    }
}

fn proptest_config() -> ProptestConfig {
    ProptestConfig {
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource(
            "proptest-regressions",
        ))),
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(proptest_config())]

    #[test]
    fn safety_properties_hold_after_every_step(r in run()) {
        if let Err(violation) = replay(&r) {
            prop_assert!(false, "{}", violation);
        }
    }

    #[test]
    fn post_flight_sync_reaches_done_even_when_every_push_fails(
        variant in prop_oneof![Just(Variant::Multirotor), Just(Variant::FixedWing)],
        gaps in prop::collection::vec(1u64..20_000, 1..40),
    ) {
        let mut r = Rig::new(auto_launch(variant));
        r.reach_fly_mission();
        r.at(0, operator(OperatorAction::ReturnToLaunch));
        r.tel(1_000, |t| {
            t.armed = false;
            t.landed = LandedState::OnGround;
        });
        prop_assert_eq!(r.state(), FlightState::PostFlightSync);
        let entered = r.now;
        for gap in gaps {
            r.at(gap, Event::Tick);
            if r.now.saturating_since(entered) >= r.ex.config().post_flight_sync_timeout {
                prop_assert_eq!(r.state(), FlightState::Done);
            }
        }
        r.at(60_000, Event::Tick);
        prop_assert_eq!(r.state(), FlightState::Done);
    }
}

/// The generator must actually exercise the flight: a run that never leaves
/// CONNECTED checks nothing. Deterministic seed, fixed sample.
#[test]
fn generated_runs_reach_deep_states() {
    let mut runner = TestRunner::deterministic();
    let strategy = run();
    let samples = 400;
    let (mut fly, mut done, mut fw_fly, mut takeovers) = (0, 0, 0, 0);
    let mut last_states = std::collections::BTreeMap::<(Variant, FlightState), usize>::new();
    for _ in 0..samples {
        let r = strategy.new_tree(&mut runner).expect("a value").current();
        let o = replay(&r).unwrap_or_else(|e| panic!("{e}\n{r:?}"));
        if let Some(last) = o.deepest.last() {
            *last_states.entry((r.variant, *last)).or_default() += 1;
        }
        fly += usize::from(o.reached_fly_mission);
        done += usize::from(o.reached_done);
        takeovers += usize::from(o.saw_takeover);
        fw_fly += usize::from(o.reached_fly_mission && r.variant == Variant::FixedWing);
    }
    eprintln!("final states: {last_states:?}");
    eprintln!(
        "of {samples} runs: {fly} reached FLY_MISSION ({fw_fly} fixed-wing), {done} reached DONE, {takeovers} saw a failsafe taken over"
    );
    assert!(
        takeovers * 100 >= samples * 2,
        "only {takeovers}/{samples} runs saw a failsafe taken over"
    );
    assert!(
        fly * 100 >= samples * 40,
        "only {fly}/{samples} runs reached FLY_MISSION"
    );
    assert!(
        fw_fly * 100 >= samples * 10,
        "only {fw_fly}/{samples} fixed-wing runs reached FLY_MISSION"
    );
    assert!(
        done * 100 >= samples * 15,
        "only {done}/{samples} runs reached DONE"
    );
}
