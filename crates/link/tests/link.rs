//! Black-box tests of `mxd-link` through its public API.
//!
//! Index:
//! - commands: accepted, denied with STATUSTEXT reason, silence → resend with
//!   confirmation+1 → TimedOut, IN_PROGRESS extends the wait, PX4 mission
//!   start retried after "no valid mission".
//! - missions: ArduPilot (HOME at 0, MISSION_REQUEST only), PX4 (REQUEST then
//!   REQUEST_INT), out-of-order and duplicate requests, typed NACKs, 20 %
//!   random drop in both directions, set-current offset, in-flight patch,
//!   a lost final ACK confirmed by readback (no second upload), an abandoned
//!   upload leaving the link usable. The upload state machine itself is
//!   tested in `upload_protocol.rs`.
//! - link: up / lost / up events, stream requests, telemetry fold, tlog.
//! - sockets: bad CRC / unknown id / invalid enum counted and skipped over
//!   real UDP and TCP loopback; udpin replies to the last sender; tcpout
//!   reconnects.
//!
//! In-memory tests run under tokio's paused clock (no sleeps); socket tests
//! use real loopback sockets and wait only for events.

mod support;

use std::sync::Arc;
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;
use mxd_core::intent::Intent;
use mxd_core::mission::model::{Fence, FenceKind, FenceShape};
use mxd_core::mission::plan::{MissionPlan, PlanItem, SpeedKind};
use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_core::telemetry::{AutopilotKind, FlightMode};
use mxd_link::frame::encode_frame;
use mxd_link::transport::{ReconnectConfig, Transport, memory_pair};
use mxd_link::*;
use support::{Reply, Style, VehicleConfig};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

async fn start(
    cfg: VehicleConfig,
) -> (LinkHandle, LinkEvents, Arc<std::sync::Mutex<support::Seen>>) {
    start_with(cfg, LinkConfig::default()).await
}

async fn start_with(
    cfg: VehicleConfig,
    link_cfg: LinkConfig,
) -> (LinkHandle, LinkEvents, Arc<std::sync::Mutex<support::Seen>>) {
    let (link, peer) = memory_pair(4096);
    let seen = support::spawn(cfg, peer);
    let (handle, mut events) = Link::connect_memory(link, link_cfg).unwrap();
    loop {
        match tokio::time::timeout(Duration::from_secs(10), events.recv()).await {
            Ok(Some(LinkEvent::Up { .. })) => break,
            Ok(Some(_)) => continue,
            other => panic!("no link up: {other:?}"),
        }
    }
    (handle, events, seen)
}

fn script(f: impl Fn(MavCmd, u32) -> Vec<Reply> + Send + Sync + 'static) -> support::Script {
    Arc::new(f)
}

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
async fn arm_denied_carries_the_prearm_text_and_takeoff_is_accepted() {
    let mut cfg = VehicleConfig::new(Style::ArduPilot);
    cfg.script = script(|cmd, _| match cmd {
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
            vec![
                Reply::Text("PreArm: Need 3D Fix"),
                Reply::Ack(MavResult::MAV_RESULT_FAILED),
            ]
        }
        _ => vec![Reply::Ack(MavResult::MAV_RESULT_ACCEPTED)],
    });
    let (link, _events, seen) = start(cfg).await;
    let r = link.command(Intent::Arm).await;
    assert_eq!(
        r,
        CommandResult::Denied {
            result: CommandDenial::Failed,
            status_text: Some("PreArm: Need 3D Fix".into())
        }
    );
    assert_eq!(
        link.command(Intent::Takeoff { alt_m: 25.0 }).await,
        CommandResult::Accepted
    );
    let seen = seen.lock().unwrap();
    let takeoff = seen
        .command_longs
        .iter()
        .find(|c| c.command == MavCmd::MAV_CMD_NAV_TAKEOFF)
        .unwrap();
    assert_eq!(
        takeoff.param7, 25.0,
        "ArduPilot takeoff altitude is relative"
    );
    assert_eq!((takeoff.target_system, takeoff.target_component), (1, 1));
}

#[tokio::test(start_paused = true)]
async fn silence_resends_with_confirmation_then_times_out() {
    let mut cfg = VehicleConfig::new(Style::ArduPilot);
    cfg.script = script(|_, _| vec![]);
    let (link, _events, seen) = start(cfg).await;
    let t0 = tokio::time::Instant::now();
    assert_eq!(
        link.command(Intent::ReturnToLaunch).await,
        CommandResult::TimedOut
    );
    let waited = t0.elapsed();
    assert!(
        waited >= Duration::from_secs(3) && waited < Duration::from_millis(3200),
        "{waited:?}"
    );
    let confirmations: Vec<u8> = seen
        .lock()
        .unwrap()
        .commands
        .iter()
        .filter(|(c, _)| *c == MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH)
        .map(|(_, n)| *n)
        .collect();
    assert_eq!(confirmations, vec![0, 1, 2]);
}

#[tokio::test(start_paused = true)]
async fn in_progress_extends_the_wait_without_resending() {
    let mut cfg = VehicleConfig::new(Style::ArduPilot);
    cfg.script = script(|_, _| {
        vec![
            Reply::Ack(MavResult::MAV_RESULT_IN_PROGRESS),
            Reply::Delay(Duration::from_millis(2500)),
            Reply::Ack(MavResult::MAV_RESULT_ACCEPTED),
        ]
    });
    let (link, _events, seen) = start(cfg).await;
    assert_eq!(link.command(Intent::Land).await, CommandResult::Accepted);
    let sends = seen
        .lock()
        .unwrap()
        .commands
        .iter()
        .filter(|(c, _)| *c == MavCmd::MAV_CMD_NAV_LAND)
        .count();
    assert_eq!(sends, 1);
}

#[tokio::test(start_paused = true)]
async fn px4_mission_start_denied_right_after_upload_is_retried() {
    let mut cfg = VehicleConfig::new(Style::Px4);
    cfg.script = script(|cmd, attempt| match cmd {
        MavCmd::MAV_CMD_MISSION_START if attempt <= 2 => {
            vec![Reply::Ack(MavResult::MAV_RESULT_DENIED)]
        }
        _ => vec![Reply::Ack(MavResult::MAV_RESULT_ACCEPTED)],
    });
    let (link, _events, seen) = start(cfg).await;
    assert_eq!(
        link.command(Intent::StartMission).await,
        CommandResult::Accepted
    );
    let n = seen
        .lock()
        .unwrap()
        .commands
        .iter()
        .filter(|(c, _)| *c == MavCmd::MAV_CMD_MISSION_START)
        .count();
    assert_eq!(n, 3);
}

#[tokio::test(start_paused = true)]
async fn px4_mode_change_uses_main_and_sub_mode() {
    let (link, _events, seen) = start(VehicleConfig::new(Style::Px4)).await;
    assert_eq!(
        link.command(Intent::SetMode(FlightMode::Rtl)).await,
        CommandResult::Accepted
    );
    let seen = seen.lock().unwrap();
    let c = seen
        .command_longs
        .iter()
        .find(|c| c.command == MavCmd::MAV_CMD_DO_SET_MODE)
        .unwrap();
    assert_eq!((c.param1, c.param2, c.param3), (1.0, 4.0, 5.0));
}

// --- missions ---------------------------------------------------------------

#[tokio::test(start_paused = true)]
async fn ardupilot_upload_puts_home_at_seq_zero_and_download_strips_it() {
    let (link, _events, seen) = start(VehicleConfig::new(Style::ArduPilot)).await;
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
    {
        let seen = seen.lock().unwrap();
        let mission = &seen.lists[&0];
        assert_eq!(mission.len(), 7, "home + 6 items");
        assert_eq!(mission[0].command, MavCmd::MAV_CMD_NAV_WAYPOINT);
        assert_eq!(
            mission[0].x, -353_630_000,
            "no HOME_POSITION yet: first waypoint stands in"
        );
        assert_eq!(mission[1].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
        assert!(
            seen.requests_sent.iter().all(|(_, int)| !int),
            "ArduPilot asks with MISSION_REQUEST only"
        );
        assert_eq!(seen.lists[&1].len(), 5);
        assert_eq!(
            seen.lists[&1][0].command,
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
        );
        assert_eq!(seen.lists[&2][0].command, MavCmd::MAV_CMD_NAV_RALLY_POINT);
    }
    let back = link.download_mission().await.unwrap();
    assert_eq!(back.len(), 6);
    assert_eq!(back[0], PlanItem::Takeoff { alt_m: 30.0 });

    assert_eq!(link.set_current(2).await, CommandResult::Accepted);
    let seen = seen.lock().unwrap();
    let sc = seen
        .command_longs
        .iter()
        .find(|c| c.command == MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT)
        .unwrap();
    assert_eq!(sc.param1, 3.0, "plan index 2 is wire seq 3 on ArduPilot");
}

#[tokio::test(start_paused = true)]
async fn px4_upload_has_no_home_and_answers_both_request_kinds() {
    let (link, _events, seen) = start(VehicleConfig::new(Style::Px4)).await;
    link.upload_plan(&plan()).await.unwrap();
    let seen = seen.lock().unwrap();
    assert_eq!(seen.lists[&0].len(), 6);
    assert_eq!(seen.lists[&0][0].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
    assert_eq!(
        seen.requests_sent[0],
        (0, false),
        "first request is MISSION_REQUEST"
    );
    assert!(seen.requests_sent[1..].iter().any(|(_, int)| *int));
}

#[tokio::test(start_paused = true)]
async fn out_of_order_and_duplicate_requests_are_answered() {
    let mut cfg = VehicleConfig::new(Style::Px4);
    cfg.request_order = Some(vec![0, 3, 1, 1, 2, 5, 4, 4, 3]);
    let (link, _events, seen) = start(cfg).await;
    link.upload_mission(&plan().items).await.unwrap();
    let stored = seen.lock().unwrap().lists[&0].clone();
    assert_eq!(
        stored.iter().map(|i| i.seq).collect::<Vec<_>>(),
        vec![0, 1, 2, 3, 4, 5]
    );
    assert_eq!(stored[3].command, MavCmd::MAV_CMD_NAV_WAYPOINT);
}

#[tokio::test(start_paused = true)]
async fn mission_nacks_are_typed() {
    let cases = [
        (
            MavMissionResult::MAV_MISSION_NO_SPACE,
            MissionAckError::NoSpace,
        ),
        (
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
            MissionAckError::UnsupportedFrame,
        ),
        (
            MavMissionResult::MAV_MISSION_INVALID_PARAM7,
            MissionAckError::InvalidParam { param: 7 },
        ),
        (
            MavMissionResult::MAV_MISSION_DENIED,
            MissionAckError::Denied,
        ),
    ];
    for (wire, code) in cases {
        let mut cfg = VehicleConfig::new(Style::ArduPilot);
        cfg.nack_upload = Some(wire);
        let (link, _events, _seen) = start(cfg).await;
        let err = link.upload_plan(&plan()).await.unwrap_err();
        assert_eq!(
            err,
            UploadError::Transfer(MissionError::Nack {
                kind: MissionKind::Mission,
                code
            })
        );
    }
}

#[tokio::test(start_paused = true)]
async fn upload_survives_twenty_percent_random_drop() {
    for seed in 1..=5 {
        let mut cfg = VehicleConfig::new(Style::ArduPilot);
        cfg.drop_rate = 0.2;
        cfg.seed = seed;
        let (link, _events, seen) = start(cfg).await;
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
            assert!(mission::same_item(a, b), "seed {seed}: {a:?} vs {b:?}");
        }
        assert_eq!(
            seen.lock().unwrap().lists[&1].len(),
            5,
            "seed {seed}: fence intact"
        );
    }
}

#[tokio::test(start_paused = true)]
async fn ardupilot_lost_final_ack_is_confirmed_by_readback_not_a_second_upload() {
    let mut cfg = VehicleConfig::new(Style::ArduPilot);
    cfg.drop_final_acks = 1;
    let (link, _events, seen) = start(cfg).await;
    let t0 = tokio::time::Instant::now();
    link.upload_mission(&plan().items).await.unwrap();
    let took = t0.elapsed();
    let seen = seen.lock().unwrap();
    assert_eq!(
        seen.upload_counts, 1,
        "one MISSION_COUNT: no restarted upload"
    );
    assert_eq!(seen.lists[&0].len(), 7);
    assert!(
        !seen
            .acks_sent
            .contains(&MavMissionResult::MAV_MISSION_ACCEPTED),
        "the only ACCEPTED was dropped: {:?}",
        seen.acks_sent
    );
    assert!(took < Duration::from_secs(2), "{took:?}");
}

#[tokio::test(start_paused = true)]
async fn an_abandoned_upload_leaves_the_link_usable() {
    let cfg = VehicleConfig::new(Style::ArduPilot);
    let ignoring = Arc::clone(&cfg.ignore_uploads);
    *ignoring.lock().unwrap() = true;
    let (link, _events, seen) = start(cfg).await;
    let items = plan().items;
    let cut_short =
        tokio::time::timeout(Duration::from_millis(100), link.upload_mission(&items)).await;
    assert!(cut_short.is_err(), "the vehicle never answered");
    *ignoring.lock().unwrap() = false;
    // Long past the abandoned upload's COUNT resend time: it must be gone.
    tokio::time::sleep(Duration::from_secs(5)).await;
    assert_eq!(
        seen.lock().unwrap().upload_counts,
        1,
        "no resend after abandonment"
    );
    link.upload_mission(&items).await.unwrap();
    let seen = seen.lock().unwrap();
    assert_eq!(seen.upload_counts, 2);
    assert_eq!(seen.lists[&0].len(), 7);
}

#[tokio::test(start_paused = true)]
async fn in_flight_patch_uploads_sets_current_and_verifies_without_clearing() {
    let (link, _events, seen) = start(VehicleConfig::new(Style::ArduPilot)).await;
    link.upload_plan(&plan()).await.unwrap();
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
    let report = link.replace_mission_in_flight(&patched, 3).await.unwrap();
    assert!(report.verified);
    assert_eq!(seen.lock().unwrap().lists[&0].len(), patched.len() + 1);
}

// --- link, telemetry, tlog -------------------------------------------------

#[tokio::test(start_paused = true)]
async fn heartbeat_loss_reports_lost_then_up_again() {
    let cfg = VehicleConfig::new(Style::ArduPilot);
    let beating = Arc::clone(&cfg.send_heartbeats);
    let (link, mut events, seen) = start(cfg).await;
    assert!(link.link_state().borrow().up);
    *beating.lock().unwrap() = false;
    let t0 = tokio::time::Instant::now();
    loop {
        if let Some(LinkEvent::Lost) = events.recv().await {
            break;
        }
    }
    let lost_after = t0.elapsed();
    assert!(
        lost_after >= Duration::from_secs(2) && lost_after <= Duration::from_millis(3100),
        "{lost_after:?}"
    );
    assert!(!link.link_state().borrow().up);
    *beating.lock().unwrap() = true;
    loop {
        if let Some(LinkEvent::Up { autopilot, .. }) = events.recv().await {
            assert_eq!(autopilot, AutopilotKind::ArduPilot);
            break;
        }
    }
    let seen = seen.lock().unwrap();
    let ours = seen.heartbeats_from_link.last().unwrap();
    assert_eq!((ours.system_id, ours.component_id), (1, 191));
    let requested: Vec<f32> = seen
        .command_longs
        .iter()
        .filter(|c| c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
        .map(|c| c.param1)
        .collect();
    assert!(
        requested.contains(&245.0),
        "EXTENDED_SYS_STATE requested: {requested:?}"
    );
    assert!(requested.contains(&33.0));
}

#[tokio::test(start_paused = true)]
async fn telemetry_and_events_flow_from_the_vehicle() {
    let (link, vehicle_side) = memory_pair(1024);
    let (handle, mut events) = Link::connect_memory(link, LinkConfig::default()).unwrap();
    let send = |m: MavMessage| {
        let tx = vehicle_side.tx.clone();
        async move {
            tx.send(encode_frame(
                MavHeader {
                    system_id: 3,
                    component_id: 1,
                    sequence: 0,
                },
                &m,
            ))
            .await
            .unwrap()
        }
    };
    send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 10,
        mavtype: MavType::MAV_TYPE_FIXED_WING,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        ..Default::default()
    }))
    .await;
    assert_eq!(
        events.recv().await,
        Some(LinkEvent::Up {
            autopilot: AutopilotKind::ArduPilot,
            vehicle: VehicleClass::FixedWing,
            sysid: 3
        })
    );
    send(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        lat: 10_000_000,
        relative_alt: 5_000,
        ..Default::default()
    }))
    .await;
    for seq in [1, 1, 2] {
        send(MavMessage::MISSION_ITEM_REACHED(
            MISSION_ITEM_REACHED_DATA { seq },
        ))
        .await;
    }
    send(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity: MavSeverity::MAV_SEVERITY_INFO,
        text: "hello".into(),
        ..Default::default()
    }))
    .await;
    let mut got = Vec::new();
    while got.len() < 3 {
        got.push(events.recv().await.unwrap());
    }
    assert_eq!(
        got,
        vec![
            LinkEvent::WaypointReached { plan_index: 0 },
            LinkEvent::WaypointReached { plan_index: 1 },
            LinkEvent::StatusText {
                severity: Severity::Info,
                text: "hello".into()
            },
        ]
    );
    let t = handle.telemetry().borrow().clone();
    assert_eq!(t.mode, Some(FlightMode::Auto));
    assert_eq!(
        t.position.map(|p| (p.lat_deg, p.alt_rel_m)),
        Some((1.0, 5.0))
    );
    assert_eq!(handle.stats().rx.frames_ok, 6);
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
    let (link, _events, _seen) = start_with(VehicleConfig::new(Style::ArduPilot), link_cfg).await;
    assert_eq!(link.command(Intent::Arm).await, CommandResult::Accepted);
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
    let mut ours = 0;
    let mut theirs = 0;
    for r in &records {
        let mut p = frame::FrameParser::new();
        p.push(&r.frame);
        let (h, _) = p.next_frame().unwrap().result.unwrap();
        if h.component_id == 191 {
            ours += 1
        } else {
            theirs += 1
        }
        assert!(r.unix_us > 1_600_000_000_000_000);
    }
    assert!(ours >= 2 && theirs >= 2, "ours {ours}, theirs {theirs}");
    std::fs::remove_dir_all(&dir).ok();
}

// --- real sockets -----------------------------------------------------------

fn bad_frames() -> Vec<u8> {
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        ..Default::default()
    });
    let good = encode_frame(h, &hb);
    let mut bad_crc = good.clone();
    let n = bad_crc.len();
    bad_crc[n - 2] ^= 0x55;
    let mut unknown = good.clone();
    unknown[8] = 0x7f;
    // SYS_STATUS is fine; EXTENDED_SYS_STATE with landed_state 9 is an invalid enum.
    let mut bad_enum = encode_frame(
        h,
        &MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
            ..Default::default()
        }),
    );
    bad_enum[11] = 9;
    let m = bad_enum.len();
    let crc = mavlink::calculate_crc(
        &bad_enum[1..m - 2],
        <MavMessage as mavlink::Message>::extra_crc(245),
    );
    bad_enum[m - 2..].copy_from_slice(&crc.to_le_bytes());
    let mut out = vec![0x42, 0x00, 0x17];
    for f in [&bad_crc, &unknown, &bad_enum, &good] {
        out.extend_from_slice(f);
    }
    out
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

fn assert_counted(stats: LinkStats) {
    assert_eq!(stats.rx.frames_ok, 1, "{stats:?}");
    assert_eq!(stats.rx.bad_crc, 1, "{stats:?}");
    assert_eq!(stats.rx.unknown_id, 1, "{stats:?}");
    assert_eq!(stats.rx.undecodable, 1, "{stats:?}");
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
    let peer = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    // Datagrams: each bad frame alone, then the good heartbeat.
    let bytes = bad_frames();
    peer.send_to(&bytes, addr).await.unwrap();
    wait_up(&mut events).await;
    assert_counted(link.stats());
    let mut buf = [0u8; 512];
    let (n, _) = tokio::time::timeout(Duration::from_secs(3), peer.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    let mut p = frame::FrameParser::new();
    p.push(&buf[..n]);
    let (h, _) = p.next_frame().unwrap().result.unwrap();
    assert_eq!(h.component_id, 191);
}

#[tokio::test]
async fn tcp_bad_frames_are_counted_and_the_link_keeps_reading() {
    let spec = ConnectionSpec::TcpIn {
        bind: conn::HostPort::new("127.0.0.1", 0),
    };
    let transport = Transport::open(&spec, ReconnectConfig::default())
        .await
        .unwrap();
    let addr = transport.local_addr().unwrap();
    let (link, mut events) = Link::start(transport, LinkConfig::default()).unwrap();
    let mut peer = tokio::net::TcpStream::connect(addr).await.unwrap();
    let bytes = bad_frames();
    // Dribble the stream in small pieces to exercise reassembly.
    for chunk in bytes.chunks(7) {
        peer.write_all(chunk).await.unwrap();
    }
    wait_up(&mut events).await;
    assert_counted(link.stats());
}

#[tokio::test]
async fn tcpout_reconnects_after_the_server_drops_it() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let spec = ConnectionSpec::parse(&format!("tcp://{addr}")).unwrap();
    let cfg = LinkConfig {
        reconnect: ReconnectConfig {
            initial: Duration::from_millis(20),
            ..ReconnectConfig::default()
        },
        ..LinkConfig::default()
    };
    let (link, _events) = Link::connect(&spec, cfg).await.unwrap();
    let (first, _) = listener.accept().await.unwrap();
    drop(first);
    let (mut second, _) = tokio::time::timeout(Duration::from_secs(5), listener.accept())
        .await
        .unwrap()
        .unwrap();
    let mut buf = [0u8; 64];
    let n = tokio::time::timeout(Duration::from_secs(3), second.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert!(n > 0, "our heartbeat arrives on the new connection");
    assert!(link.stats().connects >= 2);
}
