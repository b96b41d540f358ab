//! Scripted timelines of late answers: every attempt carries a fresh id and
//! only the awaited one counts. The link can still be waiting for an ACK
//! (or finishing an upload) after the executor has given up on that attempt
//! and sent another; each test here delivers such a late answer at the worst
//! moment and checks that it is not credited to what came after.

mod executor_common;

use executor_common::*;
use mxd_core::executor::{
    CommandOutcome, Event, FlightState, TargetFollowEvent, Transition, Variant,
};
use mxd_core::intent::Intent;
use mxd_core::telemetry::FlightMode;

#[test]
fn a_late_accepted_for_attempt_one_is_not_credited_to_attempt_two() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.reach_bit_ok();
    assert_eq!(
        actions(&r.tel(100, |t| t.mode = Some(FlightMode::Guided))),
        vec![Intent::Arm]
    );
    let first = r.id_of(|i| *i == Intent::Arm);
    // No answer within command_timeout (5 s); the retry follows 1 s later.
    r.ticks(5_000);
    assert_eq!(actions(&r.ticks(1_000)), vec![Intent::Arm]);
    let second = r.id_of(|i| *i == Intent::Arm);
    assert_ne!(first, second, "a retry is a new attempt with a new id");

    // The link was still waiting on the first attempt; its ACCEPTED comes now.
    let cmds = r.at(
        100,
        Event::CommandFinished {
            id: first,
            outcome: CommandOutcome::Accepted,
        },
    );
    assert!(no_operations(&cmds));
    assert_eq!(r.state(), FlightState::BitOk);

    // The second attempt's own refusal is what counts: recorded at once and
    // retried after the 2 s backoff. Credited to the late ACCEPTED, the
    // executor would have waited for the arm to show, swallowed this
    // refusal, and retried only after the effect deadline.
    r.answer(
        100,
        |i| *i == Intent::Arm,
        CommandOutcome::Denied {
            reason: Some("PreArm: Throttle too high".into()),
        },
    );
    assert_eq!(
        r.ex.metrics()
            .last_failure
            .get(&Transition::Arm)
            .map(String::as_str),
        Some("denied: PreArm: Throttle too high")
    );
    assert_eq!(actions(&r.ticks(1_900)), vec![]);
    assert_eq!(actions(&r.ticks(200)), vec![Intent::Arm], "retry 2 at +2 s");
    assert_eq!(r.ex.pending_attempts(), Some((Transition::Arm, 3)));
    assert_eq!(
        r.ex.metrics().late_outcomes,
        1,
        "the late answer is counted"
    );
}

#[test]
fn a_late_verified_from_a_cancelled_upload_does_not_complete_a_newer_one() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_fly_mission();
    r.at(0, Event::OperatorHeartbeat);
    let original = std::sync::Arc::clone(r.ex.plan());
    r.tel(100, |t| t.mission_current = Some(2));
    r.at(
        100,
        Event::MiddleWaypointHint {
            hint_id: 7,
            target: loc(300.0, 150.0, 35.0),
        },
    );
    let patch = r.upload_id();
    // A target-follow starts and ends while the patch is still uploading:
    // the patch is dropped and the route resumed with a new upload.
    r.at(0, Event::TargetFollow(TargetFollowEvent::Started));
    r.tel(100, |t| {
        t.position = Some(position(offset(350.0, 200.0), 40.0))
    });
    let cmds = r.at(100, Event::TargetFollow(TargetFollowEvent::Released));
    let resumed = uploads(&cmds);
    assert_eq!(resumed.len(), 1, "the resume upload");
    assert_ne!(r.upload_id(), patch);

    // The cancelled patch upload finishes now.
    let cmds = r.at(
        200,
        Event::MissionUploadFinished {
            id: patch,
            outcome: mxd_core::executor::UploadOutcome::Verified,
        },
    );
    assert!(
        no_operations(&cmds),
        "no set-current for a plan not yet on board: {cmds:?}"
    );
    assert_eq!(
        r.ex.plan(),
        &original,
        "the resumed plan is not on board yet"
    );
    assert_eq!(r.ex.metrics().late_outcomes, 1);

    // The resume upload's own answer completes it.
    assert_eq!(
        actions(&r.verify(300)),
        vec![Intent::SetCurrent { plan_index: 1 }]
    );
    assert_eq!(r.ex.plan(), &resumed[0]);
}

#[test]
fn a_late_rtl_ack_does_not_start_a_fixed_wing_landing_twice() {
    let mut r = Rig::new(config(Variant::FixedWing));
    r.reach_fly_mission();
    let start_landings = |r: &Rig| {
        actions(&r.log)
            .iter()
            .filter(|i| **i == Intent::StartLanding)
            .count()
    };
    assert_eq!(
        actions(&r.fly_to(100, 0.0, 390.0)),
        vec![Intent::ReturnToLaunch]
    );
    let first_rtl = r.id_of(|i| *i == Intent::ReturnToLaunch);
    // A ground station holds the plane in GUIDED: the RTL is sent again.
    r.at(0, Event::OperatorHeartbeat);
    r.tel(100, |t| t.mode = Some(FlightMode::Guided));
    assert_eq!(actions(&r.tel(3_000, |_| {})), vec![Intent::ReturnToLaunch]);

    // The first RTL's ACCEPTED arrives late: the executor waits for the
    // re-sent one (or the mode) before it jumps to the landing sequence.
    let cmds = r.at(
        100,
        Event::CommandFinished {
            id: first_rtl,
            outcome: CommandOutcome::Accepted,
        },
    );
    assert!(no_operations(&cmds), "{cmds:?}");
    assert_eq!(start_landings(&r), 0);
    assert_eq!(r.ex.metrics().late_outcomes, 1);

    assert_eq!(
        actions(&r.accept(100, |i| *i == Intent::ReturnToLaunch)),
        vec![Intent::StartLanding]
    );
    r.accept(100, |i| *i == Intent::StartLanding);
    r.at(0, Event::OperatorHeartbeat);
    r.tel(100, |t| t.mode = Some(FlightMode::Rtl));
    r.tel(100, |t| t.mode = Some(FlightMode::Auto));
    // Answered again (a duplicate through a proxy): still one landing start.
    r.at(
        100,
        Event::CommandFinished {
            id: first_rtl,
            outcome: CommandOutcome::Accepted,
        },
    );
    assert_eq!(start_landings(&r), 1, "{:#?}", r.log);
    assert_eq!(r.state(), FlightState::Land);
}

#[test]
fn a_late_bit_environment_is_not_evaluated_for_the_next_request() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.at(
        0,
        Event::AutopilotLinkUp {
            autopilot: mxd_core::telemetry::AutopilotKind::ArduPilot,
        },
    );
    r.tel(100, |_| {});
    let first = latest_id(&r.log, |c| {
        matches!(
            c,
            mxd_core::executor::Output::Command(
                mxd_core::executor::Command::RequestBitEnvironment { .. }
            )
        )
    })
    .expect("HEALTH_OK requests the BIT");
    // No answer within bit_timeout (10 s); the request is repeated 1 s later.
    r.ticks(10_000);
    assert_eq!(bit_requests(&r.ticks(1_000)), 1);

    // The first request's facts arrive now, from before whatever changed.
    let cmds = r.at(
        100,
        Event::BitEnvironment {
            id: first,
            env: Box::new(good_bit_env()),
        },
    );
    assert_eq!(r.state(), FlightState::HealthOk, "{cmds:?}");
    assert!(no_operations(&cmds));

    r.tel(100, |_| {});
    r.bit(100, good_bit_env());
    assert_eq!(r.state(), FlightState::BitOk);
    assert_eq!(
        r.ex.metrics().late_outcomes,
        1,
        "the late answer is counted"
    );
}
