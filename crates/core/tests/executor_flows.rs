//! Scripted timelines of the executor's lifecycle: whole flights per
//! variant, retries and give-up, BIT outcomes, adoption, autopilot link loss
//! and post-flight sync. Each test advances `MonoTime`, feeds one event and
//! asserts the exact commands that come back.

mod executor_common;

use std::sync::Arc;
use std::time::Duration;

use executor_common::*;
use mxd_core::bit::MapObjectsPull;
use mxd_core::executor::{
    AlertKind, Command, CommandOutcome, Event, FlightState, MissionRejection, Notice,
    OperatorAction, Output, SyncOutcome, Transition, UploadOutcome, Variant,
};
use mxd_core::health::{Component, ComponentHealth, HealthColor};
use mxd_core::intent::Intent;
use mxd_core::telemetry::{AutopilotKind, FlightMode, LandedState, Sensor, Telemetry};

fn link_up() -> Event {
    Event::AutopilotLinkUp {
        autopilot: AutopilotKind::ArduPilot,
    }
}

#[test]
fn multirotor_happy_flight_walks_the_seed_sequence_with_exact_commands() {
    let mut r = Rig::new(config(Variant::Multirotor));
    let plan = Arc::new(vehicle_plan(Variant::Multirotor));

    assert_eq!(actions(&r.at(0, link_up())), vec![]);
    assert_eq!(r.state(), FlightState::Connected);
    r.at(10, Event::OperatorHeartbeat);
    let cmds = r.tel(100, |_| {});
    assert_eq!(actions(&cmds), vec![]);
    assert_eq!(bit_requests(&cmds), 1);
    assert_eq!(r.state(), FlightState::HealthOk);
    assert!(no_operations(&r.bit(50, good_bit_env())));
    assert_eq!(r.state(), FlightState::BitOk);

    // No arming without the operator's launch.
    assert!(no_operations(&r.ticks(2_000)));
    assert_eq!(r.state(), FlightState::BitOk);
    r.at(0, Event::OperatorHeartbeat);
    let cmds = r.at(100, operator(OperatorAction::Launch));
    assert_eq!(actions(&cmds), vec![Intent::SetMode(FlightMode::Guided)]);
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Audit(a)) if a.accepted))
    );

    assert!(no_operations(
        &r.accept(50, |i| *i == Intent::SetMode(FlightMode::Guided))
    ));
    assert_eq!(
        actions(&r.tel(100, |t| t.mode = Some(FlightMode::Guided))),
        vec![Intent::Arm]
    );
    assert!(no_operations(&r.accept(50, |i| *i == Intent::Arm)));
    assert_eq!(
        actions(&r.tel(100, |t| t.armed = true)),
        vec![Intent::Takeoff { alt_m: 30.0 }]
    );
    assert_eq!(r.state(), FlightState::Armed);
    r.accept(50, |i| matches!(i, Intent::Takeoff { .. }));
    assert_eq!(r.state(), FlightState::TakeOff);
    assert!(no_operations(&r.tel(1_000, |t| {
        t.landed = LandedState::InAir;
        t.position = Some(position(HOME, 15.0));
    })));
    let cmds = r.tel(1_000, |t| t.position = Some(position(HOME, 29.2)));
    assert_eq!(actions(&cmds), vec![]);
    assert_eq!(uploads(&cmds), vec![Arc::clone(&plan)]);
    assert_eq!(
        actions(&r.verify(500)),
        vec![Intent::SetMode(FlightMode::Auto)]
    );
    assert_eq!(r.state(), FlightState::MissionUploaded);
    r.tel(100, |t| {
        t.mode = Some(FlightMode::Auto);
        t.mission_current = Some(0);
    });
    assert_eq!(r.state(), FlightState::FlyMission);

    // Fly the route; the Land item becoming current is LAND.
    for i in 1..plan.items.len() {
        r.at(100, Event::OperatorHeartbeat);
        r.tel(900, |t| t.mission_current = Some(u16::try_from(i).unwrap()));
    }
    assert_eq!(r.state(), FlightState::Land);
    r.tel(2_000, |t| t.landed = LandedState::OnGround);
    assert_eq!(r.state(), FlightState::Land, "still armed");
    let cmds = r.tel(2_000, |t| t.armed = false);
    assert_eq!(actions(&cmds), vec![]);
    assert_eq!(pushes(&cmds), vec![mission().id]);
    assert_eq!(r.state(), FlightState::PostFlightSync);
    r.sync(500, SyncOutcome::Delivered);
    assert_eq!(r.state(), FlightState::Done);

    let mut seen = vec![FlightState::Disconnected];
    seen.extend(states_entered(&r.log));
    assert_eq!(seen, Variant::Multirotor.sequence());
    assert_eq!(r.ex.health(), HealthColor::Green);
    assert!(r.ex.metrics().transition_failures_by_state.is_empty());
}

#[test]
fn fixed_wing_happy_flight_uploads_then_waits_for_the_pilot() {
    let mut r = Rig::new(config(Variant::FixedWing));
    let plan = Arc::new(vehicle_plan(Variant::FixedWing));
    r.at(0, link_up());
    r.at(10, Event::OperatorHeartbeat);
    r.tel(100, |_| {});
    // BIT_OK goes straight to the upload: no launch command, no arming.
    let cmds = r.bit(50, good_bit_env());
    assert_eq!(actions(&cmds), vec![]);
    assert_eq!(uploads(&cmds), vec![Arc::clone(&plan)]);
    assert_eq!(r.state(), FlightState::BitOk);
    let cmds = r.verify(2_000);
    assert!(no_operations(&cmds));
    assert_eq!(
        states_entered(&cmds),
        vec![FlightState::MissionUploaded, FlightState::WaitAuto]
    );

    // The executor never arms a plane or switches it to AUTO.
    let waited = r.ticks(10_000);
    assert!(no_operations(&waited));
    assert!(
        !actions(&r.log)
            .iter()
            .any(|i| matches!(i, Intent::Arm | Intent::SetMode(_) | Intent::Takeoff { .. }))
    );
    r.at(0, Event::OperatorHeartbeat);
    r.tel(100, |t| t.armed = true);
    assert_eq!(
        r.state(),
        FlightState::WaitAuto,
        "armed but not in AUTO yet"
    );
    r.tel(100, |t| {
        t.mode = Some(FlightMode::Auto);
        t.mission_current = Some(0);
    });
    assert_eq!(r.state(), FlightState::FlyMission);
    r.tel(3_000, |t| {
        t.landed = LandedState::InAir;
        t.position = Some(position(HOME, 30.0));
        t.mission_current = Some(1);
    });
    let land_start = plan
        .items
        .iter()
        .position(|i| *i == mxd_core::mission::PlanItem::LandStart)
        .unwrap();
    for i in 2..=land_start {
        r.at(100, Event::OperatorHeartbeat);
        r.tel(900, |t| t.mission_current = Some(u16::try_from(i).unwrap()));
    }
    assert_eq!(r.state(), FlightState::Land);
    r.tel(5_000, |t| {
        t.landed = LandedState::OnGround;
        t.armed = false;
    });
    assert_eq!(r.state(), FlightState::PostFlightSync);
    r.sync(100, SyncOutcome::Delivered);

    let mut seen = vec![FlightState::Disconnected];
    seen.extend(states_entered(&r.log));
    assert_eq!(seen, Variant::FixedWing.sequence());
}

#[test]
fn auto_launch_policy_arms_without_an_operator_command() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.at(0, link_up());
    r.tel(100, |_| {});
    let cmds = r.bit(50, good_bit_env());
    assert_eq!(actions(&cmds), vec![Intent::SetMode(FlightMode::Guided)]);
}

#[test]
fn launch_before_bit_ok_is_refused_and_audited() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.at(0, link_up());
    let cmds = r.at(100, operator(OperatorAction::Launch));
    assert_eq!(actions(&cmds), vec![]);
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Audit(a)) if !a.accepted && a.reason.contains("BIT_OK")))
    );
    assert!(has_alert(&cmds, AlertKind::OperatorCommandRejected));
    // It is not remembered: BIT_OK still waits for a launch.
    r.tel(100, |_| {});
    r.bit(50, good_bit_env());
    assert!(no_operations(&r.ticks(1_000)));
}

#[test]
fn arm_denied_is_retried_with_backoff_then_given_up_with_health_red() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.reach_bit_ok();
    assert_eq!(
        actions(&r.tel(100, |t| t.mode = Some(FlightMode::Guided))),
        vec![Intent::Arm]
    );
    let denied = || CommandOutcome::Denied {
        reason: Some("PreArm: RC not calibrated".into()),
    };
    let arm = |i: &Intent| *i == Intent::Arm;
    // Attempt 1 denied at t; default policy: retry after 1 s, then 2 s.
    assert_eq!(actions(&r.answer(100, arm, denied())), vec![]);
    assert_eq!(actions(&r.at(900, Event::Tick)), vec![], "not before 1 s");
    assert_eq!(
        actions(&r.at(100, Event::Tick)),
        vec![Intent::Arm],
        "retry 1 at +1 s"
    );
    assert_eq!(actions(&r.answer(100, arm, denied())), vec![]);
    assert_eq!(actions(&r.at(1_900, Event::Tick)), vec![], "not before 2 s");
    assert_eq!(
        actions(&r.at(100, Event::Tick)),
        vec![Intent::Arm],
        "retry 2 at +2 s"
    );
    assert_eq!(r.ex.pending_attempts(), Some((Transition::Arm, 3)));
    let cmds = r.answer(100, arm, denied());
    assert!(has_alert(&cmds, AlertKind::TransitionFailed));
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::HealthChanged { color: HealthColor::Red, reason }) if reason.contains("arm")))
    );
    assert_eq!(r.ex.health(), HealthColor::Red);
    assert!(r.ex.halted().unwrap().contains("PreArm: RC not calibrated"));
    // No further attempts, ever.
    assert!(no_operations(&r.ticks(60_000)));
    assert_eq!(r.state(), FlightState::BitOk);
    let m = r.ex.metrics();
    assert_eq!(
        m.transition_failures_by_state.get(&FlightState::BitOk),
        Some(&3)
    );
    assert_eq!(m.retry_counts.get(&Transition::Arm), Some(&2));
    // The operator's abort ends it.
    r.at(100, operator(OperatorAction::Abort));
    assert_eq!(r.state(), FlightState::PostFlightSync);
}

#[test]
fn a_command_with_no_answer_times_out_and_is_retried() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.reach_bit_ok();
    assert!(actions(&r.log).contains(&Intent::SetMode(FlightMode::Guided)));
    // No ACK, no mode change: after command_timeout (5 s) the attempt fails,
    // the retry follows 1 s later.
    assert_eq!(actions(&r.ticks(4_900)), vec![]);
    assert_eq!(actions(&r.ticks(100)), vec![]);
    assert_eq!(
        actions(&r.ticks(1_000)),
        vec![Intent::SetMode(FlightMode::Guided)]
    );
    assert_eq!(
        r.ex.metrics()
            .last_failure
            .get(&Transition::SetModeGuided)
            .map(String::as_str),
        Some("no answer within 5s")
    );
}

#[test]
fn mission_rejection_is_reuploaded_in_full_and_gives_up_after_three_attempts() {
    let mut r = Rig::new(config(Variant::FixedWing));
    r.reach_bit_ok();
    let rejected = || UploadOutcome::Rejected {
        reason: MissionRejection::NoSpace,
    };
    let uploads = |c: &[Output]| uploads(c).len();
    assert_eq!(uploads(&r.log), 1);
    r.upload_outcome(100, rejected());
    assert_eq!(uploads(&r.ticks(1_000)), 1);
    r.upload_outcome(100, UploadOutcome::TimedOut);
    assert_eq!(uploads(&r.ticks(2_000)), 1);
    let cmds = r.upload_outcome(100, rejected());
    assert!(cmds.iter().any(
        |c| matches!(c, Output::Notice(Notice::Alert(a)) if a.kind == AlertKind::TransitionFailed
        && a.message.contains("upload_mission") && a.message.contains("no space"))
    ));
    assert_eq!(uploads(&r.ticks(30_000)), 0);
    assert_eq!(r.state(), FlightState::BitOk);
    assert_eq!(r.ex.health(), HealthColor::Red);
}

#[test]
fn health_gate_holds_in_connected_and_alerts_once_per_reason() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.at(0, link_up());
    let cmds = r.tel(100, |t| {
        t.unhealthy_sensors = vec![Sensor::Mag];
        t.battery_remaining_pct = Some(40.0);
    });
    assert_eq!(r.state(), FlightState::Connected);
    assert_eq!(
        cmds.iter()
            .filter(
                |c| matches!(c, Output::Notice(Notice::Alert(a)) if a.kind == AlertKind::HealthGate)
            )
            .count(),
        2
    );
    let again = r.tel(100, |t| t.battery_remaining_pct = Some(39.0));
    assert!(
        !has_alert(&again, AlertKind::HealthGate),
        "same reasons are not repeated: {again:?}"
    );
    let peer = r.at(
        100,
        Event::PeerHealth(ComponentHealth::red(
            Component::ScanController,
            "camera gone",
        )),
    );
    assert_eq!(
        peer.iter()
            .filter(
                |c| matches!(c, Output::Notice(Notice::Alert(a)) if a.kind == AlertKind::HealthGate)
            )
            .count(),
        1
    );
    assert_eq!(bit_requests(&r.log), 0);
    r.at(
        100,
        Event::PeerHealth(ComponentHealth::green(Component::ScanController)),
    );
    r.tel(100, |t| {
        t.unhealthy_sensors.clear();
        t.battery_remaining_pct = Some(90.0);
    });
    assert_eq!(r.state(), FlightState::HealthOk);
}

#[test]
fn health_gate_names_what_the_autopilot_flies_without_and_passes() {
    // Real ArduPlane: terrain present, enabled and unhealthy (no terrain
    // data), and it arms. The gate says so once and goes on.
    let mut r = Rig::new(config(Variant::FixedWing));
    r.at(0, link_up());
    let cmds = r.tel(100, |t| t.unhealthy_sensors = vec![Sensor::Terrain]);
    assert_eq!(r.state(), FlightState::HealthOk, "{cmds:?}");
    let alert = cmds
        .iter()
        .find_map(|c| match c {
            Output::Notice(Notice::Alert(a)) if a.kind == AlertKind::HealthGate => Some(a),
            _ => None,
        })
        .expect("the terrain report is surfaced");
    assert_eq!(alert.severity, mxd_core::executor::AlertSeverity::Info);
    assert!(alert.message.contains("terrain"), "{}", alert.message);

    // The pre-arm verdict does block, and is named.
    let mut r = Rig::new(config(Variant::FixedWing));
    r.at(0, link_up());
    let cmds = r.tel(100, |t| {
        t.unhealthy_sensors = vec![Sensor::PreArm, Sensor::Terrain]
    });
    assert_eq!(r.state(), FlightState::Connected);
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Alert(a))
            if a.kind == AlertKind::HealthGate && a.message == "health gate: unhealthy: pre_arm")),
        "{cmds:?}"
    );
    r.tel(100, |t| t.unhealthy_sensors = vec![Sensor::Terrain]);
    assert_eq!(r.state(), FlightState::HealthOk);
}

#[test]
fn health_gate_waits_for_gps_time_the_bit_binds_the_clock_to() {
    // Under 20 % loss the first SYSTEM_TIME can come after the EKF is
    // ready; a BIT run before it could only fail on the wall clock.
    let mut r = Rig::new(config(Variant::Multirotor));
    r.at(0, link_up());
    let cmds = r.tel(100, |t| t.gps_time_unix_ms = None);
    assert_eq!(r.state(), FlightState::Connected);
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Alert(a))
            if a.kind == AlertKind::HealthGate && a.message.contains("GPS time"))),
        "{cmds:?}"
    );
    r.tel(100, |t| t.gps_time_unix_ms = Some(1_700_000_000_000));
    assert_eq!(r.state(), FlightState::HealthOk);
}

#[test]
fn a_plane_whose_rtl_autoland_is_off_fails_the_bit_with_the_fix() {
    // Real ArduPlane refuses to arm with our DO_LAND_START while
    // RTL_AUTOLAND is 0; the BIT says so before anyone tries.
    let mut r = Rig::new(config(Variant::FixedWing));
    assert_eq!(
        r.ex.bit_params_wanted(),
        Vec::<&str>::new(),
        "autopilot not known yet"
    );
    r.at(0, link_up());
    assert!(r.ex.bit_params_wanted().contains(&"RTL_AUTOLAND"));
    r.tel(100, |_| {});
    assert_eq!(r.state(), FlightState::HealthOk);
    assert!(
        r.log.iter().any(
            |c| matches!(c, Output::Command(Command::RequestBitEnvironment { autopilot_params, .. })
            if autopilot_params.iter().any(|p| p == "RTL_AUTOLAND"))
        ),
        "the BIT request names the parameters to read"
    );
    let mut env = good_bit_env();
    env.autopilot_params
        .insert("RTL_AUTOLAND".into(), Some(0.0));
    let cmds = r.bit(50, env);
    assert_eq!(r.state(), FlightState::HealthOk, "no transition on FAIL");
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Alert(a))
            if a.kind == AlertKind::BitFailed && a.message.contains("set RTL_AUTOLAND to 2"))),
        "{cmds:?}"
    );
}

#[test]
fn the_bit_sets_the_backup_fence_and_fails_if_the_autopilot_keeps_its_own() {
    // ArduCopter (the rig's link_up): the BIT request carries the values
    // to set, and names them among the parameters to read back.
    let cfg = config(Variant::Multirotor);
    assert!(cfg.bit.backup_fence, "on by default");
    let mut r = Rig::new(cfg);
    r.at(0, link_up());
    r.tel(100, |_| {});
    assert_eq!(r.state(), FlightState::HealthOk);
    let asked = r
        .log
        .iter()
        .find_map(|c| match c {
            Output::Command(Command::RequestBitEnvironment {
                autopilot_params,
                set_params,
                fences,
                ..
            }) => Some((autopilot_params.clone(), set_params.clone(), fences.clone())),
            _ => None,
        })
        .expect("a BIT request");
    // The fences go up with the BIT, before take-off, as the copy the
    // autopilot enforces: ArduCopter refuses to arm with FENCE_TYPE 4 and
    // no polygon on board.
    assert_eq!(
        asked.2.as_ref().map(|p| p.fences.clone()),
        Some(mxd_core::geofence::backup::expanded(
            &mission().fences,
            100.0
        )),
        "the backup fence's lists go up before the BIT reads"
    );
    let set: Vec<(&str, f32)> = asked.1.iter().map(|(n, v)| (n.as_str(), *v)).collect();
    assert_eq!(
        set,
        vec![
            ("FENCE_ENABLE", 1.0),
            ("FENCE_TYPE", 4.0),
            ("FENCE_ACTION", 1.0)
        ]
    );
    for (name, _) in &set {
        assert!(asked.0.iter().any(|p| p == name), "{name} read back");
    }
    // The autopilot kept FENCE_TYPE 7: no second layer, no flight.
    let mut env = good_bit_env();
    env.autopilot_params.insert("FENCE_TYPE".into(), Some(7.0));
    let cmds = r.bit(50, env);
    assert_eq!(r.state(), FlightState::HealthOk, "no transition on FAIL");
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Alert(a))
            if a.kind == AlertKind::BitFailed && a.message.contains("FENCE_TYPE reads 7, not 4"))),
        "{cmds:?}"
    );

    let mut plan = r.ex.plan().as_ref().clone();
    plan.fences = mxd_core::geofence::backup::expanded(&mission().fences, 100.0);
    assert_eq!(r.ex.plan().as_ref(), &plan, "the autopilot's copy goes up");

    // Off, nothing is set and FENCE_ENABLE is only read.
    let mut cfg = config(Variant::Multirotor);
    cfg.bit.backup_fence = false;
    let mut r = Rig::new(cfg);
    r.at(0, link_up());
    r.tel(100, |_| {});
    assert!(r.log.iter().any(|c| matches!(c,
        Output::Command(Command::RequestBitEnvironment { set_params, autopilot_params, fences, .. })
        if set_params.is_empty() && fences.is_none()
            && autopilot_params == &vec!["FENCE_ENABLE".to_string()])));
    let mut plan = r.ex.plan().as_ref().clone();
    plan.fences = mission().fences;
    assert_eq!(r.ex.plan().as_ref(), &plan, "mxd's own fences go up");
}

#[test]
fn bit_fail_stays_in_health_ok_and_re_requests_with_bounded_retry() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.at(0, link_up());
    r.tel(100, |_| {});
    let bad = || {
        let mut env = good_bit_env();
        env.map_objects = MapObjectsPull::Unavailable {
            reason: "server down, no cache".into(),
        };
        env
    };
    let cmds = r.bit(100, bad());
    assert!(cmds.iter().any(|c| matches!(c, Output::Notice(Notice::Alert(a)) if a.kind == AlertKind::BitFailed && a.message.contains("FAIL"))));
    assert_eq!(r.state(), FlightState::HealthOk);
    let again = r.ticks(1_000);
    assert_eq!(bit_requests(&again), 1);
    assert_eq!(actions(&again), vec![]);
    r.bit(100, bad());
    assert_eq!(bit_requests(&r.ticks(2_000)), 1);
    let cmds = r.bit(100, bad());
    assert!(has_alert(&cmds, AlertKind::TransitionFailed));
    assert!(no_operations(&r.ticks(20_000)));
    assert_eq!(r.state(), FlightState::HealthOk);
    assert!(!r.ex.bit_passed());
}

#[test]
fn bit_degraded_waits_for_an_audited_acknowledgement() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.at(0, link_up());
    r.tel(100, |_| {});
    let mut env = good_bit_env();
    env.map_objects = MapObjectsPull::Cached {
        age: Duration::from_secs(3600),
    };
    let cmds = r.bit(100, env);
    assert!(has_alert(&cmds, AlertKind::BitDegraded));
    assert_eq!(r.state(), FlightState::HealthOk);
    assert_eq!(r.ex.health(), HealthColor::Yellow);
    assert!(
        no_operations(&r.ticks(5_000)),
        "no arming while DEGRADED is unacknowledged"
    );
    let cmds = r.at(100, operator(OperatorAction::AcknowledgeDegraded));
    assert!(cmds.iter().any(
        |c| matches!(c, Output::Notice(Notice::Audit(a)) if a.accepted && a.operator_id == "op-1")
    ));
    assert_eq!(r.state(), FlightState::BitOk);
    assert_eq!(actions(&cmds), vec![Intent::SetMode(FlightMode::Guided)]);
    // A second acknowledgement has nothing to acknowledge.
    let cmds = r.at(100, operator(OperatorAction::AcknowledgeDegraded));
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Audit(a)) if !a.accepted))
    );
}

#[test]
fn adopting_an_airborne_auto_flight_never_arms_or_takes_off() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.at(0, link_up());
    r.at(0, Event::OperatorHeartbeat);
    let cmds = r.tel(100, |t| {
        t.armed = true;
        t.landed = LandedState::InAir;
        t.mode = Some(FlightMode::Auto);
        t.position = Some(position(offset(300.0, 0.0), 40.0));
        t.mission_current = Some(4);
    });
    assert_eq!(r.state(), FlightState::FlyMission);
    assert!(has_alert(&cmds, AlertKind::Adopted));
    assert!(r.ex.metrics().adopted);
    assert_eq!(
        r.ex.next_waypoint_index(),
        2,
        "plan item 4 flies to waypoint 3 (index 2)"
    );
    r.ticks(3_000);
    assert!(
        !actions(&r.log)
            .iter()
            .any(|i| matches!(i, Intent::Arm | Intent::Takeoff { .. }))
    );
    assert!(uploads(&r.log).is_empty());
}

#[test]
fn adopting_in_guided_uploads_then_switches_to_auto() {
    let mut r = Rig::new(config(Variant::FixedWing));
    r.at(0, link_up());
    let cmds = r.tel(100, |t| {
        t.armed = true;
        t.landed = LandedState::Unknown;
        t.mode = Some(FlightMode::Guided);
        t.position = Some(position(HOME, 50.0));
    });
    assert_eq!(r.state(), FlightState::MissionUploaded);
    assert_eq!(actions(&cmds), vec![]);
    assert_eq!(uploads(&cmds).len(), 1);
    assert_eq!(
        actions(&r.verify(500)),
        vec![Intent::SetMode(FlightMode::Auto)]
    );
    r.tel(100, |t| t.mode = Some(FlightMode::Auto));
    assert_eq!(r.state(), FlightState::FlyMission);
    assert!(
        !actions(&r.log)
            .iter()
            .any(|i| matches!(i, Intent::Arm | Intent::Takeoff { .. }))
    );
}

#[test]
fn adopting_in_rtl_supervises_the_landing() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.at(0, link_up());
    r.tel(100, |t| {
        t.armed = true;
        t.landed = LandedState::InAir;
        t.mode = Some(FlightMode::Rtl);
        t.position = Some(position(HOME, 20.0));
    });
    assert_eq!(r.state(), FlightState::Land);
    r.tel(5_000, |t| {
        t.armed = false;
        t.landed = LandedState::OnGround;
    });
    assert_eq!(r.state(), FlightState::PostFlightSync);
    assert!(
        !actions(&r.log)
            .iter()
            .any(|i| matches!(i, Intent::Arm | Intent::Takeoff { .. }))
    );
}

#[test]
fn armed_on_the_ground_runs_the_bit_and_is_not_re_armed() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.at(0, link_up());
    let cmds = r.tel(100, |t| t.armed = true);
    assert!(has_alert(&cmds, AlertKind::Adopted));
    assert_eq!(r.state(), FlightState::HealthOk, "the BIT still runs");
    assert_eq!(actions(&cmds), vec![]);
    assert_eq!(bit_requests(&cmds), 1);
    let cmds = r.bit(50, good_bit_env());
    assert_eq!(actions(&cmds), vec![Intent::SetMode(FlightMode::Guided)]);
    let cmds = r.tel(100, |t| t.mode = Some(FlightMode::Guided));
    assert_eq!(
        actions(&cmds),
        vec![Intent::Takeoff { alt_m: 30.0 }],
        "already armed: no Arm"
    );
    assert_eq!(r.state(), FlightState::Armed);
    assert!(!actions(&r.log).contains(&Intent::Arm));
}

#[test]
fn autopilot_link_loss_pauses_without_commands_and_resumes_in_the_same_state() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_fly_mission();
    let cmds = r.at(100, Event::AutopilotLinkLost);
    assert!(has_alert(&cmds, AlertKind::AutopilotLink));
    assert_eq!(r.ex.health(), HealthColor::Red);
    assert!(r.ex.metrics().autopilot_link_lost);
    // Nothing is commanded while the autopilot's failsafe is in charge, even
    // a breach or the operator-link timeout.
    let mut quiet = r.ticks(40_000);
    quiet.extend(r.fly_to(100, 0.0, 2_000.0));
    assert!(no_operations(&quiet));
    assert_eq!(r.state(), FlightState::FlyMission);
    r.at(100, Event::OperatorHeartbeat);
    let cmds = r.at(100, link_up());
    assert_eq!(r.state(), FlightState::FlyMission, "resumed, not reset");
    assert!(cmds.iter().any(|c| matches!(
        c,
        Output::Notice(Notice::HealthChanged {
            color: HealthColor::Green,
            ..
        })
    )));
}

/// A take-off the autopilot accepted stays accepted across a lost link:
/// back, the executor waits for the climb, and never sends a second
/// NAV_TAKEOFF to a vehicle climbing out (chaos seed 4 on the virtual clock
/// did, 12 s into the climb, when two heartbeats were lost).
#[test]
fn a_link_lost_in_the_climb_does_not_send_a_second_takeoff() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.reach_bit_ok();
    r.tel(100, |t| t.mode = Some(FlightMode::Guided));
    r.tel(100, |t| t.armed = true);
    r.accept(50, |i| matches!(i, Intent::Takeoff { .. }));
    assert_eq!(r.state(), FlightState::TakeOff);
    r.tel(100, |t| {
        t.landed = LandedState::Takeoff;
        t.position = Some(position(HOME, 5.0));
    });
    r.at(100, Event::AutopilotLinkLost);
    r.at(3_000, link_up());
    let mut climb = Vec::new();
    for alt_m in [8.0, 11.0, 14.0, 17.0, 20.0, 23.0, 26.0] {
        climb.extend(r.tel(100, |t| {
            t.landed = LandedState::InAir;
            t.position = Some(position(HOME, alt_m));
        }));
        climb.extend(r.ticks(1_900));
    }
    assert!(
        !actions(&climb)
            .iter()
            .any(|i| matches!(i, Intent::Takeoff { .. })),
        "a second take-off in the climb: {climb:#?}"
    );
    let cmds = r.tel(100, |t| t.position = Some(position(HOME, 29.5)));
    assert_eq!(uploads(&cmds).len(), 1, "at altitude the mission goes up");
}

/// A spoofed datagram or an unsigned frame the link refused reaches the
/// operator as a warning and changes nothing in flight.
#[test]
fn a_refusal_on_the_autopilot_link_is_an_alert_and_changes_nothing() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_fly_mission();
    let health = r.ex.health();
    let cmds = r.at(
        100,
        Event::AutopilotLinkRefused {
            what: "a datagram from 127.0.0.1:40000".into(),
        },
    );
    let alerts: Vec<_> = cmds
        .iter()
        .filter_map(|c| match c {
            Output::Notice(Notice::Alert(a)) => Some(a),
            _ => None,
        })
        .collect();
    assert_eq!(alerts.len(), 1, "{cmds:?}");
    assert_eq!(alerts[0].kind, AlertKind::AutopilotLink);
    assert_eq!(
        alerts[0].severity,
        mxd_core::executor::AlertSeverity::Warning
    );
    assert!(
        alerts[0].message.contains("127.0.0.1:40000"),
        "{}",
        alerts[0].message
    );
    assert!(no_operations(&cmds));
    assert_eq!(r.state(), FlightState::FlyMission);
    assert_eq!(r.ex.health(), health);
}

#[test]
fn post_flight_sync_failure_still_reaches_done() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_fly_mission();
    r.at(100, operator(OperatorAction::ReturnToLaunch));
    r.tel(5_000, |t| {
        t.armed = false;
        t.landed = LandedState::OnGround;
    });
    assert_eq!(r.state(), FlightState::PostFlightSync);
    let cmds = r.sync(
        1_000,
        SyncOutcome::Persisted {
            reason: "HTTP 503".into(),
        },
    );
    assert_eq!(r.state(), FlightState::Done);
    assert!(has_alert(&cmds, AlertKind::PostFlightSync));
}

#[test]
fn post_flight_sync_without_an_answer_times_out_into_done() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.at(0, link_up());
    r.at(100, operator(OperatorAction::Abort));
    assert_eq!(r.state(), FlightState::PostFlightSync);
    r.ticks(59_800);
    assert_eq!(r.state(), FlightState::PostFlightSync);
    r.ticks(300);
    assert_eq!(r.state(), FlightState::Done);
    // DONE is terminal.
    assert_eq!(r.at(100, Event::Tick), vec![]);
}

#[test]
fn px4_multirotor_takes_off_from_hold_because_px4_has_no_guided() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.at(
        0,
        Event::AutopilotLinkUp {
            autopilot: AutopilotKind::Px4,
        },
    );
    r.at(10, Event::OperatorHeartbeat);
    r.tel(100, |t| t.mode = Some(FlightMode::Manual));
    let mut cmds = actions(&r.bit(50, good_bit_env()));
    cmds.extend(actions(&r.ticks(200)));
    assert_eq!(r.state(), FlightState::BitOk);
    assert_eq!(
        cmds,
        vec![Intent::SetMode(FlightMode::Loiter)],
        "PX4 launch mode is HOLD"
    );
    r.accept(50, |i| *i == Intent::SetMode(FlightMode::Loiter));
    let cmds = r.tel(100, |t| t.mode = Some(FlightMode::Loiter));
    assert_eq!(actions(&cmds), vec![Intent::Arm]);
    assert!(!actions(&r.log).contains(&Intent::SetMode(FlightMode::Guided)));
}

/// The first snapshot after link up often carries only the HEARTBEAT (armed,
/// mode): ArduPilot sends no position until asked. Reading that as "armed on
/// the ground" ran the ground lifecycle with the failsafes off.
#[test]
fn adoption_waits_for_a_position_or_landed_state_before_deciding() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.telemetry = Telemetry::default();
    r.at(0, link_up());
    r.at(0, Event::OperatorHeartbeat);
    r.tel(50, |t| {
        t.armed = true;
        t.mode = Some(FlightMode::Auto);
    });
    assert_eq!(
        r.state(),
        FlightState::Connected,
        "nothing decided on a heartbeat alone"
    );
    let cmds = r.tel(100, |t| {
        *t = ground_telemetry();
        t.armed = true;
        t.mode = Some(FlightMode::Auto);
        t.landed = LandedState::InAir;
        t.position = Some(position(offset(300.0, 0.0), 40.0));
    });
    assert_eq!(r.state(), FlightState::FlyMission);
    assert!(has_alert(&cmds, AlertKind::Adopted));
    assert!(r.ex.failsafes_active());
    r.ticks(2_000);
    assert!(
        !actions(&r.log)
            .iter()
            .any(|i| matches!(i, Intent::Arm | Intent::Takeoff { .. }))
    );
}

#[test]
fn adoption_decides_with_what_it_has_after_the_wait() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.at(0, link_up());
    r.tel(100, |t| {
        t.armed = true;
        t.landed = LandedState::Unknown;
        t.position = None;
    });
    assert_eq!(r.state(), FlightState::Connected);
    r.tel(5_000, |_| {});
    assert!(r.ex.adopted(), "decided after the bounded wait");
    assert!(
        !actions(&r.log)
            .iter()
            .any(|i| matches!(i, Intent::Arm | Intent::Takeoff { .. }))
    );
}

/// Found by the 20 % loss flight: the ACCEPTED answer to NAV_TAKEOFF was
/// lost, the resend reached a copter already climbing, and ArduCopter
/// refused it. The climb counts, not the late refusal.
#[test]
fn takeoff_refused_while_visibly_climbing_counts_as_taken_off() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.reach_bit_ok();
    r.tel(100, |t| t.mode = Some(FlightMode::Guided));
    r.tel(100, |t| t.armed = true);
    assert_eq!(r.state(), FlightState::Armed);
    r.tel(100, |t| {
        t.landed = LandedState::Takeoff;
        t.position = Some(position(HOME, 6.0));
    });
    r.answer(
        50,
        |i| matches!(i, Intent::Takeoff { .. }),
        CommandOutcome::Denied {
            reason: Some("Failed".into()),
        },
    );
    let before = r.log.len();
    r.ticks(3_000);
    assert!(
        !actions(&r.log[before..])
            .iter()
            .any(|i| matches!(i, Intent::Takeoff { .. })),
        "no second take-off while climbing"
    );
    assert!(r.ex.halted().is_none());
    let cmds = r.tel(100, |t| {
        t.landed = LandedState::InAir;
        t.position = Some(position(HOME, 29.5));
    });
    assert_eq!(uploads(&cmds).len(), 1, "{cmds:?}");
}

/// A multirotor uploads after take-off (the seed's order). If the upload
/// gives up, the vehicle must not be left hovering in GUIDED: it comes home.
#[test]
fn upload_giving_up_in_the_air_returns_to_launch_and_lands() {
    let mut r = Rig::new(auto_launch(Variant::Multirotor));
    r.reach_bit_ok();
    r.tel(100, |t| t.mode = Some(FlightMode::Guided));
    r.tel(100, |t| t.armed = true);
    r.accept(50, |i| matches!(i, Intent::Takeoff { .. }));
    r.tel(100, |t| {
        t.landed = LandedState::InAir;
        t.position = Some(position(HOME, 29.5));
    });
    let rejected = || UploadOutcome::Rejected {
        reason: MissionRejection::Error,
    };
    let mut cmds = Vec::new();
    for _ in 0..3 {
        cmds = r.upload_outcome(100, rejected());
        r.ticks(5_000);
    }
    assert!(has_alert(&cmds, AlertKind::TransitionFailed), "{cmds:?}");
    assert!(actions(&cmds).contains(&Intent::ReturnToLaunch), "{cmds:?}");
    assert_eq!(r.state(), FlightState::Land);
    assert_eq!(r.ex.health(), HealthColor::Red);
    assert_eq!(uploads(&r.log).len(), 3);
    r.tel(20_000, |t| {
        t.mode = Some(FlightMode::Rtl);
        t.landed = LandedState::OnGround;
        t.armed = false;
        t.position = Some(position(HOME, 0.0));
    });
    assert_eq!(
        r.state(),
        FlightState::PostFlightSync,
        "followed down after the give-up"
    );
}

#[test]
fn a_planes_added_landing_gets_the_approach_its_parameters_call_for() {
    use mxd_core::mission::PlanItem;
    let mut r = Rig::new(auto_launch(Variant::FixedWing));
    r.at(0, link_up());
    let wanted = r.ex.bit_params_wanted();
    for p in mxd_core::mission::landing::PARAMS {
        assert!(wanted.contains(&p), "{p} asked for: {wanted:?}");
    }
    r.tel(100, |_| {});
    let approach_of = |plan: &mxd_core::mission::MissionPlan| {
        let start = plan
            .items
            .iter()
            .position(|i| matches!(i, PlanItem::LandStart))
            .unwrap();
        match (&plan.items[start + 1], &plan.items[start + 2]) {
            (PlanItem::Waypoint { location: a, .. }, PlanItem::Land { location: t }) => {
                (a.lat_lon().distance_m(&t.lat_lon()), a.alt_m)
            }
            other => panic!("{other:?}"),
        }
    };
    let mut env = good_bit_env();
    // A plane that may sink 6 m/s at 15.5 m/s: half of it on the approach
    // would be 11°, held at 10°: 170 m from 30 m up.
    env.autopilot_params
        .insert("TECS_SINK_MAX".into(), Some(6.0));
    let cmds = r.bit(50, env);
    let report = bit_report(&cmds);
    assert!(report.contains("approach 170 m at 10.0°"), "{report}");
    let cmds = r.ticks(500);
    let plan = cmds
        .iter()
        .chain(r.log.iter())
        .find_map(|c| match c {
            Output::Command(Command::UploadMission { plan, .. }) => Some(Arc::clone(plan)),
            _ => None,
        })
        .expect("the mission is uploaded");
    let (length, alt) = approach_of(&plan);
    assert!((length - 170.1).abs() < 1.0, "{length}");
    assert_eq!(alt, 30.0);
}

/// The BIT report among `cmds`.
fn bit_report(cmds: &[Output]) -> String {
    cmds.iter()
        .find_map(|c| match c {
            Output::Notice(Notice::BitReported(b)) => Some(b.to_string()),
            _ => None,
        })
        .expect("a BIT report")
}

/// A plane flying `m` with `cfg` up to its BIT with `env`, and the report.
fn plane_bit(
    cfg: mxd_core::executor::ExecutorConfig,
    m: mxd_core::mission::Mission,
    env: mxd_core::bit::BitEnvironment,
) -> (Rig, String) {
    let mut r = Rig::with_mission(cfg, m);
    r.at(0, link_up());
    r.tel(100, |_| {});
    let cmds = r.bit(50, env);
    (r, bit_report(&cmds))
}

/// The plan a plane's flight uploads after a BIT with `env`, and the report.
fn planes_upload(
    cfg: mxd_core::executor::ExecutorConfig,
    m: mxd_core::mission::Mission,
    env: mxd_core::bit::BitEnvironment,
) -> (Arc<mxd_core::mission::MissionPlan>, String, Rig) {
    let (mut r, report) = plane_bit(cfg, m, env);
    r.ticks(500);
    let plan = r
        .log
        .iter()
        .find_map(|c| match c {
            Output::Command(Command::UploadMission { plan, .. }) => Some(Arc::clone(plan)),
            _ => None,
        })
        .unwrap_or_else(|| panic!("nothing uploaded\n{report}"));
    (plan, report, r)
}

/// The added landing's waypoints after DO_LAND_START, as offsets from
/// the landing point (metres north, east), and the landing point.
fn added_landing_legs(plan: &mxd_core::mission::MissionPlan) -> Vec<(f64, f64)> {
    use mxd_core::mission::PlanItem;
    let start = plan
        .items
        .iter()
        .position(|i| matches!(i, PlanItem::LandStart))
        .expect("a landing sequence");
    let Some(PlanItem::Land { location: t }) = plan.items.last() else {
        panic!("the plan ends in {:?}", plan.items.last());
    };
    plan.items[start + 1..plan.items.len() - 1]
        .iter()
        .map(|i| match i {
            PlanItem::Waypoint { location: a, .. } => {
                let (d, b) = (
                    t.lat_lon().distance_m(&a.lat_lon()),
                    t.lat_lon().bearing_deg(&a.lat_lon()).to_radians(),
                );
                (d * b.cos(), d * b.sin())
            }
            other => panic!("{other:?} in the added landing"),
        })
        .collect()
}

fn windy(from_deg: f64, speed_m_s: f64) -> mxd_core::executor::ExecutorConfig {
    let mut cfg = auto_launch(Variant::FixedWing);
    cfg.landing.wind = Some(mxd_core::mission::landing::Wind {
        from_deg,
        speed_m_s,
    });
    cfg
}

fn sized_plane_env() -> mxd_core::bit::BitEnvironment {
    let mut env = good_bit_env();
    env.autopilot_params
        .insert("TECS_SINK_MAX".into(), Some(6.0));
    env.autopilot_params
        .insert("WP_LOITER_RAD".into(), Some(80.0));
    env.autopilot_params.insert("WP_RADIUS".into(), Some(50.0));
    env
}

#[test]
fn a_planes_added_landing_is_turned_into_the_forecast_wind() {
    // The route ends 600 m north and comes home heading south; the wind
    // blows from the north, a tailwind on that leg.
    let (plan, report, _) = planes_upload(windy(0.0, 6.0), mission(), sized_plane_env());
    let legs = added_landing_legs(&plan);
    assert_eq!(
        legs.len(),
        3,
        "base, entry and approach waypoints: {legs:?}"
    );
    // Final heading north, back the way the route came: a pattern. Entry
    // 170 + 2 x 80 + 50 m (WP_RADIUS) south, approach 170 m south, the
    // base 2 x 80 m to one side of the entry.
    let [
        (base_n, base_e),
        (entry_n, entry_e),
        (approach_n, approach_e),
    ] = [legs[0], legs[1], legs[2]];
    assert!(
        (base_n + 380.0).abs() < 1.5 && (base_e.abs() - 160.0).abs() < 1.0,
        "{legs:?}"
    );
    assert!(
        (entry_n + 380.0).abs() < 1.5 && entry_e.abs() < 1.0,
        "{legs:?}"
    );
    assert!(
        (approach_n + 170.1).abs() < 1.5 && approach_e.abs() < 1.0,
        "{legs:?}"
    );
    assert!(
        report.contains("landing heading 000° into the 6.0 m/s wind, flown as a pattern"),
        "{report}"
    );
    // Without the forecast the same plane lands on the last leg, downwind.
    let (plan, report, _) = planes_upload(
        auto_launch(Variant::FixedWing),
        mission(),
        sized_plane_env(),
    );
    let legs = added_landing_legs(&plan);
    assert_eq!(legs.len(), 1, "{legs:?}");
    assert!((legs[0].0 - 170.1).abs() < 1.5, "{legs:?}");
    assert!(
        report.contains("on the route's last leg (no wind known)"),
        "{report}"
    );
}

#[test]
fn a_tailwind_landing_the_fences_leave_no_way_round_needs_the_operator() {
    use mxd_core::mission::{Fence, FenceKind, FenceShape};
    // The inclusion fence ends 100 m south of home: no room for an
    // into-wind final from the south.
    let mut m = mission();
    m.fences[0] = Fence {
        kind: FenceKind::Inclusion,
        shape: FenceShape::Polygon {
            vertices: vec![
                offset(-100.0, -1000.0),
                offset(-100.0, 1000.0),
                offset(1000.0, 1000.0),
                offset(1000.0, -1000.0),
            ],
        },
    };
    let (r, report) = plane_bit(windy(0.0, 6.0), m.clone(), sized_plane_env());
    assert!(report.contains("DEGRADED"), "{report}");
    assert!(report.contains("a 6.0 m/s tailwind"), "{report}");
    assert!(
        report.contains("an approach into the wind from 000° does not fit"),
        "{report}"
    );
    assert!(report.contains("landing.max_tailwind_m_s 3"), "{report}");
    assert!(
        !r.log
            .iter()
            .any(|c| matches!(c, Output::Command(Command::UploadMission { .. }))),
        "uploaded before the operator acknowledged"
    );
    // A light wind from the same side is within the limit: flown as planned.
    let (plan, report, _) = planes_upload(windy(0.0, 2.5), m, sized_plane_env());
    assert_eq!(added_landing_legs(&plan).len(), 1);
    assert!(report.contains("a 2.5 m/s tailwind"), "{report}");
}

/// A plane in FLY_MISSION for `flown_s` seconds (the operator link kept
/// up), then on the route's last item with the autopilot measuring `wind`.
/// Returns what that step sent and the plane's uploaded plan.
fn plane_on_its_last_route_item(
    wind: mxd_core::mission::landing::Wind,
    flown_s: u64,
) -> (Rig, Vec<Output>, Arc<mxd_core::mission::MissionPlan>, u16) {
    use mxd_core::mission::PlanItem;
    let mut r = Rig::new(config(Variant::FixedWing));
    r.reach_fly_mission();
    let plan = uploads(&r.log).last().cloned().expect("the mission upload");
    let land_start = plan.items.iter().position(PlanItem::is_land_start).unwrap();
    let last = plan.items[..land_start]
        .iter()
        .rposition(PlanItem::flies_to_location)
        .unwrap();
    r.tel(100, |t| t.wind = Some(wind));
    for _ in 0..flown_s {
        r.at(1_000, Event::OperatorHeartbeat);
    }
    let last = u16::try_from(last).unwrap();
    let cmds = r.tel(100, |t| t.mission_current = Some(last));
    (r, cmds, plan, last)
}

#[test]
fn in_flight_a_planes_landing_is_turned_into_the_wind_the_autopilot_measures() {
    use mxd_core::mission::landing::Wind;
    // No forecast: the plane was sent off to land on the last leg, heading
    // south; the autopilot measures 6 m/s from the north.
    let north = Wind {
        from_deg: 0.0,
        speed_m_s: 6.0,
    };
    let (mut r, cmds, before, last) = plane_on_its_last_route_item(north, 61);
    assert_eq!(
        added_landing_legs(&before).len(),
        1,
        "uploaded on the last leg"
    );
    let replan = cmds
        .iter()
        .find_map(|c| match c {
            Output::Command(Command::UploadMission {
                plan,
                current_first,
                ..
            }) => Some((Arc::clone(plan), *current_first)),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no re-plan: {cmds:?}"));
    let (after, current_first) = replan;
    assert_eq!(
        current_first,
        Some(last),
        "the vehicle keeps flying its item"
    );
    let land_start = before
        .items
        .iter()
        .position(mxd_core::mission::PlanItem::is_land_start)
        .unwrap();
    assert_eq!(
        after.items[..land_start],
        before.items[..land_start],
        "the route is uploaded as it was"
    );
    let legs = added_landing_legs(&after);
    // The final points back the way the route came: a pattern (base,
    // entry, approach), the approach south of the landing point.
    assert_eq!(legs.len(), 3, "base, entry and approach: {legs:?}");
    assert!(
        legs[2].0 < -100.0 && legs[2].1.abs() < 1.0,
        "approach south of the landing point: {legs:?}"
    );
    assert!(
        cmds.iter()
            .any(|c| matches!(c, Output::Notice(Notice::Alert(a))
            if a.kind == AlertKind::LandingReplanned
                && a.message.contains("measures 6.0 m/s of wind from 000°"))),
        "{cmds:?}"
    );
    // Once per flight: a later estimate changes nothing.
    r.verify(100);
    r.tel(100, |t| {
        t.wind = Some(Wind {
            from_deg: 90.0,
            speed_m_s: 8.0,
        })
    });
    let again = r.tel(100, |t| t.mission_current = Some(last - 1));
    let again_too = r.tel(100, |t| t.mission_current = Some(last));
    assert!(
        uploads(&again).is_empty() && uploads(&again_too).is_empty(),
        "{again:?} {again_too:?}"
    );
}

#[test]
fn a_measured_wind_that_agrees_with_the_landing_or_comes_too_early_changes_nothing() {
    use mxd_core::mission::landing::Wind;
    // A headwind on the last leg home (from the south): the landing stands.
    let south = Wind {
        from_deg: 180.0,
        speed_m_s: 6.0,
    };
    let (_, cmds, _, _) = plane_on_its_last_route_item(south, 61);
    assert!(uploads(&cmds).is_empty(), "{cmds:?}");
    assert!(!has_alert(&cmds, AlertKind::LandingReplanned), "{cmds:?}");
    // A tailwind measured before the estimate has had a minute of flight.
    let north = Wind {
        from_deg: 0.0,
        speed_m_s: 6.0,
    };
    let (_, cmds, _, _) = plane_on_its_last_route_item(north, 30);
    assert!(uploads(&cmds).is_empty(), "{cmds:?}");
}

/// A planned mission that ends with NAV_RETURN_TO_LAUNCH: ArduCopter flies
/// it home and lands in AUTO, so the RTL item becoming current is LAND and
/// the flight ends at DONE once the copter is down and disarmed.
#[test]
fn a_planned_copter_mission_ending_in_rtl_lands_by_it_to_done() {
    use mxd_core::mission::item::{MissionItem, cmd, frame};
    let mut m = planned_mission();
    m.items
        .push(MissionItem::new(cmd::NAV_RETURN_TO_LAUNCH, frame::MISSION));
    let mut r = Rig::with_mission(config(Variant::Multirotor), m);
    r.reach_fly_mission();
    let rtl = u16::try_from(r.ex.plan().items.len() - 1).unwrap();
    for i in 1..rtl {
        r.at(100, Event::OperatorHeartbeat);
        r.tel(900, |t| t.mission_current = Some(i));
    }
    assert_eq!(r.state(), FlightState::FlyMission);
    let cmds = r.tel(900, |t| t.mission_current = Some(rtl));
    assert_eq!(r.state(), FlightState::Land);
    assert_eq!(
        actions(&cmds),
        vec![],
        "the vehicle's own RTL, nothing sent"
    );
    r.tel(2_000, |t| t.landed = LandedState::OnGround);
    r.tel(2_000, |t| t.armed = false);
    assert_eq!(r.state(), FlightState::PostFlightSync);
    r.sync(500, SyncOutcome::Delivered);
    assert_eq!(r.state(), FlightState::Done);
}

#[test]
fn an_autopilot_failsafe_landing_in_fly_mission_is_followed_down_to_done() {
    // Seen in chaos seed 2: GPS lost on the last leg, ArduCopter's EKF
    // failsafe switched to LAND and disarmed on the ground while mxd kept
    // waiting in FLY_MISSION for the rest of the route.
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_fly_mission();
    r.tel(900, |t| t.mission_current = Some(2));
    let cmds = r.tel(100, |t| t.mode = Some(FlightMode::Land));
    assert_eq!(r.state(), FlightState::Land);
    assert_eq!(
        actions(&cmds),
        vec![],
        "nothing is sent against the autopilot's own landing"
    );
    assert!(has_alert(&cmds, mxd_core::executor::AlertKind::Failsafe));
    r.tel(2_000, |t| t.landed = LandedState::OnGround);
    r.tel(2_000, |t| t.armed = false);
    assert_eq!(r.state(), FlightState::PostFlightSync);
    r.sync(500, SyncOutcome::Delivered);
    assert_eq!(r.state(), FlightState::Done);
}

#[test]
fn a_vehicle_landed_and_disarmed_by_its_autopilot_during_take_off_ends_the_flight() {
    // Chaos seed 4: GPS lost while climbing; the EKF failsafe landed and
    // disarmed the copter before the mission upload ended, and mxd then
    // switched the disarmed vehicle to AUTO and waited in FLY_MISSION.
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_bit_ok();
    r.at(0, operator(OperatorAction::Launch));
    r.accept(100, |i| matches!(i, Intent::SetMode(FlightMode::Guided)));
    r.tel(100, |t| t.mode = Some(FlightMode::Guided));
    r.accept(100, |i| *i == Intent::Arm);
    r.tel(100, |t| t.armed = true);
    assert_eq!(r.state(), FlightState::Armed);
    r.accept(100, |i| matches!(i, Intent::Takeoff { .. }));
    assert_eq!(r.state(), FlightState::TakeOff);
    r.tel(1_000, |t| {
        t.landed = LandedState::InAir;
        t.position = Some(position(offset(0.0, 0.0), 8.0));
    });
    r.tel(1_000, |t| {
        t.landed = LandedState::OnGround;
        t.armed = false;
        t.position = Some(position(offset(0.0, 0.0), 0.0));
    });
    assert_eq!(r.state(), FlightState::PostFlightSync);
    let cmds = r.ticks(2_000);
    assert!(
        !actions(&cmds)
            .iter()
            .any(|i| matches!(i, Intent::SetMode(_))),
        "nothing is sent to the landed vehicle: {:?}",
        actions(&cmds)
    );
}

#[test]
fn a_vehicle_disarmed_on_the_ground_after_a_refused_take_off_is_not_sent_another() {
    // Chaos seed 35 (PX4 profile): the take-off was refused, PX4 disarmed
    // the idle vehicle, and the retried take-off switched the disarmed
    // vehicle into AUTO.TAKEOFF, where it waited until the runner gave up.
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_bit_ok();
    r.at(0, operator(OperatorAction::Launch));
    r.accept(100, |i| matches!(i, Intent::SetMode(FlightMode::Guided)));
    r.tel(100, |t| t.mode = Some(FlightMode::Guided));
    r.accept(100, |i| *i == Intent::Arm);
    r.tel(100, |t| t.armed = true);
    r.answer(
        100,
        |i| matches!(i, Intent::Takeoff { .. }),
        CommandOutcome::Denied {
            reason: Some("Failed".into()),
        },
    );
    r.tel(400, |t| t.armed = false);
    let cmds = r.ticks(30_000);
    assert!(
        !actions(&cmds)
            .iter()
            .any(|i| matches!(i, Intent::Takeoff { .. })),
        "{:?}",
        actions(&cmds)
    );
    assert!(has_alert(
        &cmds,
        mxd_core::executor::AlertKind::TransitionFailed
    ));
}
