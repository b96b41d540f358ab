//! Fault injection: what the executor does when the world misbehaves.
//!
//! Each test flies with one scenario from `sitl/scenarios/test_*.toml` (the
//! sim injects the fault on the wire, in sim time) and checks the seed's
//! failure-mode table: bounded retry with a full re-upload on MISSION_ACK
//! rejection, health red and an operator alert when the budget is spent and
//! no attempt after that, and on a MAVLink link loss a pause (not a reset)
//! with red health, then a resume in the same state; a pilot who takes over
//! from a failsafe is left in charge.

use std::time::Duration;

use mxd_core::executor::{
    AlertKind, AlertSeverity, Command, FlightState, Notice, Output, Transition, Variant,
};
use mxd_core::health::HealthColor;
use mxd_core::intent::Intent;
use mxd_core::mission::PlanItem;
use mxd_core::mission::build::build_plan;
use mxd_core::telemetry::AutopilotKind;
use mxd_link::{ConnectionSpec, Link, LinkConfig};
use mxd_sitl::scenario::LinkFaultSpec;
use mxd_sitl::{Endpoint, LandedState, Profile, Scenario, SimConfig, Timing};
use mxd_sitl_runner::sitl::{Outcome, SitlVehicle};

use crate::util::{self, Flown};

const COPTER_LANDING_RADIUS_M: f64 = 5.0;

/// After the executor gives up, keep watching this long: longer than the
/// next backoff (4 s after a third failure), so a fourth attempt would show.
const WATCH_AFTER_HALT: Duration = Duration::from_secs(6);

fn is_increasing(ids: &[u32]) -> bool {
    ids.windows(2).all(|w| w[0] < w[1])
}

// This flight found an executor bug, since fixed (the link's `command::Effect`):
// when the COMMAND_ACK (ACCEPTED) of NAV_TAKEOFF was lost, the link's re-send
// reached a copter already climbing, ArduCopter answered FAILED ("can't take
// off again"), and the executor gave up in ARMED with the vehicle hovering at
// take-off altitude. A re-send now stops once telemetry shows the climb.
#[tokio::test(start_paused = true)]
async fn twenty_percent_loss_both_ways_still_uploads_intact_and_completes() {
    let mut opts = util::options(SitlVehicle::Copter, "lossy-20");
    opts.scenario = Some(util::scenario("test_lossy_20.toml"));
    // On the virtual clock: a lost COMMAND_LONG is re-sent after the link's
    // 1 s ACK timeout of the vehicle's own time, as on a real vehicle, and
    // every re-send lands well inside ArduCopter's 10 s DISARM_DELAY. (At a
    // wall-clock 25x that second was 25 s of sim time; at 8x, two lost in a
    // row disarmed the copter in one CI run in about 25.)
    util::on_virtual_clock(&mut opts);
    let f = util::fly(opts).await;

    // DONE with the seed's sequence: the upload was verified by a read-back
    // (MISSION_UPLOADED is entered only on `UploadOutcome::Verified`).
    util::assert_sequence(&f, Variant::Multirotor);
    // One MISSION_ITEM_REACHED in five is lost on this link, so the runner
    // may call the flight MissedWaypoints; what was reported must still be in
    // order, and the flown track must pass every waypoint in order.
    match &f.result.outcome {
        Outcome::Completed => {}
        Outcome::MissedWaypoints { reached, .. } => {
            assert!(is_increasing(reached), "out of order\n{}", f.describe());
        }
        other => panic!("lossy flight ended {other:?}\n{}", f.describe()),
    }
    util::assert_track_visits_waypoints_in_order(&f, 10.0);
    util::assert_landed_disarmed_near_return(&f, COPTER_LANDING_RADIUS_M);

    let sim = f.result.sim.as_ref().expect("sim summary");
    let lost_fraction =
        |dropped: u64, delivered: u64| dropped as f64 / (dropped + delivered) as f64;
    let (up, down) = (
        lost_fraction(sim.dropped_uplink, sim.rx_messages),
        lost_fraction(sim.dropped_downlink, sim.tx_messages),
    );
    assert!(
        (0.05..0.4).contains(&up) && (0.15..0.25).contains(&down),
        "the scenario's loss was not applied (uplink {up:.2}, downlink {down:.2}): {sim:?}"
    );
    let plan = build_plan(&f.mission(), Variant::Multirotor);
    assert_eq!(
        usize::from(sim.final_state.mission_count),
        plan.items.len() + 1,
        "the vehicle holds a different mission (home + {} items expected)",
        plan.items.len()
    );
    // ArduCopter reports MISSION_CURRENT 0 (state COMPLETE) once the mission is done, so the
    // current item does not show the end (sitl/conformance/fixtures/arducopter, flight).
    assert!(
        sim.final_state.mission_complete,
        "the vehicle did not get to the mission's last item: {:?}",
        sim.final_state
    );
}

/// The item ArduCopter hands back for `a` on the wire: positions to the 1e-7° of
/// MISSION_ITEM_INT, altitudes to the centimetre (it stores them in cm), a waypoint's hold
/// in whole seconds and its acceptance radius dropped (measured on real ArduCopter:
/// sitl/conformance/fixtures/arducopter, items.every_kind), everything else exactly.
fn same_on_the_wire(a: &PlanItem, b: &PlanItem) -> bool {
    let near = |x: &mxd_core::position::Location, y: &mxd_core::position::Location| {
        (x.lat_deg - y.lat_deg).abs() < 1.5e-7
            && (x.lon_deg - y.lon_deg).abs() < 1.5e-7
            && (x.alt_m - y.alt_m).abs() < 0.011
            && x.frame == y.frame
    };
    match (a.without_labels(), b.without_labels()) {
        (
            PlanItem::Waypoint {
                location: la,
                hold: ha,
                ..
            },
            PlanItem::Waypoint {
                location: lb,
                hold: hb,
                acceptance_radius_m: rb,
                ..
            },
        ) => near(&la, &lb) && hb == Duration::from_secs(ha.as_secs()) && rb == 0.0,
        (
            PlanItem::LoiterTime {
                location: la,
                hold: ha,
                ..
            },
            PlanItem::LoiterTime {
                location: lb,
                hold: hb,
                ..
            },
        ) => near(&la, &lb) && ha == hb,
        (PlanItem::Land { location: la }, PlanItem::Land { location: lb }) => near(&la, &lb),
        (
            PlanItem::ChangeSpeed {
                speed_m_s: sa,
                kind: ka,
            },
            PlanItem::ChangeSpeed {
                speed_m_s: sb,
                kind: kb,
            },
        ) => ka == kb && (sa - sb).abs() < 1e-3,
        (x, y) => x == y,
    }
}

/// The mission protocol itself under 20 % loss each way: the link uploads
/// the whole plan (mission, fence, rally) to the vehicle, and a separate
/// download afterwards hands back what ArduCopter keeps of what was sent.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_percent_loss_upload_downloads_back_item_for_item() {
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    cfg.speedup = util::SPEEDUP;
    cfg.seed = 20;
    cfg.scenario = Scenario {
        link: LinkFaultSpec {
            loss_percent: 20.0,
            ..LinkFaultSpec::default()
        },
        ..Scenario::default()
    };
    let sim = mxd_sitl::spawn(cfg, Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()))
        .await
        .expect("sim spawns");
    let spec = ConnectionSpec::parse(&format!("udpout:{}", sim.local_addr())).expect("spec");
    let (link, _events) = Link::connect(&spec, LinkConfig::default())
        .await
        .expect("link opens");

    let loaded = mxd::load::load(&util::root().join("config/sitl-copter.toml"), None)
        .expect("copter config loads");
    let plan = build_plan(&loaded.mission, Variant::Multirotor);
    let exchange = async {
        link.link_state()
            .wait_for(|s| s.up)
            .await
            .expect("link state");
        let report = link.upload_plan(&plan).await;
        let back = link.download_mission().await;
        (report, back)
    };
    let (report, back) = tokio::time::timeout(Duration::from_secs(60), exchange)
        .await
        .expect("upload and download within 60 s of wall time");
    let report = report.expect("upload_plan succeeds under 20 % loss");
    assert!(report.verified);
    assert_eq!(report.mission_items, plan.items.len());
    assert_eq!(report.fence_items, 6, "5 polygon vertices + 1 circle");
    let back = back.expect("download succeeds under 20 % loss");
    assert_eq!(back.len(), plan.items.len(), "downloaded {back:?}");
    for (i, (sent, got)) in plan.items.iter().zip(&back).enumerate() {
        assert!(
            same_on_the_wire(sent, got),
            "item {i}: sent {sent:?}, got {got:?}"
        );
    }
    let snapshot = sim.snapshot();
    assert_eq!(usize::from(snapshot.mission_count), plan.items.len() + 1);
    link.shutdown().await;
    let summary = sim.stop().await.expect("sim stops");
    assert!(summary.dropped_uplink > 0 && summary.dropped_downlink > 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_mission_rejections_are_retried_with_a_full_reupload() {
    let mut opts = util::options(SitlVehicle::Copter, "reject-twice");
    opts.scenario = Some(util::scenario("test_reject_twice.toml"));
    let f = util::fly(opts).await;
    util::assert_completed(&f);
    util::assert_sequence(&f, Variant::Multirotor);
    util::assert_landed_disarmed_near_return(&f, COPTER_LANDING_RADIUS_M);

    let uploads = f.uploads();
    assert_eq!(uploads.len(), 3, "{}", f.describe());
    let plans: Vec<_> = f
        .commands_where(|c| matches!(c, Output::Command(Command::UploadMission { .. })))
        .into_iter()
        .map(|(_, c)| match c {
            Output::Command(Command::UploadMission { plan, .. }) => plan.items.len(),
            _ => 0,
        })
        .collect();
    assert!(
        plans.iter().all(|&n| n == plans[0]),
        "not full re-uploads: {plans:?}"
    );
    let metrics = f.result.metrics.as_ref().expect("metrics");
    assert_eq!(
        metrics.retry_counts.get(&Transition::UploadMission),
        Some(&2),
        "{metrics:?}"
    );
    // Backoff: 1 s before the first retry, 2 s before the second (plus the
    // time each rejected upload took).
    assert!(uploads[1] - uploads[0] >= 1_000, "{uploads:?}");
    assert!(uploads[2] - uploads[1] >= 2_000, "{uploads:?}");
    assert!(
        f.alerts(AlertKind::TransitionFailed).is_empty(),
        "{}",
        f.describe()
    );
}

/// The checks shared by both variants when the autopilot rejects every
/// upload the budget allows: health red, one operator alert naming the
/// upload, exactly `max_attempts` uploads, none after the give-up.
/// `halted_in`: the state the executor stays in, when it stays in one.
fn assert_gave_up_on_upload(f: &Flown, halted_in: Option<FlightState>) {
    let max_attempts = f.config().executor.retry.max_attempts;
    assert_eq!(max_attempts, 3, "the seed's default budget");
    let Outcome::Halted(reason) = &f.result.outcome else {
        panic!("expected a halt\n{}", f.describe());
    };
    assert!(reason.contains("upload_mission"), "{reason}");

    let states = f.result.states();
    if let Some(halted_in) = halted_in {
        assert_eq!(
            states.last(),
            Some(&halted_in),
            "halted in the wrong state\n{}",
            f.describe()
        );
    }
    assert!(
        !states.contains(&FlightState::MissionUploaded),
        "{}",
        f.describe()
    );

    let uploads = f.uploads();
    assert_eq!(
        uploads.len(),
        max_attempts as usize,
        "not exactly max_attempts uploads\n{}",
        f.describe()
    );
    let failed = f.alerts(AlertKind::TransitionFailed);
    assert_eq!(failed.len(), 1, "{}", f.describe());
    let (gave_up_at, alert) = failed[0];
    assert_eq!(alert.severity, AlertSeverity::Critical);
    assert!(
        alert.message.contains("upload_mission")
            && alert
                .message
                .contains(&format!("after {max_attempts} attempts"))
            && alert.message.contains("no further attempts"),
        "{alert:?}"
    );
    assert!(
        uploads.iter().all(|&t| t <= gave_up_at),
        "an upload after the give-up: {uploads:?}, gave up at {gave_up_at}"
    );
    let watched_s = f.ended_unix_s - f.started_unix_s;
    let flight_over = states.last() == Some(&FlightState::Done);
    assert!(
        flight_over || watched_s >= gave_up_at as f64 / 1000.0 + WATCH_AFTER_HALT.as_secs_f64(),
        "the flight was not watched {WATCH_AFTER_HALT:?} past the give-up ({watched_s:.1} s)"
    );

    assert!(
        f.health_changes()
            .iter()
            .any(|(t, color, why)| *t >= gave_up_at
                && *color == HealthColor::Red
                && why.contains("upload_mission")),
        "no red health after the give-up: {:?}",
        f.health_changes()
    );
    let metrics = f.result.metrics.as_ref().expect("metrics");
    assert_eq!(metrics.health, HealthColor::Red, "{metrics:?}");
    if let Some(halted_in) = halted_in {
        assert_eq!(metrics.state, halted_in);
    }
    assert!(metrics.halted.is_some(), "{metrics:?}");
    assert!(
        f.sent(|i| matches!(i, Intent::SetMode(mxd_core::telemetry::FlightMode::Auto)))
            .is_empty(),
        "AUTO commanded without a mission\n{}",
        f.describe()
    );
    // Rejected at the end of the transfer: ArduPilot keeps nothing.
    assert!(f.final_state().mission_count <= 1, "{:?}", f.final_state());
}

/// A plane uploads before anyone arms, so a mission the autopilot will not
/// take stops the flight on the ground: the pilot (who arms only after an
/// accepted upload) never gets the chance.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plane_rejections_beyond_the_budget_halt_on_the_ground_red() {
    let mut opts = util::options(SitlVehicle::Plane, "reject-five-plane");
    opts.scenario = Some(util::scenario("test_reject_five.toml"));
    opts.watch_after_halt = WATCH_AFTER_HALT;
    let f = util::fly(opts).await;
    assert_gave_up_on_upload(&f, Some(FlightState::BitOk));

    let s = f.final_state();
    assert!(!s.armed, "the plane armed: {s:?}");
    assert_eq!(s.landed, LandedState::OnGround, "{s:?}");
    assert!(
        f.sent(|i| matches!(i, Intent::Arm | Intent::Takeoff { .. }))
            .is_empty(),
        "{}",
        f.describe()
    );
    assert!(
        !f.result.final_telemetry.armed,
        "telemetry shows armed: {:?}",
        f.result.final_telemetry
    );
}

/// A multirotor arms and climbs before it uploads (the seed's order), so the
/// same rejections find it airborne. It is not left hovering in GUIDED: the
/// give-up sends it home (RTL) and the executor follows it down, never into
/// AUTO with no mission.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_rejections_beyond_the_budget_return_home_and_land_red() {
    let mut opts = util::options(SitlVehicle::Copter, "reject-five-copter");
    opts.scenario = Some(util::scenario("test_reject_five.toml"));
    opts.watch_after_halt = WATCH_AFTER_HALT;
    let f = util::fly(opts).await;
    assert_gave_up_on_upload(&f, None);

    let gave_up_at = f.alerts(AlertKind::TransitionFailed)[0].0;
    let rtl = f.sent(|i| matches!(i, Intent::ReturnToLaunch));
    assert!(
        rtl.iter().any(|(t, _)| *t >= gave_up_at),
        "no RTL after the give-up\n{}",
        f.describe()
    );
    let states = f.result.states();
    let takeoff = states
        .iter()
        .position(|s| *s == FlightState::TakeOff)
        .expect("TAKE_OFF");
    assert_eq!(
        states.get(takeoff + 1),
        Some(&FlightState::Land),
        "{}",
        f.describe()
    );
    let s = f.final_state();
    assert!(!s.armed, "still armed after RTL: {s:?}");
    assert_eq!(s.landed, LandedState::OnGround, "{s:?}");
    assert!(s.alt_rel_m.abs() < 1.0, "{s:?}");
}

/// A MAVLink outage in FLY_MISSION, long enough (4 s wall) to exceed the
/// 1 s heartbeat timeout of `tests/fixtures/sitl-copter-link-outage.toml`:
/// the executor pauses with health red and the autopilot in charge, keeps
/// its state, and carries on in FLY_MISSION when the link is back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn link_outage_pauses_red_and_resumes_in_the_same_state() {
    let mut opts = util::options(SitlVehicle::Copter, "link-outage");
    opts.config = Some(util::fixture("sitl-copter-link-outage.toml"));
    opts.scenario = Some(util::scenario("test_link_outage.toml"));
    opts.timing = Timing::Fast;
    opts.speedup = 20.0;
    let f = util::fly(opts).await;
    util::assert_completed(&f);
    util::assert_sequence(&f, Variant::Multirotor);
    util::assert_landed_disarmed_near_return(&f, COPTER_LANDING_RADIUS_M);

    let link_alerts = f.alerts(AlertKind::AutopilotLink);
    let lost: Vec<_> = link_alerts
        .iter()
        .filter(|(_, a)| a.severity == AlertSeverity::Critical)
        .collect();
    let back: Vec<_> = link_alerts
        .iter()
        .filter(|(_, a)| a.severity == AlertSeverity::Info)
        .collect();
    assert!(
        !lost.is_empty(),
        "the outage was not noticed\n{}",
        f.describe()
    );
    let (lost_at, lost_alert) = lost[0];
    assert!(
        lost_alert.message.contains("FLY_MISSION"),
        "link lost outside FLY_MISSION: {lost_alert:?}"
    );
    let (back_at, back_alert) = back
        .iter()
        .find(|(t, _)| t >= lost_at)
        .expect("the link came back");
    assert!(
        back_alert.message.contains("resuming in FLY_MISSION"),
        "{back_alert:?}"
    );
    assert!(
        back_at - lost_at >= 2_000,
        "outage of {} ms is shorter than the scenario's",
        back_at - lost_at
    );

    // Paused, not reset: no state change while the link was down, FLY_MISSION
    // before it, LAND the next state after it.
    let changes: Vec<(u64, FlightState)> = f
        .commands_where(|c| matches!(c, Output::Notice(Notice::StateChanged { .. })))
        .into_iter()
        .filter_map(|(t, c)| match c {
            Output::Notice(Notice::StateChanged { to, .. }) => Some((t, *to)),
            _ => None,
        })
        .collect();
    assert!(
        changes.iter().all(|(t, _)| t < lost_at || t > back_at),
        "state changed while the link was down: {changes:?}"
    );
    let before = changes.iter().rev().find(|(t, _)| t <= lost_at);
    let after = changes.iter().find(|(t, _)| t >= back_at);
    assert_eq!(before.map(|c| c.1), Some(FlightState::FlyMission));
    assert_eq!(after.map(|c| c.1), Some(FlightState::Land));

    // Red for the link while it was down, green again once it was back.
    let health = f.health_changes();
    let red = health
        .iter()
        .find(|(t, color, why)| {
            *t >= *lost_at
                && *color == HealthColor::Red
                && why.contains("link to the autopilot lost")
        })
        .unwrap_or_else(|| panic!("no red health for the link loss: {health:?}"));
    assert!(red.0 <= *back_at, "{health:?}");
    assert!(
        health
            .iter()
            .any(|(t, color, _)| t >= back_at && *color == HealthColor::Green),
        "health did not recover: {health:?}"
    );
    assert!(
        f.sent(|i| matches!(i, Intent::ReturnToLaunch | Intent::Land))
            .is_empty(),
        "the executor overrode the autopilot's failsafe\n{}",
        f.describe()
    );
}

/// Out of the fence, mxd's RTL obeyed, then the pilot takes over in LOITER
/// (the simulated vehicle's RC, 4 s after the RTL), holds it 40 s of sim
/// time and lands. At 10x that hold is 4 s of wall time, past the 3 s after
/// which mxd used to send its RTL again over the pilot.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pilot_taking_over_from_the_fence_rtl_is_left_in_charge() {
    let mut opts = util::options(SitlVehicle::Copter, "takeover");
    opts.scenario = Some(util::scenario("test_push_out_takeover.toml"));
    opts.speedup = 10.0;
    let f = util::fly(opts).await;
    crate::judge::takeover_left_alone(
        &f,
        AutopilotKind::ArduPilot,
        "LOITER",
        Duration::from_millis(3_500),
    );
}
