//! Behaviour of the pure simulated vehicle, driven by stepping sim time.
//! Index: arming/readiness, takeoff, mission protocol, AUTO flights (copter,
//! plane, PX4), RTL/LAND, battery, streams, scenario faults.
#![allow(deprecated)]

mod util;

use mavlink::dialects::ardupilotmega::*;
use mxd_sitl::faults::{Direction, LinkFaults};
use mxd_sitl::{FlightMode, LandedState, Profile, Scenario, SimConfig};
use util::*;

const T: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

#[test]
fn copter_refuses_arming_before_ekf_uses_gps_then_accepts() {
    let mut rig = Rig::new(SimConfig::new(Profile::ArduCopter));
    rig.run(30.0);
    assert_eq!(rig.set_mode(4), Some(MavResult::MAV_RESULT_ACCEPTED));
    let out = rig.command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0., 0., 0., 0., 0., 0.],
    );
    let text_pos = out.iter().position(|m| matches!(m, MavMessage::STATUSTEXT(s) if s.text.to_str().unwrap().contains("Need Position Estimate")));
    let ack_pos = out.iter().position(
        |m| matches!(m, MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_FAILED),
    );
    assert!(
        text_pos.is_some() && ack_pos.is_some() && text_pos < ack_pos,
        "{out:?}"
    );
    assert!(!rig.sim.snapshot().armed);
    rig.run(14.0);
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(rig.sim.snapshot().armed);
}

/// SETUP_SIGNING as ArduPilot takes it: refused while armed, with its
/// message; taken disarmed, after which the vehicle signs what it sends;
/// PX4 ignores it.
#[test]
fn setup_signing_is_refused_while_armed_and_taken_disarmed() {
    let setup = |key: u8| {
        MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: 1_000,
            target_system: 1,
            target_component: 1,
            secret_key: [key; 32],
        })
    };
    let mut rig = Rig::fast(Profile::ArduCopter);
    rig.run(5.0);
    assert_eq!(rig.set_mode(4), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_ACCEPTED));
    let out = rig.send(setup(7));
    assert!(
        out.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(s)
            if s.text.to_str().unwrap() == "ERROR: Won't setup signing when armed")),
        "{out:?}"
    );
    assert!(!rig.sim.signing().active());
    assert!(
        rig.command_ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7])
            .is_some()
    );
    assert!(!rig.sim.snapshot().armed);
    rig.send(setup(7));
    assert!(rig.sim.signing().active());
    let mut frame = Vec::new();
    mavlink::write_v2_msg(
        &mut frame,
        mavlink::MavHeader::default(),
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    )
    .unwrap();
    let signed = rig.sim.sign_frame(frame.clone());
    assert_eq!(signed.len(), frame.len() + 13);
    assert_eq!(signed[2] & 1, 1, "the signed flag");

    let mut px4 = Rig::fast(Profile::Px4Quad);
    px4.run(10.0);
    px4.send(setup(7));
    assert!(!px4.sim.signing().active());
}

#[test]
fn plane_ready_at_24_s() {
    let mut rig = Rig::new(SimConfig::new(Profile::ArduPlane));
    rig.run(20.0);
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_FAILED));
    rig.run(5.0);
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_ACCEPTED));
}

#[test]
fn takeoff_refused_unless_armed_in_guided_and_reaches_altitude() {
    let mut rig = Rig::fast(Profile::ArduCopter);
    rig.run(3.0);
    assert_eq!(rig.takeoff(10.0), Some(MavResult::MAV_RESULT_FAILED));
    rig.set_mode(4);
    rig.arm();
    assert_eq!(rig.takeoff(10.0), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(rig.run_until(30.0, |s| s.snapshot().alt_rel_m > 9.7));
    let snap = rig.sim.snapshot();
    assert!(snap.alt_rel_m < 10.5, "overshoot {}", snap.alt_rel_m);
    assert_eq!(snap.landed, LandedState::InAir);
}

#[test]
fn copter_disarms_itself_when_armed_without_takeoff() {
    let mut rig = Rig::fast(Profile::ArduCopter);
    rig.run(3.0);
    rig.set_mode(4);
    rig.arm();
    rig.run(9.0);
    assert!(rig.sim.snapshot().armed);
    rig.run(2.0);
    assert!(!rig.sim.snapshot().armed);
}

#[test]
fn uploaded_home_is_replaced_by_real_home_on_download() {
    let mut rig = Rig::fast(Profile::ArduCopter);
    let items = copter_mission();
    assert_eq!(
        rig.upload(T, &items),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    let down = rig.download(T);
    assert_eq!(down.len(), items.len());
    assert_eq!(down[0].x, mxd_sitl::geo::deg_to_e7(-35.363261));
    assert_eq!(down[0].y, mxd_sitl::geo::deg_to_e7(149.165230));
    assert_eq!(down[2].x, items[2].x);
    assert_eq!(down[3].z, 25.0);
}

#[test]
fn mission_protocol_asks_with_mission_request_and_gives_up_after_8_s() {
    let mut rig = Rig::fast(Profile::ArduCopter);
    let out = rig.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 3,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    assert!(
        matches!(
            out[..],
            [MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq: 0,
                ..
            })]
        ),
        "{out:?}"
    );
    let resent = rig.run(2.5);
    assert_eq!(
        resent
            .iter()
            .filter(|m| matches!(m, MavMessage::MISSION_REQUEST(_)))
            .count(),
        2
    );
    let later = rig.run(6.0);
    let acks: Vec<_> = later
        .iter()
        .filter_map(|m| match m {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        })
        .collect();
    assert_eq!(
        acks,
        vec![MavMissionResult::MAV_MISSION_OPERATION_CANCELLED]
    );
}

#[test]
fn mission_ack_codes() {
    let mut rig = Rig::fast(Profile::ArduCopter);
    let out = rig.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 10000,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    assert!(
        matches!(&out[0], MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_NO_SPACE)
    );
    // Wrong seq: INVALID_SEQUENCE, upload continues.
    rig.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 2,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    let mut bad = wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 10.0);
    bad.seq = 1;
    let out = rig.send(MavMessage::MISSION_ITEM_INT(bad));
    assert!(
        matches!(&out[0], MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)
    );
    // Unknown command: UNSUPPORTED.
    let mut items = copter_mission();
    items[2].command = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
    assert_eq!(
        rig.upload(T, &items),
        MavMissionResult::MAV_MISSION_UNSUPPORTED
    );
    let mut items = copter_mission();
    items[2].frame = MavFrame::MAV_FRAME_LOCAL_NED;
    assert_eq!(
        rig.upload(T, &items),
        MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME
    );
    assert_eq!(rig.upload(T, &[]), MavMissionResult::MAV_MISSION_ACCEPTED);
    // Fence vertex-count mismatch: ERROR.
    let f = MavMissionType::MAV_MISSION_TYPE_FENCE;
    let mut poly: Vec<_> = [(0.0, 0.0), (0.0, 100.0), (100.0, 100.0)]
        .iter()
        .map(|&(n, e)| {
            let mut v = wp(
                MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                n,
                e,
                0.0,
            );
            v.param1 = 4.0;
            v
        })
        .collect();
    assert_eq!(rig.upload(f, &poly), MavMissionResult::MAV_MISSION_ERROR);
    for v in &mut poly {
        v.param1 = 3.0;
    }
    assert_eq!(rig.upload(f, &poly), MavMissionResult::MAV_MISSION_ACCEPTED);
}

#[test]
fn copter_auto_mission_reaches_every_item_in_order_and_hovers() {
    let mut rig = copter_airborne();
    assert_eq!(
        rig.upload(T, &copter_mission()),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    assert_eq!(rig.set_mode(3), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(rig.run_until(300.0, |s| s.snapshot().mission_complete));
    assert_eq!(rig.reached(), vec![1, 2, 3, 4]);
    rig.run(20.0);
    let s = rig.sim.snapshot();
    assert!(
        s.armed && s.mode == FlightMode::Auto && (s.alt_rel_m - 20.0).abs() < 1.0,
        "{s:?}"
    );
    let (n, e) = mxd_sitl::geo::to_local_m(&mxd_sitl::GeoPoint::CMAC, s.lat_deg, s.lon_deg);
    assert!(
        n.abs() < 3.0 && (e - 100.0).abs() < 3.0,
        "hovering at last wp: {n} {e}"
    );
    let currents: Vec<u16> = rig
        .log
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::MISSION_CURRENT(c) => Some(c.seq),
            _ => None,
        })
        .collect();
    // MISSION_CURRENT only moves forward, then reads 0 once ArduCopter's mission is complete.
    let (last, flown) = currents.split_last().unwrap();
    assert_eq!(*last, 0, "{currents:?}");
    assert!(flown.windows(2).all(|w| w[0] <= w[1]), "{currents:?}");
}

#[test]
fn clear_all_refused_in_auto_and_mission_keeps_flying() {
    let mut rig = copter_airborne();
    rig.upload(T, &copter_mission());
    rig.set_mode(3);
    rig.run(5.0);
    let out = rig.send(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
        target_system: 1,
        target_component: 1,
        mission_type: T,
    }));
    assert!(
        matches!(&out[0], MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_ERROR)
    );
    assert!(rig.run_until(300.0, |s| s.snapshot().mission_complete));
    assert_eq!(rig.reached(), vec![1, 2, 3, 4]);
}

#[test]
fn reupload_in_auto_keeps_current_item() {
    let mut rig = copter_airborne();
    rig.upload(T, &copter_mission());
    rig.set_mode(3);
    assert!(rig.run_until(100.0, |s| s.snapshot().mission_current == 3));
    assert_eq!(
        rig.upload(T, &copter_mission()),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    assert_eq!(rig.sim.snapshot().mission_current, 3);
    // MISSION_SET_CURRENT out of range: silently ignored.
    let out = rig.send(MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
        seq: 99,
        target_system: 1,
        target_component: 1,
    }));
    assert!(out.is_empty());
    assert_eq!(
        rig.command_ack(
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            [99.0, 0., 0., 0., 0., 0., 0.]
        ),
        Some(MavResult::MAV_RESULT_DENIED)
    );
    assert_eq!(
        rig.command_ack(
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            [2.0, 0., 0., 0., 0., 0., 0.]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(rig.sim.snapshot().mission_current, 2);
}

#[test]
fn rtl_lands_at_home_and_disarms() {
    let mut rig = copter_airborne();
    rig.upload(T, &copter_mission());
    rig.set_mode(3);
    assert!(rig.run_until(100.0, |s| s.snapshot().mission_current == 3));
    assert_eq!(rig.set_mode(6), Some(MavResult::MAV_RESULT_ACCEPTED));
    let mut max_alt: f64 = 0.0;
    let done = rig.run_until(300.0, |s| {
        max_alt = max_alt.max(s.snapshot().alt_rel_m);
        !s.snapshot().armed
    });
    assert!(done);
    let s = rig.sim.snapshot();
    let (n, e) = mxd_sitl::geo::to_local_m(&mxd_sitl::GeoPoint::CMAC, s.lat_deg, s.lon_deg);
    assert!(
        n.hypot(e) < 2.0 && s.alt_rel_m.abs() < 0.1,
        "{n} {e} {}",
        s.alt_rel_m
    );
    assert!((20.0..26.0).contains(&max_alt), "{max_alt}");
    assert_eq!(s.landed, LandedState::OnGround);
}

/// PX4's RTL goes to a rally point kept in frame GLOBAL_RELATIVE_ALT and
/// lands there; one in frame GLOBAL_RELATIVE_ALT_INT it cannot read
/// ("RTL: unsupported MAV_FRAME"), and the vehicle does not land there.
#[test]
fn px4_rtl_lands_at_a_rally_point_only_in_a_frame_it_reads() {
    for (frame, lands_at_rally) in [
        (MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT, true),
        (MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, false),
    ] {
        let mut rig = Rig::fast(Profile::Px4Quad);
        rig.run(7.0);
        let rally = MISSION_ITEM_INT_DATA {
            frame,
            ..wp(MavCmd::MAV_CMD_NAV_RALLY_POINT, 60.0, -40.0, 20.0)
        };
        let kind = MavMissionType::MAV_MISSION_TYPE_RALLY;
        assert_eq!(
            rig.upload(kind, &[rally]),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        assert_eq!(
            rig.download(kind)[0].frame,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        );
        assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_ACCEPTED));
        assert_eq!(
            rig.takeoff(584.0 + 15.0),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
        assert!(rig.run_until(30.0, |s| s.snapshot().alt_rel_m > 14.5));
        // Out past the rally point, so that it is nearer than home.
        let out = [wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 120.0, -80.0, 15.0)];
        assert_eq!(rig.upload(T, &out), MavMissionResult::MAV_MISSION_ACCEPTED);
        rig.run(1.1);
        assert_eq!(
            rig.command_ack(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
        assert!(rig.run_until(120.0, |s| {
            let p = s.snapshot();
            let (n, e) = mxd_sitl::geo::to_local_m(&mxd_sitl::GeoPoint::CMAC, p.lat_deg, p.lon_deg);
            (n - 120.0).hypot(e + 80.0) < 3.0
        }));
        // AUTO.RTL
        assert_eq!(
            rig.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 4.0, 5.0, 0., 0., 0., 0.]),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
        assert!(rig.run_until(200.0, |s| !s.snapshot().armed), "{frame:?}");
        let s = rig.sim.snapshot();
        let (n, e) = mxd_sitl::geo::to_local_m(&mxd_sitl::GeoPoint::CMAC, s.lat_deg, s.lon_deg);
        let from_rally = (n - 60.0).hypot(e + 40.0);
        let unsupported = rig
            .statustexts()
            .iter()
            .any(|t| t.starts_with("RTL: unsupported MAV_FRAME"));
        if lands_at_rally {
            assert!(
                from_rally < 2.0,
                "{frame:?}: landed {from_rally:.1} m from the rally point"
            );
            assert!(!unsupported, "{frame:?}");
        } else {
            assert!(from_rally > 50.0, "{frame:?}: landed at the rally point");
            assert!(unsupported, "{frame:?}: {:?}", rig.statustexts());
        }
    }
}

#[test]
fn land_mode_descends_and_disarms() {
    let mut rig = copter_airborne();
    assert_eq!(rig.set_mode(9), Some(MavResult::MAV_RESULT_ACCEPTED));
    rig.run(1.0);
    assert_eq!(rig.sim.snapshot().landed, LandedState::Landing);
    assert!(rig.run_until(60.0, |s| !s.snapshot().armed));
}

fn plane_mission(with_landing: bool) -> Vec<MISSION_ITEM_INT_DATA> {
    let mut v = vec![
        home_placeholder(),
        wp(MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 50.0),
        wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 800.0, 0.0, 80.0),
        wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 800.0, 800.0, 80.0),
    ];
    if with_landing {
        v.push(wp(MavCmd::MAV_CMD_DO_LAND_START, 0.0, 0.0, 0.0));
        v.push(wp(MavCmd::MAV_CMD_NAV_WAYPOINT, -600.0, 0.0, 40.0));
        v.push(wp(MavCmd::MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0));
    }
    v
}

#[test]
fn plane_mission_ends_in_rtl_loiter_via_pilot_scenario() {
    let sc = Scenario::from_toml("[[pilot]]\nat = \"mission_uploaded+2s\"\naction = \"arm\"\n[[pilot]]\nat = \"mission_uploaded+3s\"\naction = \"mode\"\nmode = \"AUTO\"\n").unwrap();
    let mut cfg = SimConfig::fast(Profile::ArduPlane);
    cfg.scenario = sc;
    let mut rig = Rig::new(cfg);
    rig.run(3.0);
    assert_eq!(
        rig.upload(T, &plane_mission(false)),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    rig.run(4.0);
    assert_eq!(rig.sim.snapshot().mode, FlightMode::Auto);
    assert!(
        rig.run_until(400.0, |s| s.snapshot().mode == FlightMode::Rtl),
        "{:?}",
        rig.sim.snapshot()
    );
    assert!(
        rig.statustexts()
            .iter()
            .any(|t| t == "Mission complete, changing mode to RTL")
    );
    assert_eq!(rig.reached(), vec![1, 2, 3]);
    rig.run(300.0);
    let s = rig.sim.snapshot();
    let (n, e) = mxd_sitl::geo::to_local_m(&mxd_sitl::GeoPoint::CMAC, s.lat_deg, s.lon_deg);
    assert!(
        s.armed && s.mode == FlightMode::Rtl && s.alt_rel_m > 90.0,
        "{s:?}"
    );
    assert!(
        (n.hypot(e) - 80.0).abs() < 25.0,
        "circling home at r={}",
        n.hypot(e)
    );
}

#[test]
fn plane_landing_sequence_lands_and_disarms() {
    let mut rig = Rig::fast(Profile::ArduPlane);
    rig.run(3.0);
    rig.upload(T, &plane_mission(true));
    // With DO_LAND_START in the mission ArduPlane arms only when RTL_AUTOLAND is set.
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_FAILED));
    assert!(
        rig.statustexts()
            .iter()
            .any(|t| t == "Arm: DO_LAND_START set and RTL_AUTOLAND disabled")
    );
    rig.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 2.0,
        target_system: 1,
        target_component: 1,
        param_id: "RTL_AUTOLAND".into(),
        param_type: MavParamType::MAV_PARAM_TYPE_INT32,
    }));
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(rig.set_mode(10), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(rig.run_until(400.0, |s| s.snapshot().mission_current >= 5));
    assert!(
        rig.run_until(400.0, |s| !s.snapshot().armed),
        "{:?}",
        rig.sim.snapshot()
    );
    let s = rig.sim.snapshot();
    assert_eq!(s.landed, LandedState::OnGround);
    // The approach is reached; ArduPlane's NAV_LAND never reports reached, it stays current.
    assert!(rig.reached().contains(&5));
    assert!(!rig.reached().contains(&6));
    assert_eq!(s.mission_current, 6);
    let (n, e) = mxd_sitl::geo::to_local_m(&mxd_sitl::GeoPoint::CMAC, s.lat_deg, s.lon_deg);
    assert!(
        n.hypot(e) < 400.0,
        "touched down {n:.0} N {e:.0} E of the land point"
    );
}

#[test]
fn battery_drains_per_capacity_formula() {
    let mut rig = copter_airborne();
    let before = rig.sim.snapshot().consumed_mah;
    rig.run(60.0);
    let s = rig.sim.snapshot();
    let drawn = s.consumed_mah - before;
    assert!((drawn - 28.0 * 60.0 / 3.6).abs() < 1.0, "{drawn}");
    let expected = (100.0 * (1.0 - s.consumed_mah / 3300.0)).floor() as u8;
    assert_eq!(s.battery_remaining_pct, expected);
}

#[test]
fn copter_streams_nothing_until_asked_and_honours_intervals() {
    let mut rig = Rig::fast(Profile::ArduCopter);
    let out = rig.run(10.0);
    assert!(
        out.iter().all(|m| matches!(
            m,
            MavMessage::HEARTBEAT(_) | MavMessage::STATUSTEXT(_) | MavMessage::TIMESYNC(_)
        )),
        "{out:?}"
    );
    let hb = out
        .iter()
        .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
        .count();
    assert!((10..=11).contains(&hb), "{hb}");
    assert_eq!(
        rig.command_ack(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [33.0, 200_000.0, 0., 0., 0., 0., 0.]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let out = rig.run(10.0);
    let n = out
        .iter()
        .filter(|m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_)))
        .count();
    assert!((49..=51).contains(&n), "{n}");
    let out = rig.command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [245.0, 0., 0., 0., 0., 0., 0.],
    );
    assert!(
        matches!(
            out[..],
            [
                MavMessage::COMMAND_ACK(_),
                MavMessage::EXTENDED_SYS_STATE(_)
            ]
        ),
        "{out:?}"
    );
}

/// Real ArduCopter 4.7 SITL asked for GLOBAL_POSITION_INT at 10, 50 and
/// 100 Hz on its TCP port delivered exactly that (100, 501 and 1000 in
/// 10 s), each `time_boot_ms` one period after the last, at speed-up 1 and
/// 4 alike (50 a second of its own time, 200 a wall second at 4). The link
/// asks for 50 Hz while armed.
#[test]
fn copter_sends_the_armed_position_rate_one_period_apart_and_goes_back_to_10_hz() {
    let mut rig = Rig::fast(Profile::ArduCopter);
    rig.run(2.0);
    let times = |out: &[MavMessage]| -> Vec<u32> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::GLOBAL_POSITION_INT(p) => Some(p.time_boot_ms),
                _ => None,
            })
            .collect()
    };
    for (interval_us, per_10_s, gap_ms) in [(20_000.0, 500, 20), (100_000.0, 100, 100)] {
        assert_eq!(
            rig.command_ack(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [33.0, interval_us, 0., 0., 0., 0., 0.]
            ),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
        let t = times(&rig.run(10.0));
        assert!(
            (per_10_s - 1..=per_10_s + 1).contains(&t.len()),
            "{} at {interval_us} us",
            t.len()
        );
        assert!(
            t.windows(2).all(|w| w[1] - w[0] == gap_ms),
            "{gap_ms} ms apart: {t:?}"
        );
    }
}

#[test]
fn plane_streams_by_default() {
    let mut rig = Rig::fast(Profile::ArduPlane);
    let out = rig.run(10.0);
    let n = out
        .iter()
        .filter(|m| matches!(m, MavMessage::SYS_STATUS(_)))
        .count();
    assert!((9..=11).contains(&n), "{n}");
}

#[test]
fn a_disarmed_plane_sends_home_every_6_s_besides_its_stream_and_stops_once_armed() {
    let mut rig = Rig::new(SimConfig::new(Profile::ArduPlane));
    rig.run(30.0);
    assert_eq!(
        rig.command_ack(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [242.0, 1_000_000.0, 0., 0., 0., 0., 0.]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let homes = |out: &[MavMessage]| {
        out.iter()
            .filter(|m| matches!(m, MavMessage::HOME_POSITION(_)))
            .count()
    };
    // Live ArduPlane: 60 at 1 Hz and 10 re-sets in a minute.
    let n = homes(&rig.run(60.0));
    assert!((69..=71).contains(&n), "{n}");
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_ACCEPTED));
    let n = homes(&rig.run(30.0));
    assert!((29..=31).contains(&n), "armed, only the stream: {n}");
}

#[test]
fn scenario_rejects_next_two_uploads_then_accepts() {
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    cfg.scenario = Scenario::from_toml("[[mission_reject]]\ntimes = 2\nack = 1\n").unwrap();
    let mut rig = Rig::new(cfg);
    let items = copter_mission();
    assert_eq!(rig.upload(T, &items), MavMissionResult::MAV_MISSION_ERROR);
    assert_eq!(rig.upload(T, &items), MavMissionResult::MAV_MISSION_ERROR);
    assert_eq!(
        rig.download(T).len(),
        0,
        "a rejected upload stores nothing (an empty copter list has no home slot)"
    );
    assert_eq!(
        rig.upload(T, &items),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
}

#[test]
fn scenario_denies_command_n_times() {
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    cfg.scenario =
        Scenario::from_toml("[[deny_command]]\ncommand = 176\ntimes = 1\nresult = \"denied\"\n")
            .unwrap();
    let mut rig = Rig::new(cfg);
    rig.run(3.0);
    assert_eq!(rig.set_mode(4), Some(MavResult::MAV_RESULT_DENIED));
    assert_eq!(rig.set_mode(4), Some(MavResult::MAV_RESULT_ACCEPTED));
}

#[test]
fn scenario_loses_command_acks_but_the_command_acts() {
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    cfg.scenario = Scenario::from_toml("[[command_ack_lost]]\ncommand = 176\ntimes = 1\n").unwrap();
    let mut rig = Rig::new(cfg);
    rig.run(3.0);
    assert_eq!(rig.set_mode(4), None, "the answer is lost");
    assert_eq!(
        rig.sim.snapshot().mode,
        FlightMode::Guided,
        "the command acted"
    );
    assert_eq!(rig.set_mode(5), Some(MavResult::MAV_RESULT_ACCEPTED));
}

#[test]
fn scenario_answers_in_progress_then_the_result_later() {
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    cfg.scenario = Scenario::from_toml(
        "[[command_in_progress]]\ncommand = 176\ntimes = 1\nafter = \"1500ms\"\n",
    )
    .unwrap();
    let mut rig = Rig::new(cfg);
    rig.run(3.0);
    assert_eq!(rig.set_mode(4), Some(MavResult::MAV_RESULT_IN_PROGRESS));
    let early = rig.run(1.4);
    assert_eq!(Rig::ack_of(&early, MavCmd::MAV_CMD_DO_SET_MODE), None);
    assert_eq!(
        rig.sim.snapshot().mode,
        FlightMode::Stabilize,
        "not yet carried out"
    );
    let later = rig.run(0.2);
    assert_eq!(
        Rig::ack_of(&later, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(rig.sim.snapshot().mode, FlightMode::Guided);
    assert_eq!(
        rig.set_mode(5),
        Some(MavResult::MAV_RESULT_ACCEPTED),
        "once only"
    );
}

#[test]
fn scenario_asks_for_items_in_its_own_order() {
    let order = [0u16, 2, 1, 1, 3, 2];
    for profile in [Profile::ArduCopter, Profile::Px4Quad] {
        let mut cfg = SimConfig::fast(profile);
        cfg.scenario =
            Scenario::from_toml(&format!("[[mission_request_order]]\norder = {order:?}\n"))
                .unwrap();
        let mut rig = Rig::new(cfg);
        rig.run(3.0);
        let items: Vec<_> = (0..4)
            .map(|i| {
                wp(
                    MavCmd::MAV_CMD_NAV_WAYPOINT,
                    100.0 * f64::from(i),
                    0.0,
                    20.0,
                )
            })
            .collect();
        let mut out = rig.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 4,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
        let mut asked = Vec::new();
        let ack = loop {
            let next = out.iter().find_map(|m| match m {
                MavMessage::MISSION_REQUEST(r) => Some(r.seq),
                MavMessage::MISSION_REQUEST_INT(r) => Some(r.seq),
                _ => None,
            });
            if let Some(a) = out.iter().find_map(|m| match m {
                MavMessage::MISSION_ACK(a) => Some(a.mavtype),
                _ => None,
            }) {
                break a;
            }
            let seq = next.expect("a request or the ACK");
            asked.push(seq);
            let mut it = items[usize::from(seq)].clone();
            it.seq = seq;
            out = rig.send(MavMessage::MISSION_ITEM_INT(it));
        };
        assert_eq!(ack, MavMissionResult::MAV_MISSION_ACCEPTED, "{profile:?}");
        assert_eq!(asked, order, "{profile:?}");
        let stored = rig.sim.stored(mxd_sitl::mission::ListKind::Mission);
        assert_eq!(
            stored.iter().map(|i| i.x).collect::<Vec<_>>(),
            items.iter().map(|i| i.x).collect::<Vec<_>>(),
            "{profile:?}: each item at its own seq"
        );
        // An upload of another length asks in the usual order.
        let three = rig.upload(MavMissionType::MAV_MISSION_TYPE_MISSION, &items[..3]);
        assert_eq!(three, MavMissionResult::MAV_MISSION_ACCEPTED, "{profile:?}");
    }
}

#[test]
fn scenario_drops_and_damages_frames_of_one_message() {
    let spec = Scenario::from_toml(
        r#"
[[link.drop]]
message = 44
direction = "uplink"
times = 2
[[link.corrupt]]
message = 0
times = 1
how = "crc"
[[link.corrupt]]
message = 0
times = 1
how = "payload"
byte = 4
value = 200
"#,
    )
    .unwrap()
    .link;
    let mut f = LinkFaults::new(&spec, 1);
    let drops: Vec<bool> = [44, 0, 44, 44]
        .iter()
        .map(|id| f.drops(Direction::Uplink, 1.0, *id))
        .collect();
    assert_eq!(drops, [true, false, true, false]);
    assert!(!f.drops(Direction::Downlink, 1.0, 44), "uplink only");

    let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavlink_version: 3,
        ..Default::default()
    });
    let header = mavlink::MavHeader::default();
    let decode = |frame: &[u8]| mavlink::MavlinkReader::new(frame).read_any_message::<MavMessage>();
    let mut frames = Vec::new();
    for _ in 0..3 {
        let mut buf = Vec::new();
        mavlink::write_v2_msg(&mut buf, header, &heartbeat).unwrap();
        f.corrupt(0, &mut buf);
        frames.push(buf);
    }
    assert!(decode(&frames[0]).is_err(), "bad checksum");
    let payload = decode(&frames[1]);
    assert!(
        payload.is_err(),
        "valid checksum, type 200 out of range: {payload:?}"
    );
    assert!(
        matches!(decode(&frames[2]), Ok((_, MavMessage::HEARTBEAT(_)))),
        "only once each"
    );
}

#[test]
fn packet_loss_is_deterministic_per_seed() {
    let spec = mxd_sitl::scenario::LinkFaultSpec {
        loss_percent: 30.0,
        ..Default::default()
    };
    let pattern = |seed| {
        let mut f = LinkFaults::new(&spec, seed);
        (0..500)
            .map(|i| f.drops(Direction::Uplink, f64::from(i), 0))
            .collect::<Vec<_>>()
    };
    assert_eq!(pattern(7), pattern(7));
    assert_ne!(pattern(7), pattern(8));
    let lost = pattern(7).iter().filter(|&&d| d).count();
    assert!((100..200).contains(&lost), "{lost}");
}

fn set_param(rig: &mut Rig, name: &str, value: f32) -> Option<f32> {
    rig.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_INT32,
    }))
    .into_iter()
    .find_map(|m| match m {
        MavMessage::PARAM_VALUE(v) if v.param_id.to_str().ok() == Some(name) => Some(v.param_value),
        _ => None,
    })
}

/// Pushed 300 m north through a fence circle of 200 m round home: what
/// the vehicle's own fence does with `params` set (PX4's integers go
/// bytewise, as real PX4 takes them).
fn pushed_out_with(profile: Profile, params: &[(&str, f32)]) -> (FlightMode, f64, f64) {
    let mut cfg = SimConfig::fast(profile);
    let (lat, lon) = mxd_sitl::geo::to_global_deg(&mxd_sitl::GeoPoint::CMAC, 300.0, 0.0);
    cfg.scenario = Scenario::from_toml(&format!(
        "[[push]]\nat = \"25s\"\nlat = {lat}\nlon = {lon}\nspeed_m_s = 5.0\n"
    ))
    .unwrap();
    let mut rig = Rig::new(cfg);
    rig.run(3.0);
    for (name, value) in params {
        let encoded = if profile == Profile::Px4Quad {
            f32::from_bits(*value as i32 as u32)
        } else {
            *value
        };
        let echoed = set_param(&mut rig, name, encoded);
        assert_eq!(echoed, Some(encoded), "{name} echoed as sent");
    }
    let mut circle = wp(MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0.0, 0.0, 0.0);
    circle.param1 = 200.0;
    assert_eq!(
        rig.upload(MavMissionType::MAV_MISSION_TYPE_FENCE, &[circle]),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    if profile == Profile::Px4Quad {
        // PX4 takes the take-off altitude as AMSL.
        rig.arm();
        rig.takeoff(584.0 + 10.0);
    } else {
        rig.set_mode(4);
        rig.arm();
        rig.takeoff(10.0);
    }
    let mut furthest: f64 = 0.0;
    for _ in 0..150 {
        rig.run(1.0);
        let snap = rig.sim.snapshot();
        let (n, e) =
            mxd_sitl::geo::to_local_m(&mxd_sitl::GeoPoint::CMAC, snap.lat_deg, snap.lon_deg);
        furthest = furthest.max(n.hypot(e));
    }
    let snap = rig.sim.snapshot();
    let (n, e) = mxd_sitl::geo::to_local_m(&mxd_sitl::GeoPoint::CMAC, snap.lat_deg, snap.lon_deg);
    (snap.mode, furthest, n.hypot(e))
}

#[test]
fn the_autopilots_own_fence_acts_as_its_parameters_say() {
    // ArduCopter as mxd's backup fence sets it: RTL once out of the fence.
    let (mode, furthest, _) = pushed_out_with(
        Profile::ArduCopter,
        &[
            ("FENCE_ENABLE", 1.0),
            ("FENCE_TYPE", 4.0),
            ("FENCE_ACTION", 1.0),
        ],
    );
    assert_eq!(mode, FlightMode::Rtl);
    assert!(furthest > 200.0, "{furthest:.0} m from home");
    // FENCE_ENABLE 0 (real ArduCopter's boot value), or FENCE_TYPE
    // without the polygon bit: the uploaded fences do nothing.
    for params in [
        &[("FENCE_ENABLE", 0.0)][..],
        &[("FENCE_ENABLE", 1.0), ("FENCE_TYPE", 3.0)][..],
    ] {
        let (mode, _, _) = pushed_out_with(Profile::ArduCopter, params);
        assert_ne!(mode, FlightMode::Rtl, "{params:?}");
    }
    // PX4: GF_ACTION 3 returns, its default 2 holds.
    let (mode, _, _) = pushed_out_with(Profile::Px4Quad, &[("GF_ACTION", 3.0)]);
    assert_eq!(mode, FlightMode::Rtl);
    let (mode, _, _) = pushed_out_with(Profile::Px4Quad, &[]);
    assert_eq!(mode, FlightMode::Loiter);
}

#[test]
fn fence_refuses_reposition_outside_and_breach_triggers_rtl() {
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    let (lat, lon) = mxd_sitl::geo::to_global_deg(&mxd_sitl::GeoPoint::CMAC, 0.0, 300.0);
    cfg.scenario = Scenario::from_toml(&format!(
        "[[push]]\nat = \"40s\"\nlat = {lat}\nlon = {lon}\nspeed_m_s = 5.0\n"
    ))
    .unwrap();
    let mut rig = Rig::new(cfg);
    rig.run(3.0);
    // The uploaded fence acts with FENCE_ENABLE 1 (FENCE_TYPE 7 includes
    // the polygon bit).
    set_param(&mut rig, "FENCE_ENABLE", 1.0);
    let mut circle = wp(MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 0.0, 300.0, 0.0);
    circle.param1 = 50.0;
    assert_eq!(
        rig.upload(MavMissionType::MAV_MISSION_TYPE_FENCE, &[circle]),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    rig.set_mode(4);
    rig.arm();
    rig.takeoff(10.0);
    rig.run(15.0);
    let out = rig.send(MavMessage::COMMAND_INT(COMMAND_INT_DATA {
        param1: -1.0,
        x: mxd_sitl::geo::deg_to_e7(lat),
        y: mxd_sitl::geo::deg_to_e7(lon),
        z: 10.0,
        command: MavCmd::MAV_CMD_DO_REPOSITION,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        ..Default::default()
    }));
    assert_eq!(
        Rig::ack_of(&out, MavCmd::MAV_CMD_DO_REPOSITION),
        Some(MavResult::MAV_RESULT_FAILED)
    );
    assert!(rig.run_until(120.0, |s| s.snapshot().mode == FlightMode::Rtl));
    assert!(rig.statustexts().iter().any(|t| t.contains("Fence")));
}

#[test]
fn px4_modes_takeoff_amsl_and_mission_start_denied_then_accepted() {
    let mut rig = Rig::fast(Profile::Px4Quad);
    let hb = rig
        .run(3.0)
        .into_iter()
        .find_map(|m| match m {
            MavMessage::HEARTBEAT(h) => Some(h),
            _ => None,
        })
        .unwrap();
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(hb.custom_mode, 0x0304_0000);
    assert_eq!(hb.base_mode.bits(), 0x1d);
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(
        rig.takeoff(584.0 + 15.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(rig.sim.snapshot().custom_mode, 0x0204_0000);
    assert!(rig.run_until(30.0, |s| s.snapshot().custom_mode == 0x0304_0000));
    assert!((rig.sim.snapshot().alt_rel_m - 15.0).abs() < 0.5);
    // PX4: no home item; it asks with MISSION_REQUEST_INT (the form the peer last used).
    let items = [
        wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 50.0, 0.0, 15.0),
        wp(MavCmd::MAV_CMD_NAV_WAYPOINT, 50.0, 50.0, 15.0),
    ];
    let out = rig.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 2,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    assert!(matches!(out[..], [MavMessage::MISSION_REQUEST_INT(_)]));
    let mut i0 = items[0].clone();
    i0.seq = 0;
    let out = rig.send(MavMessage::MISSION_ITEM_INT(i0));
    assert!(
        matches!(
            out[..],
            [MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: 1,
                ..
            })]
        ),
        "{out:?}"
    );
    let mut i1 = items[1].clone();
    i1.seq = 1;
    let out = rig.send(MavMessage::MISSION_ITEM_INT(i1));
    assert!(
        matches!(&out[0], MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)
    );
    assert_eq!(
        rig.command_ack(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
        Some(MavResult::MAV_RESULT_DENIED)
    );
    rig.run(1.1);
    assert_eq!(
        rig.command_ack(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(rig.sim.snapshot().custom_mode, 0x0404_0000);
    assert!(rig.run_until(120.0, |s| s.snapshot().custom_mode == 0x0304_0000));
    rig.run(3.5);
    // PX4 repeats each REACHED at 1 Hz (up to ten times).
    let reached = rig.reached();
    let mut distinct = reached.clone();
    distinct.dedup();
    assert_eq!(distinct, [0, 1], "{reached:?}");
    assert!(reached.len() >= 4, "{reached:?}");
    // PX4's STATUSTEXTs end with a tab.
    assert!(rig.statustexts().iter().all(|t| t.ends_with('\t')));
    // AUTO.LAND lands and disarms.
    assert_eq!(
        rig.command_ack(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 4.0, 6.0, 0., 0., 0., 0.]),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert!(rig.run_until(120.0, |s| !s.snapshot().armed));
}

#[test]
fn same_seed_same_flight() {
    let fly = || {
        let mut rig = copter_airborne();
        rig.upload(T, &copter_mission());
        rig.set_mode(3);
        rig.run(60.0);
        rig.sim.snapshot()
    };
    assert_eq!(fly(), fly());
}

/// Throughput of the pure sim: `cargo test -p mxd-sitl --release --test vehicle -- --ignored --nocapture`.
#[test]
#[ignore = "benchmark"]
fn bench_copter_mission_sim_seconds_per_wall_second() {
    let wall = std::time::Instant::now();
    let mut rig = copter_airborne();
    rig.upload(T, &copter_mission());
    rig.command(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [33.0, 100_000.0, 0., 0., 0., 0., 0.],
    );
    rig.set_mode(3);
    assert!(rig.run_until(300.0, |s| s.snapshot().mission_complete));
    rig.set_mode(6);
    assert!(rig.run_until(300.0, |s| !s.snapshot().armed));
    let sim_s = rig.sim.time_s();
    let wall_s = wall.elapsed().as_secs_f64();
    println!(
        "copter mission: {sim_s:.0} sim-s in {wall_s:.3} wall-s = {:.0}x",
        sim_s / wall_s
    );
}

#[test]
fn checked_in_scenarios_parse() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        Scenario::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
        n += 1;
    }
    assert!(n >= 2);
}

#[test]
fn a_commanded_mode_ends_a_push_and_rtl_triggers_the_pilot() {
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    let (lat, lon) = mxd_sitl::geo::to_global_deg(&mxd_sitl::GeoPoint::CMAC, 300.0, 0.0);
    cfg.scenario = Scenario::from_toml(&format!(
        "[[push]]\nat = \"20s\"\nlat = {lat}\nlon = {lon}\nspeed_m_s = 5.0\n\
         [[pilot]]\nat = \"rtl+3s\"\naction = \"mode\"\nmode = \"LOITER\"\n"
    ))
    .unwrap();
    let mut rig = Rig::new(cfg);
    rig.run(3.0);
    rig.set_mode(4);
    rig.arm();
    rig.takeoff(10.0);
    assert!(rig.run_until(40.0, |s| s.snapshot().time_s >= 25.0));
    let dragged = rig.sim.snapshot();
    assert!(dragged.ground_speed_m_s > 4.0, "{dragged:?}");
    // mxd's RTL, as a ground station's command: the drag ends, the RTL flies.
    assert_eq!(rig.set_mode(6), Some(MavResult::MAV_RESULT_ACCEPTED));
    rig.run(2.0);
    let returning = rig.sim.snapshot();
    assert_eq!(returning.mode, FlightMode::Rtl);
    // Stopping from 5 m/s takes it 5 m on; dragged, it would go 10.
    let north_m = (returning.lat_deg - dragged.lat_deg) * 111_320.0;
    assert!(north_m < 7.5, "dragged on {north_m:.1} m north in 2 s");
    rig.run(1.5);
    assert_eq!(
        rig.sim.snapshot().mode,
        FlightMode::Loiter,
        "the pilot, 3 s after the RTL"
    );
}
