//! A restarted executor adopting a flight whose mission was patched: it
//! reads MISSION_CURRENT against the mission the vehicle holds (the
//! shell's record of it, or the vehicle's own list when the record cannot
//! be exact), so progress and the landing check are right. Virtual time.

mod executor_common;

use executor_common::*;
use mxd_core::executor::on_board::{OnBoard, Resume};
use mxd_core::executor::{
    AlertKind, Command, Event, Executor, FlightState, Identified, Notice, Output, Variant,
};
use mxd_core::mission::PlanItem;
use mxd_core::mission::build::{build_plan, landing_index, plan_index_of_waypoint};
use mxd_core::telemetry::{AutopilotKind, FlightMode, LandedState};
use mxd_core::time::MonoTime;

/// A route flown to past waypoint 2 and patched with a middle waypoint:
/// what the vehicle then holds, as the shell records it.
fn patched_route() -> OnBoard {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_fly_mission();
    r.at(0, Event::OperatorHeartbeat);
    r.fly_to(100, 450.0, 0.0);
    let waypoint_3 = plan_index_of_waypoint(r.ex.plan(), 3).unwrap();
    r.tel(100, |t| t.mission_current = Some(waypoint_3));
    let before = r.ex.on_board_version();
    r.at(
        100,
        Event::MiddleWaypointHint {
            hint_id: 1,
            target: loc(500.0, 150.0, 35.0),
        },
    );
    let uploading = r.ex.uploading().expect("a patch upload is in flight");
    assert_eq!(r.ex.on_board_version(), before, "nothing new on board yet");
    r.verify(300);
    assert!(r.ex.on_board_version() > before, "the shell persists now");
    let on_board = r.ex.on_board();
    assert_eq!(
        on_board, uploading,
        "recorded before the upload as after it"
    );
    assert_ne!(
        on_board.plan,
        build_plan(&mission(), Variant::Multirotor),
        "the vehicle flies a patched list"
    );
    on_board
}

/// A fresh executor for the loaded mission, told `resume`, meeting the
/// vehicle airborne in AUTO flying plan item `current`.
fn restarted(resume: Resume, current: u16) -> (Rig, Vec<Output>) {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.ex = Executor::new(config(Variant::Multirotor), mission(), MonoTime::ZERO);
    r.ex.resume_with(resume);
    r.at(
        0,
        Event::AutopilotLinkUp {
            autopilot: AutopilotKind::ArduPilot,
        },
    );
    r.at(0, Event::OperatorHeartbeat);
    let cmds = r.tel(100, |t| {
        t.armed = true;
        t.landed = LandedState::InAir;
        t.mode = Some(FlightMode::Auto);
        t.position = Some(position(offset(320.0, 100.0), 40.0));
        t.mission_current = Some(current);
    });
    (r, cmds)
}

fn identify_request(cmds: &[Output]) -> Option<(mxd_core::intent::OpId, usize)> {
    cmds.iter().find_map(|c| match c {
        Output::Command(Command::IdentifyMission { id, candidates }) => {
            Some((*id, candidates.len()))
        }
        _ => None,
    })
}

fn alert_text(cmds: &[Output], kind: AlertKind) -> Vec<String> {
    cmds.iter()
        .filter_map(|c| match c {
            Output::Notice(Notice::Alert(a)) if a.kind == kind => Some(a.message.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn a_restart_reads_the_landing_and_progress_against_the_recorded_patch() {
    let patched = patched_route();
    let landing = landing_index(&patched.plan, Variant::Multirotor).unwrap();
    let loaded = build_plan(&mission(), Variant::Multirotor);
    assert!(
        landing < landing_index(&loaded, Variant::Multirotor).unwrap(),
        "the patch flies only the rest of the route: its landing comes sooner"
    );

    // Without the record the vehicle's landing item reads as a waypoint.
    let (r, _) = restarted(Resume::Loaded, landing);
    assert_eq!(r.state(), FlightState::FlyMission, "the old, wrong reading");

    let (mut r, cmds) = restarted(Resume::Known(Box::new(patched.clone())), landing);
    assert!(
        identify_request(&cmds).is_none(),
        "an exact record needs no read"
    );
    assert_eq!(r.state(), FlightState::Land, "{:#?}", r.log);
    assert_eq!(r.ex.plan().as_ref(), &patched.plan);
    assert_eq!(r.ex.flown(), &patched.flown);
    r.ticks(1_000);
    assert!(uploads(&r.log).is_empty() && actions(&r.log).is_empty());

    // Progress: waypoint 3's item in the patched list is waypoint 2's in
    // the loaded one.
    let wp3 = plan_index_of_waypoint(&patched.plan, 3).unwrap();
    assert_eq!(plan_index_of_waypoint(&loaded, 2), Some(wp3));
    let (r, _) = restarted(Resume::Loaded, wp3);
    assert_eq!(r.ex.next_waypoint_index(), 1, "the old, wrong reading");
    let (r, cmds) = restarted(Resume::Known(Box::new(patched.clone())), wp3);
    assert_eq!(r.ex.next_waypoint_index(), 2);
    assert!(cmds.iter().any(|c| matches!(
        c,
        Output::Notice(Notice::MissionProgress {
            waypoint_id: Some(3),
            ..
        })
    )));
}

#[test]
fn an_upload_under_way_at_the_restart_is_settled_by_reading_the_vehicle() {
    let patched = patched_route();
    let landing = landing_index(&patched.plan, Variant::Multirotor).unwrap();
    let uncertain = Resume::Uncertain {
        candidates: vec![patched.clone()],
        why: "an upload was under way".into(),
    };
    let (mut r, cmds) = restarted(uncertain, landing);
    let (id, candidates) = identify_request(&cmds).expect("the vehicle's mission is read");
    assert_eq!(candidates, 2, "the loaded mission and the patch");
    r.ticks(2_000);
    assert_eq!(
        r.state(),
        FlightState::FlyMission,
        "no landing read against a plan not yet known"
    );
    let cmds = r.at(
        100,
        Event::MissionIdentified {
            id,
            matched: Ok(Identified::Candidate(1)),
        },
    );
    assert_eq!(r.state(), FlightState::Land, "{cmds:#?}");
    assert_eq!(r.ex.plan().as_ref(), &patched.plan);
    assert!(r.ex.on_board_version() > 0, "the shell records the answer");

    // The vehicle holds the loaded list after all.
    let wp2_loaded = plan_index_of_waypoint(&build_plan(&mission(), Variant::Multirotor), 1);
    let uncertain = Resume::Uncertain {
        candidates: vec![patched.clone()],
        why: "an upload was under way".into(),
    };
    let (mut r, cmds) = restarted(uncertain, wp2_loaded.unwrap());
    let (id, _) = identify_request(&cmds).unwrap();
    r.at(
        100,
        Event::MissionIdentified {
            id,
            matched: Ok(Identified::Candidate(0)),
        },
    );
    assert_eq!(r.ex.next_waypoint_index(), 0);
    assert_eq!(r.ex.mission(), &mission());
}

#[test]
fn a_vehicle_that_cannot_be_read_or_matches_nothing_is_said_and_flown_on_a_guess() {
    let patched = patched_route();
    let landing = landing_index(&patched.plan, Variant::Multirotor).unwrap();
    let uncertain = || Resume::Uncertain {
        candidates: vec![patched.clone()],
        why: "an upload was under way".into(),
    };
    // No answer: cancelled at the deadline, flown against the last list
    // known on board (here the loaded one: the record held only the upload).
    let (mut r, cmds) = restarted(uncertain(), landing);
    let (id, _) = identify_request(&cmds).unwrap();
    let cfg = r.ex.config();
    let items = patched.plan.items.len().max(r.ex.plan().items.len());
    let timeout = mxd_core::executor::upload_timeout(cfg.upload_timeout, &cfg.upload, items, None);
    let cmds = r.ticks(u64::try_from(timeout.as_millis()).unwrap() + 200);
    assert!(
        cmds.contains(&Output::Command(Command::Cancel { id })),
        "{cmds:#?}"
    );
    assert!(!alert_text(&cmds, AlertKind::Adopted).is_empty());
    assert_eq!(r.ex.mission(), &mission());
    // A late answer changes nothing.
    let before = r.ex.metrics().late_outcomes;
    r.at(
        100,
        Event::MissionIdentified {
            id,
            matched: Ok(Identified::Candidate(0)),
        },
    );
    assert_eq!(r.ex.metrics().late_outcomes, before + 1);
    assert_eq!(r.ex.mission(), &mission());

    // An unreadable record and a patched vehicle: none of the candidates;
    // read against the list it holds, as read back (no waypoint ids).
    let unreadable = Resume::Uncertain {
        candidates: vec![],
        why: "the flight record is unreadable".into(),
    };
    let (mut r, cmds) = restarted(unreadable, landing);
    assert_eq!(
        identify_request(&cmds).map(|(_, n)| n),
        Some(1),
        "the loaded one"
    );
    let (id, _) = identify_request(&cmds).unwrap();
    let mut read_back = patched.plan.clone();
    for item in &mut read_back.items {
        if let PlanItem::Waypoint { waypoint_id, .. } = item {
            *waypoint_id = None;
        }
    }
    let cmds = r.at(
        100,
        Event::MissionIdentified {
            id,
            matched: Ok(Identified::Other(Box::new(read_back))),
        },
    );
    assert!(!alert_text(&cmds, AlertKind::Adopted).is_empty());
    assert_eq!(
        r.state(),
        FlightState::Land,
        "the landing read on the vehicle's list"
    );
    let ids: Vec<_> =
        r.ex.plan()
            .items
            .iter()
            .map(PlanItem::waypoint_id)
            .collect();
    let want: Vec<_> = patched
        .plan
        .items
        .iter()
        .map(|i| i.waypoint_id().filter(|id| *id != 4))
        .collect();
    assert_eq!(ids, want, "the loaded waypoints named, the middle one not");
}

#[test]
fn a_record_is_ignored_when_the_flight_is_not_adopted_in_auto() {
    let patched = patched_route();
    let mut r = Rig::new(config(Variant::Multirotor));
    r.ex.resume_with(Resume::Known(Box::new(patched)));
    r.reach_bit_ok();
    let mut fresh = build_plan(&mission(), Variant::Multirotor);
    fresh.fences = mxd_core::geofence::backup::expanded(&fresh.fences, 100.0);
    assert_eq!(
        r.ex.plan().as_ref(),
        &fresh,
        "the loaded mission, the autopilot's fences looser"
    );
    assert_eq!(r.ex.on_board_version(), 0);
}

#[test]
fn a_restart_during_the_take_off_adopts_the_climb_instead_of_waiting_for_a_launch() {
    // Restarted right after the take-off command: armed on the ground in
    // GUIDED, motors spooling. The lifecycle runs its BIT again...
    let mut r = Rig::new(config(Variant::Multirotor));
    r.at(
        0,
        Event::AutopilotLinkUp {
            autopilot: AutopilotKind::ArduPilot,
        },
    );
    r.at(0, Event::OperatorHeartbeat);
    let cmds = r.tel(100, |t| {
        t.armed = true;
        t.landed = LandedState::OnGround;
        t.mode = Some(FlightMode::Guided);
    });
    assert!(
        alert_text(&cmds, AlertKind::Adopted)
            .iter()
            .any(|a| a.contains("ArmedOnGround")),
        "{cmds:?}"
    );
    assert_eq!(r.state(), FlightState::HealthOk);
    assert!(actions(&cmds).is_empty(), "no arm, no take-off: {cmds:?}");
    // ...while the vehicle climbs away on the take-off it was given: that is
    // the airborne flight to adopt, its mission uploaded, never a second
    // arm or take-off.
    let cmds = r.tel(300, |t| {
        t.landed = LandedState::InAir;
        t.position = Some(position(HOME, 6.0));
    });
    assert_eq!(r.state(), FlightState::MissionUploaded, "{cmds:?}");
    assert_eq!(uploads(&cmds).len(), 1, "{cmds:?}");
    assert!(
        alert_text(&cmds, AlertKind::Adopted)
            .iter()
            .any(|a| a.contains("airborne")),
        "{cmds:?}"
    );
    let cmds = r.verify(500);
    assert_eq!(
        actions(&cmds),
        vec![mxd_core::intent::Intent::SetMode(FlightMode::Auto)]
    );
    assert!(
        !r.log.iter().any(|c| matches!(c, Output::Command(Command::Autopilot { intent, .. })
            if matches!(intent, mxd_core::intent::Intent::Arm | mxd_core::intent::Intent::Takeoff { .. }))),
        "armed or took off again"
    );
}

#[test]
fn a_vehicle_armed_on_the_ground_that_stays_there_runs_the_lifecycle() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.at(
        0,
        Event::AutopilotLinkUp {
            autopilot: AutopilotKind::ArduPilot,
        },
    );
    r.at(0, Event::OperatorHeartbeat);
    r.tel(100, |t| {
        t.armed = true;
        t.landed = LandedState::OnGround;
        t.mode = Some(FlightMode::Guided);
    });
    let cmds = r.tel(5_000, |_| {});
    assert_eq!(r.state(), FlightState::HealthOk, "{cmds:?}");
    assert!(uploads(&cmds).is_empty());
}
