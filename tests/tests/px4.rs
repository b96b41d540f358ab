//! Whole flights against real PX4 SITL (SIH quadrotor, from
//! `../shared/autopilots/px4`), each flown on the simulated vehicle's PX4
//! profile too and held to the same judgement and state timeline.
//!
//! Built only with `--features real-autopilots` (`just test-px4`); fails,
//! never skips, when the binary is missing. The index:

/// The sim harness: runner options, the wall bound, the assertions.
mod util;

/// Starting, numbering and killing real SITL; the ground station.
mod autopilots;

/// Scenarios flown on every peer.
mod scenarios;

/// The judgements shared by every peer.
mod judge;

/// Seeded chaos: the draw, and its real-autopilot leg.
mod chaos;
mod chaos_real;

use std::time::Duration;

use mxd_core::executor::Variant;
use mxd_core::position::LatLon;
use mxd_core::telemetry::{AutopilotKind, FlightMode};
use mxd_sitl_runner::sitl::SitlVehicle;

use autopilots::{RealVehicle, SPEEDUP};
use scenarios::{Peer, PushOut, Scenario, Takeover, fly_on};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_full_mission() {
    let s = Scenario::new("full", SitlVehicle::Px4);
    let (sim, real) = tokio::join!(
        fly_on(&s, Peer::Sim),
        fly_on(&s, Peer::Real(RealVehicle::Px4))
    );
    for f in [&sim, &real] {
        judge::full_mission(f, Variant::Multirotor, judge::COPTER_LANDING_RADIUS_M);
    }
    judge::same_timeline(&sim, &real);
}

/// A QGC plan for PX4 with an inclusion fence, a rally point, five
/// waypoints and a final RETURN_TO_LAUNCH
/// (`tests/fixtures/missions/qgc-px4-rally-rtl.plan`): at the RTL item PX4
/// is nearer the rally point than home, so it returns there and lands, and
/// never leaves the fence. (Uploaded in frame 6, PX4's RTL could not read
/// the rally point and flew 1289 m outside the fence.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_px4_mission_ending_in_rtl_with_a_rally_point_lands_at_it_inside_the_fence() {
    use mavlink::dialects::ardupilotmega::MavMessage;
    use mxd_core::geofence::FenceSet;
    use mxd_core::position::LatLon;

    let mut s = Scenario::new("rally-rtl", SitlVehicle::Px4);
    s.mission = Some(util::fixture("missions/qgc-px4-rally-rtl.plan"));
    let (sim, real) = tokio::join!(
        fly_on(&s, Peer::Sim),
        fly_on(&s, Peer::Real(RealVehicle::Px4))
    );
    let rally = LatLon::new(-35.3622, 149.1678);
    for f in [&sim, &real] {
        let mission = f.mission();
        assert!(
            mission.return_point.lat_lon().distance_m(&rally) < 0.5,
            "the plan's rally point is its return point"
        );
        // Lands at the rally point (the plan's return point), DONE.
        util::flew_the_plan(f, Variant::Multirotor, judge::COPTER_LANDING_RADIUS_M);
        let log = util::tlog(f);
        assert!(
            !log.iter()
                .any(|l| matches!(&l.msg, MavMessage::STATUSTEXT(t)
                if t.text.to_str().unwrap_or("").contains("unsupported MAV_FRAME"))),
            "PX4 could not read the rally point\n{}",
            f.describe()
        );
        let fences = FenceSet::new(&mission.fences);
        let outside = log
            .iter()
            .filter_map(|l| match &l.msg {
                MavMessage::GLOBAL_POSITION_INT(p) if l.compid == 1 && p.lat != 0 => {
                    Some(LatLon::new(f64::from(p.lat) / 1e7, f64::from(p.lon) / 1e7))
                }
                _ => None,
            })
            .find(|p| fences.check_point(*p).is_err());
        assert_eq!(outside, None, "left the fence\n{}", f.describe());
    }
    judge::same_timeline(&sim, &real);
}

/// The pass-through kinds PX4 takes, DO items among them as QGC (frame 2)
/// and Mission Planner (frames 0 and 3) give them, uploaded on their own:
/// mxd sends every item without a stored position in frame MISSION (PX4
/// refuses a DO item in a global frame), and the read-back must be what the
/// storage model (`stored.rs`) says PX4 keeps, on the simulated vehicle and
/// on real PX4 alike.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_pass_through_kind_px4_takes_is_stored_as_the_storage_model_says() {
    use std::time::Duration;

    use mxd_core::mission::PlanItem;
    use mxd_core::mission::item::MissionItem;
    use mxd_core::position::LatLon;
    use mxd_link::{ConnectionSpec, Link, LinkConfig};
    use mxd_sitl::{Endpoint, Profile, SimConfig};

    let home = LatLon::new(-35.363261, 149.16523);
    let near = home.destination(0.0, 80.0);
    let located = |command: u16, p: [f64; 4], alt: f64| MissionItem {
        command,
        frame: 3,
        params: [p[0], p[1], p[2], p[3], near.lat_deg, near.lon_deg, alt],
        autocontinue: true,
    };
    let plain = |command: u16, frame: u8, p: [f64; 7]| MissionItem {
        command,
        frame,
        params: p,
        autocontinue: true,
    };
    let items = vec![
        located(16, [0.0, 0.0, 0.0, 0.0], 30.0),
        plain(178, 2, [1.0, 7.5, 40.7, 0.0, 0.0, 0.0, 0.0]),
        plain(178, 0, [1.0, 15.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        plain(178, 3, [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        located(19, [5.0, 0.0, 0.0, 0.0], 30.0),
        located(195, [1.0, 2.0, 3.0, 4.0], 5.0),
        plain(197, 2, [0.0; 7]),
        plain(205, 2, [-45.5, 10.25, 90.75, 3.0, 0.0, 0.0, 2.0]),
        plain(1000, 2, [-30.5, 45.25, 1.5, 2.5, 0.0, 0.0, 0.0]),
        plain(206, 2, [25.5, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
        plain(203, 2, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.0]),
        plain(2000, 2, [0.0, 2.5, 5.0, 0.0, 0.0, 0.0, 0.0]),
        plain(2001, 2, [0.0; 7]),
        plain(2500, 2, [0.0; 7]),
        plain(2501, 2, [0.0; 7]),
        plain(112, 0, [3.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        plain(114, 3, [20.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        plain(93, 2, [5.0, -1.0, -1.0, -1.0, 0.0, 0.0, 0.0]),
        plain(189, 3, [0.0; 7]),
        located(21, [0.0; 4], 0.0),
    ];
    let plan = mxd_core::mission::MissionPlan {
        items: items
            .into_iter()
            .map(|item| PlanItem::Planned {
                waypoint_id: None,
                item,
            })
            .collect(),
        fences: Vec::new(),
        rally: Vec::new(),
    };
    let upload = |connection: String, who: String| {
        let plan = plan.clone();
        async move {
            let spec = ConnectionSpec::parse(&connection).expect("spec");
            let (link, _events) = Link::connect(&spec, LinkConfig::default())
                .await
                .expect("link opens");
            let exchange = async {
                link.link_state()
                    .wait_for(|s| s.up)
                    .await
                    .expect("link state");
                link.telemetry()
                    .wait_for(|t| t.position.is_some())
                    .await
                    .expect("telemetry");
                link.upload_plan(&plan).await
            };
            let report = tokio::time::timeout(Duration::from_secs(120), exchange)
                .await
                .unwrap_or_else(|_| panic!("{who}: no upload within 120 s"));
            link.shutdown().await;
            let report = report.unwrap_or_else(|e| panic!("{who}: {e}"));
            assert!(report.verified, "{who}");
        }
    };
    let sim = mxd_sitl::spawn(
        SimConfig::fast(Profile::Px4Quad),
        Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()),
    )
    .await
    .expect("sim spawns");
    let sitl = autopilots::RealSitl::start(RealVehicle::Px4, autopilots::SPEEDUP);
    tokio::join!(
        upload(
            format!("udpout:{}", sim.local_addr()),
            "sim PX4".to_string()
        ),
        upload(sitl.connection(), "real PX4".to_string()),
    );
    sim.stop().await.expect("sim stops");
    drop(sitl);
}

/// A QGC plan whose landing is planned "here" (null latitude and
/// longitude), fenced: PX4 reads a position of 0, 0 as null island (it
/// refused the mission, "Geofence violation for waypoint 7"), so mxd sends
/// the position before the landing, and PX4 lands there
/// (`tests/fixtures/missions/qgc-px4-land-here.plan`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_px4_landing_planned_here_lands_at_the_last_waypoint() {
    use mxd_core::position::LatLon;

    let mut s = Scenario::new("land-here", SitlVehicle::Px4);
    s.mission = Some(util::fixture("missions/qgc-px4-land-here.plan"));
    let (sim, real) = tokio::join!(
        fly_on(&s, Peer::Sim),
        fly_on(&s, Peer::Real(RealVehicle::Px4))
    );
    let last_waypoint = LatLon::new(-35.3618, 149.1686);
    for f in [&sim, &real] {
        util::assert_completed(f);
        util::assert_landed_disarmed_near(f, last_waypoint, judge::COPTER_LANDING_RADIUS_M);
    }
    judge::same_timeline(&sim, &real);
}

/// Two chaos seeds on real PX4 SIH (`MXD_CHAOS_REAL_SEEDS`, default 1-2),
/// each held to every safety rule.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn chaos_seeds_on_real_px4_keep_every_safety_rule() {
    let seeds = chaos::seeds_from("MXD_CHAOS_REAL_SEEDS", "1-2");
    chaos_real::fly_real_seeds(RealVehicle::Px4, SitlVehicle::Px4, &seeds).await;
}

/// Pushed out of the fence by a second ground station (PX4's own fence set
/// to warn, GF_ACTION 1, so only mxd acts), mxd's RTL obeyed, then that
/// station selects HOLD for 10 s of wall time: mxd says so once by name and
/// commands nothing over it, and the station lands the vehicle.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_taken_over_in_hold_after_a_breach_is_left_to_the_pilot() {
    let mut s = Scenario::new("takeover", SitlVehicle::Px4);
    s.sim_scenario = Some(util::scenario("test_push_out_takeover.toml"));
    s.sim_speedup = Some(SPEEDUP);
    s.vehicle_params = vec![("GF_ACTION".to_string(), 1.0)];
    // PX4 takes DO_REPOSITION's altitude as AMSL whatever COMMAND_INT's
    // frame says (its receiver copies z and drops the frame): home is at
    // 584 m, so 30 m above it. The link sends it relative, as ArduPilot
    // reads it.
    s.push_out = Some(PushOut {
        when_current: 2,
        to: LatLon::new(-35.35957, 149.16688),
        alt_rel_m: 584.0 + 30.0,
    });
    s.takeover = Some(Takeover {
        mode: FlightMode::Loiter,
        hold: Duration::from_secs(10),
    });
    let (sim, real) = tokio::join!(
        fly_on(&s, Peer::Sim),
        fly_on(&s, Peer::Real(RealVehicle::Px4))
    );
    let held = Duration::from_secs(9);
    for f in [&sim, &real] {
        judge::takeover_left_alone(f, AutopilotKind::Px4, "HOLD", held);
    }
    judge::same_timeline(&sim, &real);
}
