//! Black-box tests of `mxd-link` through its public API, against the simulated vehicle
//! (`mxd-sitl`: ArduCopter, ArduPlane or PX4 as each test needs, held to the real autopilots
//! by its conformance check) with the scenario faults a test needs.
//!
//! Index:
//! - commands: a refused arm carries the vehicle's own reason and a take-off then climbs to
//!   the relative altitude asked for; unanswered commands are resent with confirmation+1 and
//!   time out; IN_PROGRESS extends the wait; PX4's MISSION_START refused right after an
//!   upload is retried; PX4 mode changes use main and sub mode.
//! - missions: ArduPilot (HOME at 0, MISSION_REQUEST only), PX4 (no home, MISSION_REQUEST_INT),
//!   out-of-order and duplicate requests, typed NACKs, 20 % random loss both ways, set-current
//!   offset, an in-flight patch, a lost final ACK confirmed by readback (no second upload), an
//!   abandoned upload leaving the link usable. The upload state machine itself is tested in
//!   `upload_protocol.rs`.
//! - link: lost / up again across an outage, stream requests, telemetry fold and events from a
//!   flight, tlog.
//! - sockets: damaged frames counted and skipped over real UDP and TCP loopback; udpin replies
//!   to the last sender; tcpout reconnects after the vehicle drops it.
//!
//! In-memory tests run under tokio's paused clock (the vehicle steps in virtual time, no
//! sleeps); socket tests use real loopback sockets, the vehicle at a speed-up, and wait only
//! for events.

mod vehicle;

use std::time::Duration;

use mavlink::dialects::ardupilotmega::*;
use mxd_core::intent::Intent;
use mxd_core::mission::model::{Fence, FenceKind, FenceShape};
use mxd_core::mission::plan::{MissionPlan, PlanItem, SpeedKind};
use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_core::telemetry::{AutopilotKind, FlightMode};
use mxd_link::transport::{ReconnectConfig, Transport};
use mxd_link::*;
use mxd_sitl::mission::ListKind;
use mxd_sitl::{Endpoint, FlightMode as SimMode, Profile, Scenario, SimConfig};
use vehicle::start;

const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

/// The vehicle with everything ready after 2 s and the given scenario (TOML).
fn fast(profile: Profile, scenario: &str) -> SimConfig {
    let mut cfg = SimConfig::fast(profile);
    cfg.scenario = Scenario::from_toml(scenario).unwrap();
    cfg
}

const MINUTE: Duration = Duration::from_secs(60);

fn plan() -> MissionPlan {
    let loc = |lat: f64, lon: f64| Location::new(lat, lon, 40.0, AltFrame::Relative);
    MissionPlan {
        items: vec![
            PlanItem::Takeoff { alt_m: 30.0 },
            PlanItem::ChangeSpeed {
                speed_m_s: 7.0,
                kind: SpeedKind::Groundspeed,
            },
            PlanItem::Waypoint {
                waypoint_id: Some(1),
                location: loc(-35.3630, 149.1650),
                hold: Duration::from_secs(2),
                acceptance_radius_m: 3.0,
            },
            PlanItem::Waypoint {
                waypoint_id: Some(2),
                location: loc(-35.3640, 149.1660),
                hold: Duration::ZERO,
                acceptance_radius_m: 3.0,
            },
            PlanItem::LoiterTime {
                waypoint_id: Some(3),
                location: loc(-35.3650, 149.1655),
                hold: Duration::from_secs(5),
            },
            PlanItem::ReturnToLaunch,
        ],
        fences: vec![
            Fence {
                kind: FenceKind::Inclusion,
                shape: FenceShape::Polygon {
                    vertices: vec![
                        LatLon::new(-35.36, 149.16),
                        LatLon::new(-35.36, 149.17),
                        LatLon::new(-35.37, 149.17),
                        LatLon::new(-35.37, 149.16),
                    ],
                },
            },
            Fence {
                kind: FenceKind::Exclusion,
                shape: FenceShape::Circle {
                    center: LatLon::new(-35.365, 149.168),
                    radius_m: 30.0,
                },
            },
        ],
        rally: vec![Location::new(-35.3625, 149.1645, 20.0, AltFrame::Relative)],
    }
}

// --- commands ---------------------------------------------------------------

#[tokio::test(start_paused = true)]
async fn arm_refused_carries_the_vehicles_reason_and_takeoff_climbs_to_the_relative_altitude() {
    // ArduPilot's own start-up timing: arming is refused for its first 24 s.
    let (link, _events, v) = start(SimConfig::new(Profile::ArduCopter)).await;
    let CommandReply::Denied {
        result,
        status_text,
    } = link.command(Intent::Arm).await
    else {
        panic!("arming a copter that is still starting up must be refused");
    };
    assert_eq!(result, CommandDenial::Failed);
    let reason = status_text.expect("the refusal's STATUSTEXT is attached");
    assert!(reason.starts_with("Arm: "), "{reason}");
    let said = v.wire().texts();
    for part in reason.split("; ") {
        assert!(
            said.iter().any(|t| t == part),
            "the vehicle's own words: {part}"
        );
    }

    v.ready().await;
    for intent in [Intent::SetMode(FlightMode::Guided), Intent::Arm] {
        assert_eq!(
            link.command(intent).await,
            CommandReply::Accepted,
            "{intent:?}"
        );
    }
    assert_eq!(
        link.command(Intent::Takeoff { alt_m: 25.0 }).await,
        CommandReply::Accepted
    );
    let takeoff = v.wire().command_longs(MavCmd::MAV_CMD_NAV_TAKEOFF)[0].clone();
    assert_eq!(
        takeoff.param7, 25.0,
        "ArduPilot takeoff altitude is relative"
    );
    assert_eq!((takeoff.target_system, takeoff.target_component), (1, 1));
    v.until("25 m above home", MINUTE, |s| s.alt_rel_m >= 24.5)
        .await;
    tokio::time::sleep(Duration::from_secs(5)).await;
    let hover = v.sim.snapshot().alt_rel_m;
    assert!((hover - 25.0).abs() < 0.5, "holds 25 m above home: {hover}");
}

#[tokio::test(start_paused = true)]
async fn unanswered_command_is_resent_with_confirmation_then_times_out() {
    // MISSION_START: no telemetry shows that it took effect, so only its
    // answers count.
    let cfg = fast(
        Profile::ArduCopter,
        "[[command_ack_lost]]\ncommand = 300\ntimes = 3\n",
    );
    let (link, _events, v) = start(cfg).await;
    v.ready().await;
    let t0 = tokio::time::Instant::now();
    assert_eq!(
        link.command(Intent::StartMission).await,
        CommandReply::TimedOut
    );
    let waited = t0.elapsed();
    assert!(
        waited >= Duration::from_secs(3) && waited < Duration::from_millis(3200),
        "{waited:?}"
    );
    let confirmations: Vec<u8> = v
        .wire()
        .command_longs(MavCmd::MAV_CMD_MISSION_START)
        .iter()
        .map(|c| c.confirmation)
        .collect();
    assert_eq!(confirmations, vec![0, 1, 2]);
    assert!(v.wire().acks(MavCmd::MAV_CMD_MISSION_START).is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_command_whose_answer_is_lost_but_whose_effect_shows_is_not_sent_again() {
    let cfg = fast(
        Profile::ArduCopter,
        "[[command_ack_lost]]\ncommand = 20\ntimes = 3\n",
    );
    let (link, _events, v) = start(cfg).await;
    v.ready().await;
    assert_eq!(
        link.command(Intent::ReturnToLaunch).await,
        CommandReply::Accepted,
        "the heartbeat shows RTL"
    );
    let confirmations: Vec<u8> = v
        .wire()
        .command_longs(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH)
        .iter()
        .map(|c| c.confirmation)
        .collect();
    // The first resend goes before the next 1 Hz heartbeat shows RTL; none
    // after it.
    assert_eq!(
        confirmations,
        vec![0, 1],
        "no resend to a vehicle already in RTL"
    );
    assert!(
        v.wire()
            .acks(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH)
            .is_empty()
    );
}

#[tokio::test(start_paused = true)]
async fn in_progress_extends_the_wait_without_resending() {
    let cfg = fast(
        Profile::ArduCopter,
        "[[command_in_progress]]\ncommand = 21\ntimes = 1\nafter = \"2500ms\"\n",
    );
    let (link, _events, v) = start(cfg).await;
    let t0 = tokio::time::Instant::now();
    assert_eq!(link.command(Intent::Land).await, CommandReply::Accepted);
    assert!(
        t0.elapsed() >= Duration::from_millis(2500),
        "{:?}",
        t0.elapsed()
    );
    assert_eq!(v.wire().command_longs(MavCmd::MAV_CMD_NAV_LAND).len(), 1);
    assert_eq!(
        v.wire().acks(MavCmd::MAV_CMD_NAV_LAND),
        vec![
            MavResult::MAV_RESULT_IN_PROGRESS,
            MavResult::MAV_RESULT_ACCEPTED
        ]
    );
    v.until("LAND", MINUTE, |s| s.mode == SimMode::Land).await;
}

#[tokio::test(start_paused = true)]
async fn px4_mission_start_denied_right_after_upload_is_retried() {
    let (link, _events, v) = start(SimConfig::fast(Profile::Px4Quad)).await;
    v.ready().await;
    link.upload_mission(&plan().items).await.unwrap();
    assert_eq!(
        link.command(Intent::StartMission).await,
        CommandReply::Accepted
    );
    let sent = v.wire().command_longs(MavCmd::MAV_CMD_MISSION_START).len();
    let acks = v.wire().acks(MavCmd::MAV_CMD_MISSION_START);
    let denied = acks
        .iter()
        .filter(|r| **r == MavResult::MAV_RESULT_DENIED)
        .count();
    assert!(
        denied >= 1,
        "PX4 refuses a mission it is still checking: {acks:?}"
    );
    assert_eq!(
        sent,
        denied + 1,
        "every refusal retried, then accepted: {acks:?}"
    );
    assert!(
        v.wire()
            .texts()
            .iter()
            .any(|t| t.starts_with("Mission start denied! No valid mission"))
    );
    v.until("AUTO", MINUTE, |s| s.mode == SimMode::Auto).await;
}

#[tokio::test(start_paused = true)]
async fn px4_mode_change_uses_main_and_sub_mode() {
    let (link, _events, v) = start(SimConfig::fast(Profile::Px4Quad)).await;
    v.ready().await;
    assert_eq!(
        link.command(Intent::SetMode(FlightMode::Rtl)).await,
        CommandReply::Accepted
    );
    let c = v.wire().command_longs(MavCmd::MAV_CMD_DO_SET_MODE)[0].clone();
    assert_eq!((c.param1, c.param2, c.param3), (1.0, 4.0, 5.0));
    v.until("RTL", MINUTE, |s| s.mode == SimMode::Rtl).await;
}

// --- missions ---------------------------------------------------------------

#[tokio::test(start_paused = true)]
async fn ardupilot_upload_puts_home_at_seq_zero_and_download_strips_it() {
    // ArduPilot's own timing: no home for 20 s, so the upload right after boot has none.
    let (link, _events, v) = start(SimConfig::new(Profile::ArduCopter)).await;
    let p = plan();
    let report = link.upload_plan(&p).await.unwrap();
    assert_eq!(
        report,
        UploadReport {
            mission_items: 6,
            fence_items: 5,
            rally_items: 1,
            verified: true
        }
    );
    let mission = v.stored(ListKind::Mission).await;
    assert_eq!(mission.len(), 7, "home + 6 items");
    assert_eq!(mission[0].command, MavCmd::MAV_CMD_NAV_WAYPOINT);
    assert_eq!(
        mission[0].x, -353_630_000,
        "no HOME_POSITION yet: first waypoint stands in"
    );
    assert_eq!(mission[1].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
    let requests = v.wire().requests(MISSION);
    assert_eq!(requests.len(), 7);
    assert!(
        requests.iter().all(|(_, int)| !int),
        "ArduPilot asks with MISSION_REQUEST only"
    );
    let fence = v.stored(ListKind::Fence).await;
    assert_eq!(fence.len(), 5);
    assert_eq!(
        fence[0].command,
        MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    );
    let rally = v.stored(ListKind::Rally).await;
    assert_eq!(rally[0].command, MavCmd::MAV_CMD_NAV_RALLY_POINT);

    let back = link.download_mission().await.unwrap();
    assert_eq!(back.len(), 6);
    assert_eq!(back[0], PlanItem::Takeoff { alt_m: 30.0 });

    assert_eq!(link.set_current(2).await, CommandReply::Accepted);
    let sc = v
        .wire()
        .command_longs(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT)[0]
        .clone();
    assert_eq!(sc.param1, 3.0, "plan index 2 is wire seq 3 on ArduPilot");
    v.until("seq 3 current", MINUTE, |s| s.mission_current == 3)
        .await;
}

#[tokio::test(start_paused = true)]
async fn verification_compares_with_the_upload_when_home_arrives_in_between() {
    // The mission is encoded at once, before the vehicle knows its home (1 s after boot), but
    // its first MISSION_COUNTs are lost: home reaches the link before the upload goes through
    // and the check follows.
    let cfg = fast(
        Profile::ArduCopter,
        "[[link.drop]]\nmessage = 44\ndirection = \"uplink\"\ntimes = 2\n",
    );
    let (link, _events, v) = start(cfg).await;
    let report = link.upload_plan(&plan()).await.unwrap();
    assert!(report.verified);
    let (home_at, first_request) = {
        let wire = v.wire();
        let first = |pred: fn(&MavMessage) -> bool| wire.down.iter().position(|(_, m)| pred(m));
        (
            first(|m| matches!(m, MavMessage::HOME_POSITION(_))).expect("HOME_POSITION arrived"),
            first(vehicle::is_item_request).expect("the upload went through"),
        )
    };
    assert!(
        home_at < first_request,
        "home came before the upload went through"
    );
    let takeoff = &v.stored(ListKind::Mission).await[1];
    assert_eq!(
        (takeoff.x, takeoff.y),
        (0, 0),
        "encoded before home was known"
    );
}

#[tokio::test(start_paused = true)]
async fn px4_upload_has_no_home_and_is_asked_for_in_int_form() {
    let (link, _events, v) = start(SimConfig::fast(Profile::Px4Quad)).await;
    link.upload_plan(&plan()).await.unwrap();
    let mission = v.stored(ListKind::Mission).await;
    assert_eq!(mission.len(), 6);
    assert_eq!(mission[0].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
    let requests = v.wire().requests(MISSION);
    assert_eq!(
        requests,
        (0..6).map(|s| (s, true)).collect::<Vec<_>>(),
        "PX4 asks a client that sends MISSION_ITEM_INT with MISSION_REQUEST_INT"
    );
    assert_eq!(v.stored(ListKind::Fence).await.len(), 5);
    assert_eq!(v.stored(ListKind::Rally).await.len(), 1);
}

#[tokio::test(start_paused = true)]
async fn out_of_order_and_duplicate_requests_are_answered() {
    let order = [0, 3, 1, 1, 2, 5, 4, 4, 3];
    let cfg = fast(
        Profile::Px4Quad,
        &format!("[[mission_request_order]]\norder = {order:?}\n"),
    );
    let (link, _events, v) = start(cfg).await;
    link.upload_mission(&plan().items).await.unwrap();
    let asked: Vec<u16> = v.wire().requests(MISSION).iter().map(|(s, _)| *s).collect();
    assert_eq!(asked, order, "the vehicle asked in its own order");
    let stored = v.stored(ListKind::Mission).await;
    assert_eq!(
        stored.iter().map(|i| i.seq).collect::<Vec<_>>(),
        vec![0, 1, 2, 3, 4, 5]
    );
    assert_eq!(
        stored.iter().map(|i| i.command).collect::<Vec<_>>(),
        vec![
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            MavCmd::MAV_CMD_NAV_LOITER_TIME,
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
        ]
    );
    assert_eq!(stored[3].x, -353_640_000, "seq 3 holds the second waypoint");
}

#[tokio::test(start_paused = true)]
async fn mission_nacks_are_typed() {
    // (MAV_MISSION_RESULT, where the vehicle refuses, what the link reports)
    let cases = [
        (4, "count", MissionAckError::NoSpace),
        (2, "end", MissionAckError::UnsupportedFrame),
        (12, "end", MissionAckError::InvalidParam { param: 7 }),
        (14, "count", MissionAckError::Denied),
    ];
    for (wire, stage, code) in cases {
        let cfg = fast(
            Profile::ArduCopter,
            &format!("[[mission_reject]]\ntimes = 1\nack = {wire}\nstage = \"{stage}\"\n"),
        );
        let (link, _events, v) = start(cfg).await;
        let err = link.upload_plan(&plan()).await.unwrap_err();
        assert_eq!(
            err,
            UploadError::Transfer(MissionError::Nack {
                kind: MissionKind::Mission,
                code
            }),
            "MAV_MISSION_RESULT {wire} at {stage}"
        );
        assert_eq!(v.wire().counts_sent(MISSION), 1, "a refusal is not retried");
    }
}

/// An item as ArduCopter stores it (`sitl/README.md`, measured on real ArduCopter): a
/// waypoint's hold in whole seconds, its acceptance radius dropped.
fn as_arducopter_stores(item: &PlanItem) -> PlanItem {
    match item.clone() {
        PlanItem::Waypoint {
            waypoint_id,
            location,
            hold,
            ..
        } => PlanItem::Waypoint {
            waypoint_id,
            location,
            hold: Duration::from_secs(hold.as_secs()),
            acceptance_radius_m: 0.0,
        },
        other => other,
    }
}

#[tokio::test(start_paused = true)]
async fn upload_survives_twenty_percent_random_drop() {
    for seed in 1..=5 {
        let mut cfg = fast(Profile::ArduCopter, "[link]\nloss_percent = 20.0\n");
        cfg.seed = seed;
        let (link, _events, v) = start(cfg).await;
        let p = plan();
        let report = link
            .upload_plan(&p)
            .await
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert!(report.verified);
        let back = link
            .download_mission()
            .await
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert_eq!(back.len(), p.items.len());
        for (a, b) in p.items.iter().zip(&back) {
            let a = as_arducopter_stores(a);
            assert!(mission::same_item(&a, b), "seed {seed}: {a:?} vs {b:?}");
        }
        assert_eq!(
            v.stored(ListKind::Fence).await.len(),
            5,
            "seed {seed}: fence intact"
        );
        assert_eq!(v.stored(ListKind::Rally).await.len(), 1, "seed {seed}");
        let (summary, _) = v.stop().await;
        assert!(
            summary.dropped_uplink > 0 && summary.dropped_downlink > 0,
            "seed {seed}: frames were lost both ways: {summary:?}"
        );
    }
}

#[tokio::test(start_paused = true)]
async fn ardupilot_lost_final_ack_is_confirmed_by_readback_not_a_second_upload() {
    let cfg = fast(
        Profile::ArduCopter,
        "[[link.drop]]\nmessage = 47\ndirection = \"downlink\"\ntimes = 1\n",
    );
    let (link, _events, v) = start(cfg).await;
    let t0 = tokio::time::Instant::now();
    link.upload_mission(&plan().items).await.unwrap();
    let took = t0.elapsed();
    assert_eq!(
        v.wire().counts_sent(MISSION),
        1,
        "one MISSION_COUNT: no restarted upload"
    );
    assert!(
        v.wire()
            .sent(|m| matches!(m, MavMessage::MISSION_REQUEST_LIST(_)))
            >= 1,
        "confirmed by reading the list back"
    );
    assert_eq!(v.stored(ListKind::Mission).await.len(), 7);
    let acks = v.wire().mission_acks();
    assert!(
        !acks.contains(&MavMissionResult::MAV_MISSION_ACCEPTED),
        "the only ACCEPTED was lost: {acks:?}"
    );
    assert!(took < Duration::from_secs(2), "{took:?}");
}

#[tokio::test(start_paused = true)]
async fn an_abandoned_upload_leaves_the_link_usable() {
    // The first MISSION_COUNT never reaches the vehicle.
    let cfg = fast(
        Profile::ArduCopter,
        "[[link.drop]]\nmessage = 44\ndirection = \"uplink\"\ntimes = 1\n",
    );
    let (link, _events, v) = start(cfg).await;
    let items = plan().items;
    let cut_short =
        tokio::time::timeout(Duration::from_millis(100), link.upload_mission(&items)).await;
    assert!(cut_short.is_err(), "the vehicle never answered");
    // Long past the abandoned upload's COUNT resend time: it must be gone.
    tokio::time::sleep(Duration::from_secs(5)).await;
    assert_eq!(
        v.wire().counts_sent(MISSION),
        1,
        "no resend after abandonment"
    );
    link.upload_mission(&items).await.unwrap();
    assert_eq!(v.wire().counts_sent(MISSION), 2);
    assert_eq!(v.stored(ListKind::Mission).await.len(), 7);
}

#[tokio::test(start_paused = true)]
async fn fence_and_rally_already_on_board_are_not_sent_again_until_changed_or_the_link_was_lost() {
    let cfg = fast(
        Profile::ArduCopter,
        "[link]\noutage = [{ start = \"20s\", duration = \"6s\" }]\n",
    );
    let (link, mut events, v) = start(cfg).await;
    const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;
    const RALLY: MavMissionType = MavMissionType::MAV_MISSION_TYPE_RALLY;
    let sent = |v: &vehicle::Vehicle| {
        let w = v.wire();
        (
            w.counts_sent(MISSION),
            w.counts_sent(FENCE),
            w.counts_sent(RALLY),
        )
    };
    link.upload_plan(&plan()).await.unwrap();
    assert_eq!(sent(&v), (1, 1, 1));
    // An in-flight patch: new mission items, the same fences and rally point.
    let mut patched = plan();
    patched.items.remove(2);
    let report = link.upload_plan(&patched).await.unwrap();
    assert_eq!(sent(&v), (2, 1, 1), "only the mission is sent again");
    assert_eq!((report.fence_items, report.rally_items), (5, 1));
    assert_eq!(
        v.stored(ListKind::Mission).await.len(),
        patched.items.len() + 1
    );
    // A changed fence is sent; the unchanged rally point is not.
    let mut fewer = patched.clone();
    fewer.fences.pop();
    link.upload_plan(&fewer).await.unwrap();
    assert_eq!(sent(&v), (3, 2, 1));
    assert_eq!(v.stored(ListKind::Fence).await.len(), 4);
    // The link is lost (the vehicle may have rebooted): everything again.
    loop {
        if let Some(LinkEvent::Lost) = events.recv().await {
            break;
        }
    }
    wait_up(&mut events).await;
    link.upload_plan(&fewer).await.unwrap();
    assert_eq!(sent(&v), (4, 3, 2));
}

#[tokio::test(start_paused = true)]
async fn in_flight_patch_uploads_sets_current_and_verifies_without_clearing() {
    let (link, _events, v) = start(SimConfig::fast(Profile::ArduCopter)).await;
    link.upload_plan(&plan()).await.unwrap();
    v.ready().await;
    for intent in [
        Intent::SetMode(FlightMode::Guided),
        Intent::Arm,
        Intent::StartMission,
    ] {
        assert_eq!(
            link.command(intent).await,
            CommandReply::Accepted,
            "{intent:?}"
        );
    }
    v.until("flying to the first waypoint", MINUTE, |s| {
        s.mode == SimMode::Auto && s.mission_current >= 3 && s.alt_rel_m > 20.0
    })
    .await;
    let mut patched = plan().items;
    patched.insert(
        3,
        PlanItem::Waypoint {
            waypoint_id: None,
            location: Location::new(-35.3635, 149.1655, 40.0, AltFrame::Relative),
            hold: Duration::ZERO,
            acceptance_radius_m: 2.0,
        },
    );
    let report = link
        .upload_plan_current_first(
            &MissionPlan {
                items: patched.clone(),
                ..plan()
            },
            Some(3),
        )
        .await
        .unwrap();
    assert!(report.verified);
    assert_eq!(v.stored(ListKind::Mission).await.len(), patched.len() + 1);
    assert_eq!(
        v.wire()
            .sent(|m| matches!(m, MavMessage::MISSION_CLEAR_ALL(_))),
        0,
        "ArduPilot refuses MISSION_CLEAR_ALL in AUTO"
    );
    let sc = v
        .wire()
        .command_longs(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT)[0]
        .clone();
    assert_eq!(sc.param1, 4.0, "plan index 3 is wire seq 4");
    let s = v
        .until("flying the patched waypoint", MINUTE, |s| {
            s.mission_current == 4
        })
        .await;
    assert_eq!(s.mode, SimMode::Auto);
    assert!(s.armed);
}

// --- link, telemetry, tlog -------------------------------------------------

#[tokio::test(start_paused = true)]
async fn heartbeat_loss_reports_lost_then_up_again() {
    let cfg = fast(
        Profile::ArduCopter,
        "[link]\noutage = [{ start = \"10s\", duration = \"6s\" }]\n",
    );
    let (link, mut events, v) = start(cfg).await;
    assert!(link.link_state().borrow().up);
    let silent_from = v.booted + Duration::from_secs(10);
    let back_at = v.booted + Duration::from_secs(16);
    loop {
        if let Some(LinkEvent::Lost) = events.recv().await {
            break;
        }
    }
    let lost_after = tokio::time::Instant::now() - silent_from;
    assert!(
        lost_after >= Duration::from_secs(2) && lost_after <= Duration::from_millis(3100),
        "{lost_after:?}"
    );
    assert!(!link.link_state().borrow().up);
    loop {
        if let Some(LinkEvent::Up {
            autopilot, vehicle, ..
        }) = events.recv().await
        {
            assert_eq!(autopilot, AutopilotKind::ArduPilot);
            assert_eq!(vehicle, VehicleClass::Copter);
            break;
        }
    }
    assert!(
        tokio::time::Instant::now() >= back_at,
        "up only once heartbeats return"
    );
    let wire = v.wire();
    let ours = wire
        .up
        .iter()
        .rev()
        .find(|(_, m)| matches!(m, MavMessage::HEARTBEAT(_)))
        .map(|(h, _)| *h)
        .unwrap();
    assert_eq!((ours.system_id, ours.component_id), (1, 191));
    let requested: Vec<f32> = wire
        .command_longs(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
        .iter()
        .map(|c| c.param1)
        .collect();
    assert!(
        requested.contains(&245.0),
        "EXTENDED_SYS_STATE requested: {requested:?}"
    );
    assert!(requested.contains(&33.0));
    assert_eq!(
        wire.acks(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
            .iter()
            .filter(|r| **r != MavResult::MAV_RESULT_ACCEPTED)
            .count(),
        0,
        "ArduCopter streams what was asked for"
    );
}

/// A short fixed-wing mission: take-off, then two waypoints 400 m apart.
fn plane_mission() -> Vec<PlanItem> {
    let wp = |id: u32, lat: f64, lon: f64| PlanItem::Waypoint {
        waypoint_id: Some(id),
        location: Location::new(lat, lon, 60.0, AltFrame::Relative),
        hold: Duration::ZERO,
        acceptance_radius_m: 30.0,
    };
    vec![
        PlanItem::Takeoff { alt_m: 40.0 },
        wp(1, -35.3595, 149.1652),
        wp(2, -35.3595, 149.1696),
    ]
}

#[tokio::test(start_paused = true)]
async fn telemetry_and_events_flow_from_a_flying_plane() {
    // A pilot arms the plane and selects AUTO once the mission is in.
    let cfg = fast(
        Profile::ArduPlane,
        r#"
[[pilot]]
at = "mission_uploaded+3s"
action = "arm"
[[pilot]]
at = "mission_uploaded+4s"
action = "mode"
mode = "AUTO"
"#,
    );
    let (link, mut events, v) = start(cfg).await;
    assert_eq!(
        link.link_state().borrow().vehicle.map(|id| id.vehicle),
        Some(VehicleClass::FixedWing)
    );
    link.upload_mission(&plane_mission()).await.unwrap();
    let mut reached = Vec::new();
    let mut texts = Vec::new();
    while reached.last() != Some(&2) {
        match tokio::time::timeout(Duration::from_secs(300), events.recv()).await {
            Ok(Some(LinkEvent::WaypointReached { plan_index })) => {
                reached.push(plan_index);
                if plan_index == 1 {
                    let t = link.telemetry().borrow().clone();
                    let s = v.sim.snapshot();
                    assert_eq!(t.mode, Some(FlightMode::Auto));
                    assert!(t.armed);
                    let p = t.position.expect("a position");
                    let north_m = (p.lat_deg - s.lat_deg) * 111_000.0;
                    let east_m = (p.lon_deg - s.lon_deg) * 111_000.0 * s.lat_deg.to_radians().cos();
                    assert!(north_m.hypot(east_m) < 40.0, "{p:?} vs {s:?}");
                    assert!((p.alt_rel_m - s.alt_rel_m).abs() < 5.0, "{p:?} vs {s:?}");
                    assert_eq!(
                        t.mission_current,
                        Some(2),
                        "on the way to the second waypoint"
                    );
                }
            }
            Ok(Some(LinkEvent::StatusText { text, .. })) => texts.push(text),
            Ok(Some(_)) => {}
            other => panic!("mission did not progress: reached {reached:?}, {other:?}"),
        }
    }
    assert_eq!(
        reached,
        vec![0, 1, 2],
        "each item once, home offset removed"
    );
    let sent = v.wire().texts();
    assert!(!texts.is_empty());
    for t in &texts {
        assert!(sent.contains(t), "{t:?} is what the vehicle said");
    }
    let (summary, wire) = v.stop().await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let stats = link.stats();
    assert_eq!(
        stats.rx.frames_ok, summary.tx_messages,
        "every frame the vehicle sent was decoded: {stats:?}"
    );
    assert_eq!(stats.rx.frames_ok, wire.lock().unwrap().down.len() as u64);
}

#[tokio::test(start_paused = true)]
async fn px4_repeated_reached_reports_each_item_once() {
    let (link, mut events, v) = start(SimConfig::fast(Profile::Px4Quad)).await;
    v.ready().await;
    let wp = |id: u32, lat: f64| PlanItem::Waypoint {
        waypoint_id: Some(id),
        location: Location::new(lat, 149.16523, 20.0, AltFrame::Relative),
        hold: Duration::ZERO,
        acceptance_radius_m: 2.0,
    };
    let items = vec![
        PlanItem::Takeoff { alt_m: 20.0 },
        wp(1, -35.3628),
        wp(2, -35.3624),
    ];
    link.upload_mission(&items).await.unwrap();
    for intent in [Intent::Arm, Intent::StartMission] {
        assert_eq!(
            link.command(intent).await,
            CommandReply::Accepted,
            "{intent:?}"
        );
    }
    let mut reached = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(180);
    // Past the last item's ten 1 Hz repeats.
    let mut quiet_after = None;
    loop {
        let until = quiet_after.unwrap_or(deadline);
        match tokio::time::timeout_at(until, events.recv()).await {
            Ok(Some(LinkEvent::WaypointReached { plan_index })) => {
                reached.push(plan_index);
                if plan_index == 2 {
                    quiet_after = Some(tokio::time::Instant::now() + Duration::from_secs(12));
                }
            }
            Ok(Some(_)) => {}
            Err(_) if quiet_after.is_some() => break,
            other => panic!("mission did not progress: reached {reached:?}, {other:?}"),
        }
    }
    assert_eq!(
        reached,
        vec![0, 1, 2],
        "each item once, PX4 has no home at seq 0"
    );
    let reports = v
        .wire()
        .received(|m| matches!(m, MavMessage::MISSION_ITEM_REACHED(_)));
    assert!(reports > 6, "PX4 repeated its reports: {reports}");
}

#[tokio::test(start_paused = true)]
async fn tlog_records_frames_in_both_directions() {
    let dir = std::env::temp_dir().join(format!("mxd-link-it-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("flight.tlog");
    let link_cfg = LinkConfig {
        tlog_path: Some(path.clone()),
        ..LinkConfig::default()
    };
    let (link, _events, v) =
        vehicle::start_with(SimConfig::fast(Profile::ArduCopter), link_cfg).await;
    v.ready().await;
    assert_eq!(link.command(Intent::Arm).await, CommandReply::Accepted);
    link.shutdown().await;
    drop(link);
    // The receive loop closes (flush + fsync) the tlog as it stops.
    let mut records = Vec::new();
    for _ in 0..100 {
        tokio::task::yield_now().await;
        records = tlog::read_tlog(&path).unwrap_or_default();
        if records.len() > 4 {
            break;
        }
    }
    let mut ours = Vec::new();
    let mut theirs = Vec::new();
    for r in &records {
        let mut p = frame::FrameParser::new();
        p.push(&r.frame);
        let (h, m) = p.next_frame().unwrap().result.unwrap();
        if h.component_id == 191 {
            ours.push(m)
        } else {
            theirs.push(m)
        }
        assert!(r.unix_us > 1_600_000_000_000_000);
    }
    assert!(
        ours.len() >= 2 && theirs.len() >= 2,
        "ours {}, theirs {}",
        ours.len(),
        theirs.len()
    );
    assert!(ours.iter().any(|m| matches!(m, MavMessage::COMMAND_LONG(c)
        if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)));
    assert!(theirs.iter().any(|m| matches!(m, MavMessage::COMMAND_ACK(a)
        if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
            && a.result == MavResult::MAV_RESULT_ACCEPTED)));
    assert_eq!(ours.len(), v.wire().up.len(), "every frame sent is logged");
    assert!(theirs.len() <= v.wire().down.len());
    std::fs::remove_dir_all(&dir).ok();
}

// --- real sockets -----------------------------------------------------------

/// The vehicle's first three heartbeats arrive damaged: a flipped checksum byte, an unknown
/// message id, and an autopilot type out of range (well-formed, checksum right, undecodable).
const DAMAGED_HEARTBEATS: &str = r#"
[[link.corrupt]]
message = 0
times = 1
how = "crc"
[[link.corrupt]]
message = 0
times = 1
how = "unknown_id"
[[link.corrupt]]
message = 0
times = 1
how = "payload"
byte = 4
value = 200
"#;

/// The simulated vehicle for a socket test: sim time 10 times the wall clock.
fn socket_vehicle(scenario: &str) -> SimConfig {
    let mut cfg = fast(Profile::ArduCopter, scenario);
    cfg.speedup = 10.0;
    cfg
}

async fn wait_up(events: &mut LinkEvents) {
    loop {
        match tokio::time::timeout(Duration::from_secs(5), events.recv()).await {
            Ok(Some(LinkEvent::Up { .. })) => return,
            Ok(Some(_)) => {}
            other => panic!("link did not come up: {other:?}"),
        }
    }
}

fn assert_damage_counted(stats: LinkStats) {
    assert_eq!(stats.rx.bad_crc, 1, "{stats:?}");
    assert_eq!(stats.rx.unknown_id, 1, "{stats:?}");
    assert_eq!(stats.rx.undecodable, 1, "{stats:?}");
}

/// Stops the vehicle, lets its last frames land, and checks that every frame it sent but the
/// three damaged ones was decoded.
async fn assert_rest_decoded(link: &LinkHandle, sim: mxd_sitl::SimHandle) {
    let summary = sim.stop().await.unwrap();
    let mut stats = link.stats();
    for _ in 0..50 {
        if stats.rx.frames_ok + 3 >= summary.tx_messages {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
        stats = link.stats();
    }
    assert_damage_counted(stats);
    assert_eq!(
        stats.rx.frames_ok + 3,
        summary.tx_messages,
        "{stats:?} {summary:?}"
    );
}

#[tokio::test]
async fn udp_bad_frames_are_counted_skipped_and_replies_go_to_the_sender() {
    // Port 0 (any free port) is only for tests; connection strings reject it.
    let spec = ConnectionSpec::UdpIn {
        bind: conn::HostPort::new("127.0.0.1", 0),
    };
    let transport = Transport::open(&spec, ReconnectConfig::default())
        .await
        .unwrap();
    let addr = transport.local_addr().unwrap();
    let (link, mut events) = Link::start(transport, LinkConfig::default()).unwrap();
    let sim = mxd_sitl::spawn(socket_vehicle(DAMAGED_HEARTBEATS), Endpoint::UdpOut(addr))
        .await
        .unwrap();
    wait_up(&mut events).await;
    assert_damage_counted(link.stats());
    // The link answers the address the vehicle sends from: a command goes there and back.
    assert_eq!(link.command(Intent::Land).await, CommandReply::Accepted);
    let mut state = sim.state();
    tokio::time::timeout(
        Duration::from_secs(5),
        state.wait_for(|s| s.mode == SimMode::Land),
    )
    .await
    .unwrap()
    .unwrap();
    assert_rest_decoded(&link, sim).await;
}

#[tokio::test]
async fn tcp_bad_frames_are_counted_and_the_link_keeps_reading() {
    // The stream arrives in 7-byte pieces, to exercise reassembly across reads.
    let scenario = format!("{DAMAGED_HEARTBEATS}\n[link]\nwrite_chunk_bytes = 7\n");
    let sim = mxd_sitl::spawn(
        socket_vehicle(&scenario),
        Endpoint::TcpListen("127.0.0.1:0".parse().unwrap()),
    )
    .await
    .unwrap();
    let spec = ConnectionSpec::parse(&format!("tcp://{}", sim.local_addr())).unwrap();
    let (link, mut events) = Link::connect(&spec, LinkConfig::default()).await.unwrap();
    wait_up(&mut events).await;
    assert_damage_counted(link.stats());
    assert_eq!(link.command(Intent::Land).await, CommandReply::Accepted);
    assert_rest_decoded(&link, sim).await;
}

#[tokio::test]
async fn tcpout_reconnects_after_the_vehicle_drops_it() {
    let sim = mxd_sitl::spawn(
        socket_vehicle("[link]\ndisconnect = [{ at = \"1s\" }]\n"),
        Endpoint::TcpListen("127.0.0.1:0".parse().unwrap()),
    )
    .await
    .unwrap();
    let spec = ConnectionSpec::parse(&format!("tcp://{}", sim.local_addr())).unwrap();
    let cfg = LinkConfig {
        reconnect: ReconnectConfig {
            initial: Duration::from_millis(20),
            ..ReconnectConfig::default()
        },
        ..LinkConfig::default()
    };
    let (link, mut events) = Link::connect(&spec, cfg).await.unwrap();
    wait_up(&mut events).await;
    let mut stats = link.stats();
    for _ in 0..250 {
        if stats.connects >= 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
        stats = link.stats();
    }
    assert!(stats.connects >= 2 && stats.disconnects >= 1, "{stats:?}");
    // Both ways work on the new connection: the command arrives and its answer comes back.
    assert_eq!(link.command(Intent::Land).await, CommandReply::Accepted);
    let mut state = sim.state();
    tokio::time::timeout(
        Duration::from_secs(5),
        state.wait_for(|s| s.mode == SimMode::Land),
    )
    .await
    .unwrap()
    .unwrap();
    sim.stop().await.unwrap();
}

// --- upload timing and cancellation -----------------------------------------

/// A survey of `n` waypoints inside [`plan`]'s fences.
fn long_plan(n: usize) -> MissionPlan {
    let items = (0..n)
        .map(|i| PlanItem::Waypoint {
            waypoint_id: Some(u32::try_from(i).unwrap() + 1),
            location: Location::new(
                -35.3630 - 0.0001 * (i / 10) as f64,
                149.1650 + 0.0001 * (i % 10) as f64,
                40.0,
                AltFrame::Relative,
            ),
            hold: Duration::ZERO,
            acceptance_radius_m: 3.0,
        })
        .collect();
    MissionPlan { items, ..plan() }
}

#[tokio::test(start_paused = true)]
async fn a_fifty_item_upload_through_twenty_percent_loss_fits_its_scaled_timeout() {
    use mxd_core::executor::{ExecutorConfig, LinkQuality, upload_timeout};
    let cfg = ExecutorConfig::default();
    let p = long_plan(50);
    for seed in 1..=5 {
        let mut sim = fast(Profile::ArduCopter, "[link]\nloss_percent = 20.0\n");
        sim.seed = seed;
        let (link, _events, v) = start(sim).await;
        let before = link.stats();
        let t0 = tokio::time::Instant::now();
        let report = link
            .upload_plan(&p)
            .await
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let took = t0.elapsed();
        assert!(report.verified);
        let loss = link.stats().loss_since(&before).expect("enough frames");
        assert!(
            (0.1..0.3).contains(&loss),
            "seed {seed}: measured loss {loss:.2} at 20 %"
        );
        let measured = LinkQuality {
            rtt: Duration::ZERO,
            loss,
        };
        let timeout = upload_timeout(
            cfg.upload_timeout,
            &cfg.upload,
            p.items.len(),
            Some(measured),
        );
        eprintln!(
            "seed {seed}: 50 items through 20 % loss took {took:?} (measured loss {loss:.2}); \
             scaled timeout {timeout:?}, the fixed one was {:?}",
            cfg.upload_timeout
        );
        assert!(took < timeout, "seed {seed}: {took:?} against {timeout:?}");
        let _ = v.stop().await;
    }
}

#[tokio::test(start_paused = true)]
async fn a_cancelled_upload_stops_sending_frames() {
    // Lossy, so the transfer takes a while (about 30 s, as above).
    let (link, _events, v) =
        start(fast(Profile::ArduCopter, "[link]\nloss_percent = 20.0\n")).await;
    let p = long_plan(50);
    let upload = {
        let link = link.clone();
        let p = p.clone();
        tokio::spawn(async move { link.upload_plan(&p).await })
    };
    let items = |v: &vehicle::Vehicle| {
        v.wire()
            .sent(|m| matches!(m, MavMessage::MISSION_ITEM_INT(_)))
    };
    while items(&v) < 10 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    // What the link actor does with the executor's cancel.
    upload.abort();
    assert!(upload.await.unwrap_err().is_cancelled());
    let at_cancel = items(&v);
    let frames_at_cancel = v.wire().sent(|_| true);
    tokio::time::sleep(Duration::from_secs(30)).await;
    assert!(
        items(&v) <= at_cancel + 1,
        "items went on after the cancel: {at_cancel} then {}",
        items(&v)
    );
    let protocol = v.wire().sent(|m| {
        matches!(
            m,
            MavMessage::MISSION_ITEM_INT(_)
                | MavMessage::MISSION_COUNT(_)
                | MavMessage::MISSION_REQUEST_LIST(_)
                | MavMessage::MISSION_REQUEST_INT(_)
        )
    });
    eprintln!(
        "cancelled after {at_cancel} of 50 items; {} frames then, {} after 30 s (heartbeats and \
         stream requests only), {protocol} mission frames in all",
        frames_at_cancel,
        v.wire().sent(|_| true)
    );
    assert!(at_cancel < 50, "cancelled mid-transfer");
    // The link is free for the next upload.
    link.upload_plan(&p).await.unwrap();
    assert_eq!(v.stored(ListKind::Mission).await.len(), 51);
}
