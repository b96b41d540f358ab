//! Scripted timelines of the failsafes through the executor: geofence
//! (both kinds, same step), battery thresholds and the signed override, the
//! operator lost-link ladder, obedience checks, and the fixed-wing landing.

mod executor_common;

use executor_common::*;
use mxd_core::executor::{
    AlertKind, Event, FlightState, Notice, OperatorAction, Output, TargetFollowEvent, Variant,
};
use mxd_core::failsafe::FailsafeAction;
use mxd_core::health::HealthColor;
use mxd_core::intent::Intent;
use mxd_core::telemetry::FlightMode;

fn flying(variant: Variant) -> Rig {
    let mut r = Rig::new(config(variant));
    r.reach_fly_mission();
    r
}

fn heartbeat(r: &mut Rig) {
    r.at(0, Event::OperatorHeartbeat);
}

#[test]
fn inclusion_exit_commands_rtl_in_the_same_step() {
    let mut r = flying(Variant::Multirotor);
    assert_eq!(actions(&r.fly_to(100, 900.0, 0.0)), vec![], "still inside");
    let cmds = r.fly_to(100, 1_050.0, 0.0);
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch]);
    assert!(cmds.iter().any(|c| matches!(c, Output::Notice(Notice::Alert(a)) if a.kind == AlertKind::Failsafe && a.message.contains("outside"))));
    assert_eq!(r.state(), FlightState::Land);
    assert_eq!(r.ex.metrics().geofence_violations, 1);
    // Still outside on the next sample: nothing new.
    assert_eq!(actions(&r.fly_to(100, 1_060.0, 0.0)), vec![]);
}

#[test]
fn exclusion_entry_commands_rtl_in_the_same_step_for_circles_and_polygons() {
    let mut r = flying(Variant::Multirotor);
    let cmds = r.fly_to(100, 0.0, 380.0);
    assert_eq!(
        actions(&cmds),
        vec![Intent::ReturnToLaunch],
        "inside the exclusion circle"
    );

    let mut r = flying(Variant::Multirotor);
    let cmds = r.fly_to(100, 500.0, -500.0);
    assert_eq!(
        actions(&cmds),
        vec![Intent::ReturnToLaunch],
        "inside the exclusion square"
    );
}

#[test]
fn failsafe_rtl_is_resent_only_while_the_mode_shows_it_was_not_obeyed() {
    let mut r = flying(Variant::Multirotor);
    r.fly_to(100, 1_050.0, 0.0);
    // The autopilot stays in AUTO: after 3 s the RTL is sent again, at most 3 times.
    heartbeat(&mut r);
    let rtl_count = |c: &[Output]| {
        actions(c)
            .iter()
            .filter(|i| **i == Intent::ReturnToLaunch)
            .count()
    };
    let mut resent = 0;
    for _ in 0..5 {
        heartbeat(&mut r);
        let cmds = r.tel(3_000, |_| {});
        resent += rtl_count(&cmds);
    }
    assert_eq!(resent, 3);
    assert_eq!(r.ex.metrics().failsafe_resends, 3);
    assert_eq!(r.ex.health(), HealthColor::Red);
    assert!(has_alert(&r.log, AlertKind::FailsafeNotObeyed));

    // An obeyed RTL is never re-sent.
    let mut r = flying(Variant::Multirotor);
    r.fly_to(100, 1_050.0, 0.0);
    let mut later = vec![];
    for _ in 0..5 {
        heartbeat(&mut r);
        later.extend(r.tel(3_000, |t| t.mode = Some(FlightMode::Rtl)));
    }
    assert_eq!(rtl_count(&later), 0);
}

#[test]
fn battery_at_rtl_threshold_returns_and_at_hard_floor_lands() {
    let mut r = flying(Variant::Multirotor);
    assert_eq!(
        actions(&r.tel(100, |t| t.battery_remaining_pct = Some(25.1))),
        vec![]
    );
    let cmds = r.tel(100, |t| t.battery_remaining_pct = Some(25.0));
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch]);
    assert_eq!(r.state(), FlightState::Land);
    assert_eq!(
        actions(&r.tel(100, |t| {
            t.mode = Some(FlightMode::Rtl);
            t.battery_remaining_pct = Some(20.0);
        })),
        vec![]
    );
    let cmds = r.tel(100, |t| t.battery_remaining_pct = Some(15.0));
    assert_eq!(
        actions(&cmds),
        vec![Intent::Land],
        "hard floor: land now, even while returning"
    );
    assert_eq!(r.ex.health(), HealthColor::Red);
    assert_eq!(r.ex.failsafe_commanded(), FailsafeAction::Land);
}

#[test]
fn battery_straight_to_hard_floor_lands_without_rtl() {
    let mut r = flying(Variant::Multirotor);
    let cmds = r.tel(100, |t| t.battery_remaining_pct = Some(14.0));
    assert_eq!(actions(&cmds), vec![Intent::Land]);
}

#[test]
fn signed_battery_override_moves_the_floor_and_is_audited() {
    let mut r = flying(Variant::Multirotor);
    let cmds = r.at(
        100,
        operator(OperatorAction::OverrideBattery { floor_pct: 10.0 }),
    );
    assert!(cmds.iter().any(|c| matches!(c, Output::Notice(Notice::Audit(a)) if a.accepted && a.operator_id == "op-1" && a.rationale == "test")));
    assert_eq!(
        actions(&r.tel(100, |t| t.battery_remaining_pct = Some(20.0))),
        vec![]
    );
    assert_eq!(
        actions(&r.tel(100, |t| t.battery_remaining_pct = Some(15.0))),
        vec![]
    );
    assert_eq!(
        actions(&r.tel(100, |t| t.battery_remaining_pct = Some(10.0))),
        vec![Intent::Land]
    );
}

#[test]
fn invalid_battery_override_is_refused_and_audited() {
    let mut r = flying(Variant::Multirotor);
    let cmds = r.at(
        100,
        operator(OperatorAction::OverrideBattery { floor_pct: 30.0 }),
    );
    assert!(cmds.iter().any(|c| matches!(c, Output::Notice(Notice::Audit(a)) if !a.accepted && a.reason.contains("below rtl_threshold"))));
    assert_eq!(
        actions(&r.tel(100, |t| t.battery_remaining_pct = Some(15.0))),
        vec![Intent::Land]
    );
}

#[test]
fn lost_link_ladder_warns_after_5s_and_returns_after_30s() {
    let mut r = flying(Variant::Multirotor);
    heartbeat(&mut r);
    let quiet = r.ticks(5_000);
    assert_eq!(actions(&quiet), vec![]);
    let cmds = r.ticks(100);
    assert!(
        has_alert(&cmds, AlertKind::OperatorLink),
        "degraded after 5 s: {cmds:?}"
    );
    assert_eq!(r.ex.health(), HealthColor::Yellow);
    assert_eq!(actions(&r.ticks(24_800)), vec![]);
    let cmds = r.ticks(200);
    assert_eq!(
        actions(&cmds),
        vec![Intent::ReturnToLaunch],
        "RTL just after 30 s of silence"
    );
    // The link coming back does not cancel the latched RTL or re-send it.
    heartbeat(&mut r);
    assert_eq!(
        actions(&r.tel(100, |t| t.mode = Some(FlightMode::Rtl))),
        vec![]
    );
    assert_eq!(r.state(), FlightState::Land);
}

#[test]
fn lost_link_during_target_follow_gets_a_further_30s_grace() {
    let mut r = flying(Variant::Multirotor);
    r.at(0, Event::TargetFollow(TargetFollowEvent::Started));
    heartbeat(&mut r);
    assert!(r.ex.following_target());
    assert_eq!(actions(&r.ticks(59_900)), vec![]);
    assert_eq!(actions(&r.ticks(200)), vec![Intent::ReturnToLaunch]);
    assert!(!r.ex.following_target(), "RTL ends the follow");
}

#[test]
fn fixed_wing_failsafe_rtl_is_followed_by_start_landing() {
    let mut r = flying(Variant::FixedWing);
    let cmds = r.fly_to(100, 0.0, 390.0);
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch]);
    assert_eq!(
        actions(&r.accept(100, |i| *i == Intent::ReturnToLaunch)),
        vec![Intent::StartLanding]
    );
    r.accept(100, |i| *i == Intent::StartLanding);
    // Flying the landing sequence in AUTO obeys the RTL: nothing re-sent.
    heartbeat(&mut r);
    assert_eq!(
        actions(&r.tel(4_000, |t| t.mode = Some(FlightMode::Auto))),
        vec![]
    );
}

#[test]
fn fixed_wing_hard_floor_jumps_to_the_landing_sequence() {
    let mut r = flying(Variant::FixedWing);
    let cmds = r.tel(100, |t| t.battery_remaining_pct = Some(12.0));
    assert_eq!(actions(&cmds), vec![Intent::StartLanding]);
    assert_eq!(r.state(), FlightState::Land);
}

#[test]
fn no_failsafe_acts_on_the_ground() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_bit_ok();
    let mut cmds = r.ticks(40_000);
    cmds.extend(r.fly_to(100, 5_000.0, 0.0));
    cmds.extend(r.tel(100, |t| t.battery_remaining_pct = Some(5.0)));
    assert!(
        !actions(&cmds)
            .iter()
            .any(|i| matches!(i, Intent::ReturnToLaunch | Intent::Land))
    );
}

#[test]
fn a_breach_during_the_missions_own_landing_still_returns_to_launch() {
    // LAND entered because the mission reached its landing item (AUTO), not
    // because of a failsafe: the fences still hold.
    let mut r = flying(Variant::Multirotor);
    let landing = r.ex.plan().items.len() as u16 - 1;
    r.tel(100, |t| t.mission_current = Some(landing));
    assert_eq!(r.state(), FlightState::Land);
    let cmds = r.fly_to(100, 0.0, 380.0);
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch], "{cmds:?}");

    // Once the autopilot is returning, a second cause sends nothing more.
    r.tel(100, |t| t.mode = Some(FlightMode::Rtl));
    assert_eq!(actions(&r.fly_to(100, 1_050.0, 0.0)), vec![]);
}

#[test]
fn mission_current_past_the_plan_is_not_taken_for_the_landing() {
    // PX4 reports seq 65535 while it checks a new mission; the link maps it
    // to None, and an index past the plan must not start LAND either.
    let mut r = flying(Variant::Multirotor);
    r.tel(100, |t| t.mission_current = Some(u16::MAX));
    assert_eq!(r.state(), FlightState::FlyMission);
    let cmds = r.fly_to(100, 0.0, 380.0);
    assert_eq!(
        actions(&cmds),
        vec![Intent::ReturnToLaunch],
        "fences enforced"
    );
}

#[test]
fn a_breach_on_a_planes_landing_approach_returns_and_lands_by_the_sequence_again() {
    // Chaos seeds 11 and 26: the added landing's approach drifted outside
    // the fence, mxd's RTL interrupted the landing sequence, and the plane
    // circled home at 100 m until the runner gave up, the battery floor
    // answered with "already landing".
    let mut r = flying(Variant::FixedWing);
    let last = u16::try_from(r.ex.plan().items.len() - 1).unwrap();
    r.tel(100, |t| {
        t.mode = Some(FlightMode::Auto);
        t.mission_current = Some(last);
    });
    assert_eq!(r.state(), FlightState::Land, "the plan's own landing");
    let cmds = r.fly_to(100, 0.0, 390.0);
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch]);
    assert_eq!(
        actions(&r.accept(100, |i| *i == Intent::ReturnToLaunch)),
        vec![Intent::StartLanding],
        "the landing sequence is flown again after the RTL"
    );
}

#[test]
fn a_plane_the_autopilot_takes_home_itself_is_landed_by_its_sequence() {
    // Chaos seed 6: the plane's own fence RTL in the mission; mxd followed
    // it down to LAND and the plane circled home until the time-out.
    let mut r = flying(Variant::FixedWing);
    let cmds = r.tel(100, |t| t.mode = Some(FlightMode::Rtl));
    assert_eq!(r.state(), FlightState::Land);
    let mut sent = actions(&cmds);
    sent.extend(actions(&r.tel(100, |t| t.mode = Some(FlightMode::Rtl))));
    assert_eq!(sent, vec![Intent::StartLanding]);
}

#[test]
fn a_pilot_taking_over_from_the_autopilots_own_rtl_is_left_in_charge() {
    // The simulated copter's own fence switched to RTL before mxd saw the
    // breach; the pilot then chose LOITER: mxd must say so once and not
    // put the vehicle back into RTL.
    let mut r = flying(Variant::Multirotor);
    r.tel(100, |t| t.mode = Some(FlightMode::Rtl));
    assert_eq!(r.state(), FlightState::Land);
    let mut cmds = r.tel(500, |t| t.mode = Some(FlightMode::Loiter));
    cmds.extend(r.ticks(10_000));
    assert!(
        !actions(&cmds).iter().any(|i| matches!(
            i,
            Intent::ReturnToLaunch | Intent::Land | Intent::SetMode(_)
        )),
        "{:?}",
        actions(&cmds)
    );
    assert!(has_alert(
        &cmds,
        mxd_core::executor::AlertKind::FailsafeTakenOver
    ));
}

#[test]
fn a_breach_while_the_battery_rtl_has_not_shown_sends_it_again_at_once() {
    let mut r = flying(Variant::Multirotor);
    heartbeat(&mut r);
    let cmds = r.tel(100, |t| t.battery_remaining_pct = Some(25.0));
    assert_eq!(actions(&cmds), vec![Intent::ReturnToLaunch], "battery RTL");
    // The RTL was lost: the vehicle flies on in AUTO and leaves the fence
    // well before the 3 s resend timer.
    heartbeat(&mut r);
    let cmds = r.fly_to(500, 1_050.0, 0.0);
    assert_eq!(
        actions(&cmds),
        vec![Intent::ReturnToLaunch],
        "the breach sends the RTL again now"
    );
    assert_eq!(r.ex.metrics().failsafe_resends, 1);
    // Once it shows, a breach that goes on asks nothing more.
    r.tel(100, |t| t.mode = Some(FlightMode::Rtl));
    heartbeat(&mut r);
    assert_eq!(actions(&r.fly_to(100, 1_060.0, 0.0)), vec![]);
}
