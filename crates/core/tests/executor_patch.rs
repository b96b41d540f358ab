//! Middle-waypoint hints and target-follow, through the executor and
//! through the pure patch functions: accepted patches are a full replacement
//! upload followed by set-current; refused ones change nothing and say why.

mod executor_common;

use std::sync::Arc;

use executor_common::*;
use mxd_core::executor::{
    AlertKind, Command, Event, FlightState, Notice, Output, TargetFollowEvent, Variant,
};
use mxd_core::geofence::{BreachKind, FenceSet};
use mxd_core::intent::Intent;
use mxd_core::mission::build::build_plan;
use mxd_core::mission::{MissionLimits, MissionPlan, PlanItem, SpeedKind};
use mxd_core::patch::{PatchRejected, insert_middle_waypoint, resume_after_follow};

fn flying(variant: Variant) -> Rig {
    let mut r = Rig::new(config(variant));
    r.reach_fly_mission();
    r.at(0, Event::OperatorHeartbeat);
    r
}

fn hint(north_m: f64, east_m: f64) -> Event {
    Event::MiddleWaypointHint {
        hint_id: 7,
        target: loc(north_m, east_m, 35.0),
    }
}

fn uploaded(cmds: &[Output]) -> Option<Arc<MissionPlan>> {
    uploads(cmds).into_iter().next()
}

fn resolved(cmds: &[Output]) -> Option<Result<(), PatchRejected>> {
    cmds.iter().find_map(|c| match c {
        Output::Notice(Notice::HintResolved { hint_id: 7, result }) => Some(result.clone()),
        _ => None,
    })
}

#[test]
fn accepted_hint_uploads_the_patched_plan_then_sets_current_to_it() {
    for variant in [Variant::Multirotor, Variant::FixedWing] {
        let mut r = flying(variant);
        r.fly_to(100, 250.0, 0.0);
        r.tel(100, |t| t.mission_current = Some(2));
        let cmds = r.at(100, hint(300.0, 150.0));
        assert_eq!(resolved(&cmds), Some(Ok(())));
        let plan = uploaded(&cmds).expect("a full replacement upload");
        assert_eq!(actions(&cmds), vec![], "no other command with the upload");
        let first = if variant == Variant::FixedWing { 1 } else { 0 };
        match &plan.items[first] {
            PlanItem::Waypoint { location, .. } => {
                assert!((location.lat_deg - loc(300.0, 150.0, 0.0).lat_deg).abs() < 1e-9);
            }
            other => panic!("{variant:?}: the middle waypoint comes first, got {other:?}"),
        }
        assert_eq!(
            actions(&r.verify(500)),
            vec![Intent::SetCurrent {
                plan_index: u16::try_from(first).unwrap()
            }]
        );
        assert_eq!(r.ex.plan(), &plan);
        r.accept(100, |i| matches!(i, Intent::SetCurrent { .. }));
        assert_eq!(r.state(), FlightState::FlyMission);
    }
}

#[test]
fn hint_outside_the_inclusion_fence_is_refused_and_the_mission_goes_on() {
    let mut r = flying(Variant::Multirotor);
    let before = Arc::clone(r.ex.plan());
    let cmds = r.at(100, hint(1_500.0, 0.0));
    assert!(matches!(
        resolved(&cmds),
        Some(Err(PatchRejected::TargetOutsideFences { breach, .. })) if breach.breach == BreachKind::OutsideInclusion
    ));
    assert!(has_alert(&cmds, AlertKind::HintRejected));
    assert!(no_operations(&cmds), "only the HintResolved: {cmds:?}");
    assert_eq!(r.ex.plan(), &before);
    assert_eq!(r.state(), FlightState::FlyMission);
}

#[test]
fn hint_inside_an_exclusion_fence_is_refused() {
    let mut r = flying(Variant::Multirotor);
    let cmds = r.at(100, hint(0.0, 400.0));
    assert!(matches!(
        resolved(&cmds),
        Some(Err(PatchRejected::TargetOutsideFences { breach, .. })) if breach.breach == BreachKind::InsideExclusion
    ));
    assert!(uploaded(&cmds).is_none());
}

#[test]
fn hint_whose_leg_crosses_an_exclusion_fence_is_refused() {
    let mut r = flying(Variant::Multirotor);
    r.fly_to(100, 0.0, 0.0);
    // Home → 800 m east passes straight through the circle at 400 m east.
    let cmds = r.at(100, hint(0.0, 800.0));
    assert!(matches!(
        resolved(&cmds),
        Some(Err(PatchRejected::LegToTarget { breach })) if breach.breach == BreachKind::LegCrossesExclusion
    ));
    assert!(uploaded(&cmds).is_none());
}

#[test]
fn hint_before_fly_mission_is_refused() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_bit_ok();
    let cmds = r.at(100, hint(300.0, 100.0));
    assert_eq!(
        resolved(&cmds),
        Some(Err(PatchRejected::NotFlyingMission { state: "BIT_OK" }))
    );
}

#[test]
fn target_follow_before_fly_mission_is_refused_and_changes_nothing() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_bit_ok();
    let cmds = r.at(100, Event::TargetFollow(TargetFollowEvent::Started));
    assert!(has_alert(&cmds, AlertKind::TargetFollowRejected));
    assert!(no_operations(&cmds));
    assert!(!r.ex.following_target());
    assert_eq!(r.state(), FlightState::BitOk);
    // Its release is ignored too.
    assert!(no_operations(
        &r.at(100, Event::TargetFollow(TargetFollowEvent::Released))
    ));
}

#[test]
fn follow_end_resumes_the_original_route_from_the_next_waypoint() {
    for end in [
        TargetFollowEvent::Released,
        TargetFollowEvent::Lost,
        TargetFollowEvent::TimedOut,
    ] {
        let mut r = flying(Variant::Multirotor);
        // Waypoint 1 (plan item 1) reached; flying to waypoint 2.
        r.tel(100, |t| t.mission_current = Some(2));
        r.at(0, Event::TargetFollow(TargetFollowEvent::Started));
        assert!(r.ex.following_target());
        let cmds = r.at(100, hint(300.0, 100.0));
        assert_eq!(resolved(&cmds), Some(Err(PatchRejected::FollowingTarget)));
        r.tel(100, |t| {
            t.position = Some(position(offset(350.0, 200.0), 40.0));
            t.mode = Some(mxd_core::telemetry::FlightMode::Guided);
        });
        let cmds = r.at(100, Event::TargetFollow(end));
        assert!(!r.ex.following_target());
        let told: Vec<_> = cmds
            .iter()
            .filter_map(|c| match c {
                Output::Notice(Notice::Alert(a)) if a.kind == AlertKind::TargetFollowEnded => {
                    Some(a.message.clone())
                }
                _ => None,
            })
            .collect();
        let why = match end {
            TargetFollowEvent::Lost => "the target was lost",
            TargetFollowEvent::TimedOut => "the follow timed out",
            _ => "released by the operator",
        };
        assert!(
            told.len() == 1 && told[0].contains(why) && told[0].contains("waypoint id 2"),
            "{end:?}: the operator is told why and where the route resumes: {told:?}"
        );
        let plan = uploaded(&cmds).expect("resume upload");
        let ids: Vec<_> = plan
            .items
            .iter()
            .filter_map(PlanItem::waypoint_id)
            .collect();
        assert_eq!(
            ids,
            vec![2, 3],
            "{end:?}: resumes at the first unvisited waypoint"
        );
        assert_eq!(
            plan.items[0],
            PlanItem::ChangeSpeed {
                speed_m_s: 8.0,
                kind: SpeedKind::Groundspeed
            },
            "the speed in force is carried over"
        );
        assert_eq!(
            actions(&r.verify(300)),
            vec![Intent::SetCurrent { plan_index: 1 }]
        );
        // The follow left the vehicle in GUIDED: back to AUTO.
        assert_eq!(
            actions(&r.accept(100, |i| matches!(i, Intent::SetCurrent { .. }))),
            vec![Intent::SetMode(mxd_core::telemetry::FlightMode::Auto)]
        );
    }
}

#[test]
fn patch_functions_check_fences_and_keep_the_original() {
    let m = mission();
    let fences = FenceSet::new(&m.fences);
    let limits = MissionLimits::default();
    let here = loc(250.0, 0.0, 40.0);

    let patched =
        insert_middle_waypoint(&m, 1, here, loc(300.0, 150.0, 35.0), &fences, &limits).unwrap();
    assert_eq!(patched.waypoints.len(), 3);
    assert_eq!(patched.waypoints[0].id, 4, "a fresh id");
    assert_eq!(patched.waypoints[1].id, 2);
    assert_eq!(patched.waypoints[1].speed_m_s, Some(8.0));
    assert_eq!(patched.fences, m.fences);

    let back_leg = insert_middle_waypoint(
        &m,
        1,
        loc(0.0, 800.0, 40.0),
        loc(0.0, 900.0, 35.0),
        &fences,
        &limits,
    );
    assert!(
        back_leg.is_ok(),
        "current → target clear; target → waypoint 2 clear: {back_leg:?}"
    );
    let crossing = insert_middle_waypoint(
        &m,
        1,
        loc(0.0, 0.0, 40.0),
        loc(0.0, 800.0, 35.0),
        &fences,
        &limits,
    );
    assert!(matches!(crossing, Err(PatchRejected::LegToTarget { .. })));
    let rejoin = insert_middle_waypoint(
        &m,
        3,
        loc(0.0, 800.0, 40.0),
        loc(0.0, 800.0, 35.0),
        &fences,
        &limits,
    );
    assert!(
        matches!(rejoin, Err(PatchRejected::LegBackToRoute { .. })),
        "from 800 m east back to home crosses the circle: {rejoin:?}"
    );
    assert!(matches!(
        insert_middle_waypoint(&m, 4, here, here, &fences, &limits),
        Err(PatchRejected::NextIndexOutOfRange {
            next_index: 4,
            waypoint_count: 3
        })
    ));
    let nan = insert_middle_waypoint(&m, 1, here, loc(f64::NAN, 0.0, 30.0), &fences, &limits);
    assert!(matches!(nan, Err(PatchRejected::TargetNotFinite { .. })));

    let resumed = resume_after_follow(&m, 3, here, &fences, &limits).unwrap();
    assert!(
        resumed.waypoints.is_empty(),
        "every waypoint visited: fly home"
    );
    let plan = build_plan(&resumed, Variant::Multirotor);
    assert!(matches!(plan.items.last(), Some(PlanItem::Land { .. })));
    assert!(matches!(
        resume_after_follow(&m, 3, loc(0.0, 800.0, 40.0), &fences, &limits),
        Err(PatchRejected::LegResumingRoute { .. })
    ));
}

fn follow_target(north_m: f64, east_m: f64) -> Event {
    Event::FollowTarget {
        target: loc(north_m, east_m, 0.0),
    }
}

fn repositions(cmds: &[Output]) -> Vec<(f64, f64, f64)> {
    actions(cmds)
        .into_iter()
        .filter_map(|i| match i {
            Intent::Reposition {
                lat_deg,
                lon_deg,
                alt_rel_m,
            } => Some((lat_deg, lon_deg, alt_rel_m)),
            _ => None,
        })
        .collect()
}

#[test]
fn follow_target_updates_reposition_the_vehicle_at_its_own_altitude() {
    let mut r = flying(Variant::Multirotor);
    r.tel(100, |t| {
        t.position = Some(position(offset(250.0, 0.0), 40.0))
    });
    assert!(
        repositions(&r.at(100, follow_target(300.0, 50.0))).is_empty(),
        "no follow without a Started"
    );
    r.at(0, Event::TargetFollow(TargetFollowEvent::Started));
    for (n, e) in [(300.0, 50.0), (320.0, 60.0)] {
        let cmds = r.at(500, follow_target(n, e));
        let to = loc(n, e, 0.0);
        let sent = repositions(&cmds);
        assert_eq!(sent.len(), 1, "{cmds:?}");
        let (lat, lon, alt) = sent[0];
        assert!((lat - to.lat_deg).abs() < 1e-9 && (lon - to.lon_deg).abs() < 1e-9);
        assert_eq!(alt, 40.0, "the target's 0 m is not an altitude to fly at");
    }
    // The autopilot's answer is not a retried operation, and a refusal is news.
    let id = r.id_of(|i| matches!(i, Intent::Reposition { .. }));
    let cmds = r.at(
        50,
        Event::CommandFinished {
            id,
            outcome: mxd_core::executor::CommandOutcome::Denied { reason: None },
        },
    );
    assert!(has_alert(&cmds, AlertKind::TargetFollowRejected));
    assert!(no_operations(&cmds));
    assert_eq!(r.state(), FlightState::FlyMission);
}

#[test]
fn follow_target_outside_the_fences_is_not_flown_and_the_vehicle_holds() {
    let mut r = flying(Variant::Multirotor);
    r.fly_to(100, 0.0, 0.0);
    r.at(0, Event::TargetFollow(TargetFollowEvent::Started));
    // Outside the inclusion fence, inside the exclusion circle, and a leg
    // through it: each refused with an alert and no command.
    for (n, e) in [(1_500.0, 0.0), (0.0, 400.0), (0.0, 800.0)] {
        let cmds = r.at(500, follow_target(n, e));
        assert!(repositions(&cmds).is_empty(), "({n}, {e}) flown: {cmds:?}");
        assert!(has_alert(&cmds, AlertKind::TargetFollowRejected));
    }
    assert!(r.ex.following_target(), "the follow goes on");
    assert_eq!(repositions(&r.at(500, follow_target(100.0, 50.0))).len(), 1);
}

#[test]
fn follow_targets_after_the_follow_ended_or_in_a_failsafe_are_ignored() {
    let mut r = flying(Variant::Multirotor);
    r.fly_to(100, 0.0, 0.0);
    r.at(0, Event::TargetFollow(TargetFollowEvent::Started));
    r.at(0, Event::TargetFollow(TargetFollowEvent::Released));
    assert!(repositions(&r.at(500, follow_target(100.0, 50.0))).is_empty());
    r.at(0, Event::TargetFollow(TargetFollowEvent::Started));
    r.at(
        0,
        operator(mxd_core::executor::OperatorAction::ReturnToLaunch),
    );
    assert_ne!(r.state(), FlightState::FlyMission);
    assert!(repositions(&r.at(500, follow_target(100.0, 50.0))).is_empty());
}

#[test]
fn a_patch_asks_for_its_current_item_first_and_progress_waits_for_the_upload() {
    let mut r = flying(Variant::Multirotor);
    r.fly_to(100, 250.0, 0.0);
    // Waypoint 1 reached, flying to waypoint 2 (plan item 2).
    r.tel(100, |t| t.mission_current = Some(2));
    assert_eq!(r.ex.next_waypoint_index(), 1);
    let cmds = r.at(100, hint(300.0, 150.0));
    let first = cmds
        .iter()
        .find_map(|c| match c {
            Output::Command(Command::UploadMission { current_first, .. }) => Some(*current_first),
            _ => None,
        })
        .expect("an upload");
    let new = uploaded(&cmds).unwrap();
    let middle = new.items[0].waypoint_id();
    assert!(middle.is_some());
    assert_eq!(first, Some(0), "the middle waypoint is made current first");
    // The link set it before the read-back: MISSION_CURRENT 0 arrives
    // while the old plan (where item 0 is another item) is still ours.
    let progress = |cmds: &[Output]| {
        cmds.iter()
            .filter_map(|c| match c {
                Output::Notice(Notice::MissionProgress {
                    plan_index,
                    waypoint_id,
                }) => Some((*plan_index, *waypoint_id)),
                _ => None,
            })
            .collect::<Vec<_>>()
    };
    let cmds = r.tel(50, |t| t.mission_current = Some(0));
    assert_eq!(progress(&cmds), vec![], "not read against the old plan");
    assert_eq!(r.ex.next_waypoint_index(), 1);
    let cmds = r.verify(100);
    assert_eq!(
        progress(&cmds),
        vec![(0, middle)],
        "read against the new plan once it is ours: the middle waypoint"
    );
    assert_eq!(r.ex.next_waypoint_index(), 1, "then waypoint 2");
    r.accept(100, |i| matches!(i, Intent::SetCurrent { .. }));
    assert_eq!(r.state(), FlightState::FlyMission);
}

fn flying_planned() -> Rig {
    let mut r = Rig::with_mission(config(Variant::Multirotor), planned_mission());
    r.reach_fly_mission();
    r.at(0, Event::OperatorHeartbeat);
    r
}

/// The commands of a plan's planned items, in order.
fn commands(plan: &MissionPlan) -> Vec<u16> {
    plan.items
        .iter()
        .filter_map(|i| match i {
            PlanItem::Planned { item, .. } => Some(item.command),
            _ => None,
        })
        .collect()
}

#[test]
fn a_hint_on_a_planned_mission_goes_in_as_one_more_item_and_every_planned_item_is_kept() {
    let mut r = flying_planned();
    let before = build_plan(&planned_mission(), Variant::Multirotor);
    // Item 2 (plan index 1) reached; flying to item 4, the loop's first.
    r.fly_to(100, 250.0, 0.0);
    r.tel(100, |t| t.mission_current = Some(3));
    assert_eq!(r.ex.next_waypoint_index(), 1);
    let cmds = r.at(100, hint(300.0, 150.0));
    assert_eq!(resolved(&cmds), Some(Ok(())));
    let plan = uploaded(&cmds).expect("the patched plan is uploaded");
    assert_eq!(commands(&plan), vec![178, 16, 206, 16, 16, 16, 177, 16]);
    let item = |plan: &MissionPlan, k: usize| match &plan.items[k] {
        PlanItem::Planned { item, .. } => item.clone(),
        other => panic!("item {k} is not planned: {other:?}"),
    };
    let middle = item(&plan, 3);
    assert!((middle.params[4] - loc(300.0, 150.0, 0.0).lat_deg).abs() < 1e-9);
    assert_eq!(middle.params[6], 35.0);
    // Every planned item keeps its params; the jump follows its target.
    for (k, was) in [(0, 0), (1, 1), (2, 2), (4, 3), (5, 4), (7, 6)] {
        assert_eq!(item(&plan, k), item(&before, was), "item {k} as planned");
    }
    assert_eq!(
        item(&plan, 6).params[..2],
        [5.0, 1.0],
        "DO_JUMP to item 4, now 5"
    );
    let ids: Vec<_> = plan.items.iter().map(PlanItem::waypoint_id).collect();
    assert_eq!(
        ids,
        vec![
            None,
            Some(2),
            None,
            Some(8),
            Some(4),
            Some(5),
            None,
            Some(7)
        ],
        "planned items keep their numbers; the middle one is named past them"
    );
    let cmds = r.verify(300);
    assert_eq!(actions(&cmds), vec![Intent::SetCurrent { plan_index: 3 }]);
    assert_eq!(r.ex.next_waypoint_index(), 1, "the middle waypoint is next");
    r.accept(100, |i| matches!(i, Intent::SetCurrent { .. }));
    assert_eq!(r.ex.mission().items.len(), 8);
    assert_eq!(
        r.ex.flown(),
        r.ex.mission(),
        "the report exports the patched plan"
    );
    // The middle waypoint reached, the route goes on at item 4.
    r.at(100, Event::WaypointReached { plan_index: 3 });
    r.tel(100, |t| t.mission_current = Some(4));
    assert_eq!(r.ex.next_waypoint_index(), 2);
    assert_eq!(r.state(), FlightState::FlyMission);
}

#[test]
fn a_hint_inside_a_planned_jump_loop_is_refused_and_nothing_is_uploaded() {
    let mut r = flying_planned();
    r.fly_to(100, 450.0, 0.0);
    // Item 4 reached; flying to item 5, inside the loop items 4-6 repeat.
    r.tel(100, |t| t.mission_current = Some(4));
    let cmds = r.at(100, hint(450.0, 150.0));
    assert_eq!(
        resolved(&cmds),
        Some(Err(PatchRejected::InsideJumpLoop { jump_item: 6 }))
    );
    assert!(uploads(&cmds).is_empty());
    assert!(has_alert(&cmds, AlertKind::HintRejected));
    assert_eq!(r.ex.mission().items.len(), 7);
}

#[test]
fn follow_end_on_a_planned_mission_sets_the_next_items_current_without_an_upload() {
    let mut r = flying_planned();
    r.fly_to(100, 550.0, 0.0);
    // Past the loop: flying to item 7 (plan index 6).
    r.tel(100, |t| t.mission_current = Some(6));
    r.at(0, Event::TargetFollow(TargetFollowEvent::Started));
    r.tel(100, |t| {
        t.position = Some(position(offset(550.0, 200.0), 40.0));
        t.mode = Some(mxd_core::telemetry::FlightMode::Guided);
    });
    let cmds = r.at(100, Event::TargetFollow(TargetFollowEvent::Released));
    assert!(
        uploads(&cmds).is_empty(),
        "the planned items are still on board"
    );
    assert_eq!(actions(&cmds), vec![Intent::SetCurrent { plan_index: 6 }]);
    assert_eq!(
        actions(&r.accept(100, |i| matches!(i, Intent::SetCurrent { .. }))),
        vec![Intent::SetMode(mxd_core::telemetry::FlightMode::Auto)]
    );
    assert_eq!(r.ex.mission(), &planned_mission());
}

#[test]
fn a_routes_flown_mission_keeps_the_waypoints_reached_before_a_patch() {
    let mut r = flying(Variant::Multirotor);
    r.fly_to(100, 250.0, 0.0);
    r.tel(100, |t| t.mission_current = Some(2));
    r.at(100, hint(300.0, 150.0));
    assert_eq!(
        r.ex.flown().waypoints.len(),
        3,
        "not before the vehicle holds it"
    );
    r.verify(100);
    let ids: Vec<u32> = r.ex.flown().waypoints.iter().map(|w| w.id).collect();
    assert_eq!(
        ids,
        vec![1, 4, 2, 3],
        "waypoint 1, the middle one, the rest"
    );
    assert_eq!(
        r.ex.mission(),
        &mission(),
        "patches are made from the route"
    );
}

#[test]
fn follow_end_with_only_a_planned_landing_left_resumes_at_the_landing() {
    use mxd_core::mission::item::{MissionItem, cmd};
    use mxd_core::mission::waypoints_of;
    let mut m = planned_mission();
    m.items.push(MissionItem::located(
        cmd::NAV_LAND,
        [0.0, 0.0, 0.0, f64::NAN],
        &loc(0.0, 0.0, 0.0),
    ));
    m.waypoints = waypoints_of(&m.items);
    let mut r = Rig::with_mission(config(Variant::Multirotor), m);
    r.reach_fly_mission();
    r.at(0, Event::OperatorHeartbeat);
    // The last waypoint (item 7, plan index 6) reached: the landing is next.
    r.fly_to(100, 600.0, 0.0);
    r.tel(100, |t| t.mission_current = Some(6));
    r.at(100, Event::WaypointReached { plan_index: 6 });
    assert_eq!(r.ex.next_waypoint_index(), 4);
    r.at(0, Event::TargetFollow(TargetFollowEvent::Started));
    r.tel(100, |t| {
        t.position = Some(position(offset(550.0, 200.0), 40.0));
        t.mode = Some(mxd_core::telemetry::FlightMode::Guided);
    });
    let cmds = r.at(100, Event::TargetFollow(TargetFollowEvent::Lost));
    assert_eq!(actions(&cmds), vec![Intent::SetCurrent { plan_index: 7 }]);
}
