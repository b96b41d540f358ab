//! Multirotor flights: ArduCopter (the shared flight) and PX4.
//!
//! The seed's promise for a healthy multirotor is one exact state sequence,
//! every waypoint in order, and the vehicle back on the ground, disarmed, at
//! the return point; the report folder is what a reviewer opens afterwards.

use mxd_core::executor::Variant;
use mxd_core::health::HealthColor;
use mxd_core::intent::Intent;
use mxd_sitl_runner::sitl::SitlVehicle;

use crate::util::{self, copter_flight};

/// How far from the return point a multirotor may touch down: the plan
/// lands at the return point itself, and the sim's copter drifts by at most
/// its 2 m acceptance radius plus the landing descent.
const COPTER_LANDING_RADIUS_M: f64 = 5.0;

#[test]
fn copter_flies_the_seed_sequence_and_lands_at_the_return_point() {
    let f = copter_flight();
    util::assert_completed(f);
    util::assert_sequence(f, Variant::Multirotor);
    util::assert_landed_disarmed_near_return(f, COPTER_LANDING_RADIUS_M);
}

#[test]
fn copter_flight_needs_no_retry_and_never_goes_red() {
    let f = copter_flight();
    let count = |pick: fn(&Intent) -> bool| f.sent(pick).len();
    assert_eq!(count(|i| matches!(i, Intent::Arm)), 1, "{}", f.describe());
    assert_eq!(
        count(|i| matches!(i, Intent::Takeoff { .. })),
        1,
        "{}",
        f.describe()
    );
    assert_eq!(f.uploads().len(), 1, "{}", f.describe());
    assert_eq!(
        count(|i| matches!(i, Intent::ReturnToLaunch | Intent::Land)),
        0,
        "a clean flight commanded a failsafe\n{}",
        f.describe()
    );
    let red: Vec<_> = f
        .health_changes()
        .into_iter()
        .filter(|(_, color, _)| *color == HealthColor::Red)
        .collect();
    assert!(red.is_empty(), "health went red: {red:?}");
    let metrics = f.result.metrics.as_ref().expect("final metrics");
    assert!(
        metrics.retry_counts.values().all(|&n| n == 0),
        "{metrics:?}"
    );
    assert_eq!(metrics.halted, None);
}

#[test]
fn copter_report_folder_has_every_file() {
    util::assert_report(copter_flight());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_flies_the_seed_sequence_and_lands_at_the_return_point() {
    let f = util::fly(util::options(SitlVehicle::Px4, "px4")).await;
    util::assert_completed(&f);
    util::assert_sequence(&f, Variant::Multirotor);
    util::assert_landed_disarmed_near_return(&f, COPTER_LANDING_RADIUS_M);
    util::assert_report(&f);
}

/// MAVLink 2 signing on the simulated copter, as on real ArduCopter
/// (`ardupilot.rs`): the key is set over the vehicle's USB port, then mxd
/// flies the whole mission with `link.signing_key_file`. Every frame in the
/// tlog, both ways, is signed and mxd refused none; meanwhile a spoofer
/// without the key sends the vehicle an unsigned NAV_LAND ten times a
/// second, and the vehicle ignores every one (the flight keeps its whole
/// sequence and lands at the return point, not where it was).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_flies_a_whole_mission_signed_and_ignores_unsigned_spoofs() {
    use std::time::Duration;

    use mavlink::dialects::ardupilotmega::{COMMAND_LONG_DATA, MavCmd, MavMessage};
    use mxd_sitl::{Endpoint, Profile, SimConfig};

    let (key_file, config) =
        util::signed_copter_config("sim-signing-keys", "mxd sim signing passphrase");

    let mut cfg = SimConfig::new(Profile::ArduCopter);
    cfg.speedup = util::SPEEDUP;
    cfg.boot_unix_us = mxd_link::tlog::unix_now_us();
    let sim = mxd_sitl::spawn(cfg, Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()))
        .await
        .expect("sim spawns");
    let key = mxd_link::signing::SigningKey::load(&key_file).expect("key");
    sim.setup_signing(*key.bytes(), mxd_link::signing::timestamp_now())
        .await;

    let vehicle = sim.local_addr();
    let spoofer = tokio::spawn(async move {
        let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let land = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_NAV_LAND,
            target_system: 1,
            target_component: 1,
            ..COMMAND_LONG_DATA::default()
        });
        for sequence in 0u8.. {
            let mut frame = Vec::new();
            let header = mavlink::MavHeader {
                system_id: 255,
                component_id: 190,
                sequence,
            };
            mavlink::write_v2_msg(&mut frame, header, &land).unwrap();
            let _ = sock.send_to(&frame, vehicle).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });

    let mut opts = util::options(SitlVehicle::Copter, "signing-copter-sim");
    opts.config = Some(config);
    opts.mission = Some(util::root().join("config/missions/copter-survey.json"));
    opts.connect = Some(format!("udpout:{vehicle}"));
    let f = util::fly(opts).await;
    spoofer.abort();
    util::assert_completed(&f);
    util::assert_sequence(&f, Variant::Multirotor);
    util::assert_landed_disarmed_near_return(&f, COPTER_LANDING_RADIUS_M);
    let (ours, vehicle_frames) = util::assert_all_signed(&f);
    assert!(
        ours > 50 && vehicle_frames > 500,
        "{ours} / {vehicle_frames}"
    );
    let summary = sim.stop().await.expect("sim stops");
    assert!(
        summary.refused_frames >= 20,
        "the spoofs reached the vehicle unrefused: {} refused",
        summary.refused_frames
    );
}
