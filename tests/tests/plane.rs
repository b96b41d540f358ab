//! The fixed-wing flight: ArduPlane with the runner's default pilot scenario
//! (`sitl/scenarios/plane_wait_auto.toml`: the pilot arms and switches to
//! AUTO after the upload).
//!
//! A plane is armed by its pilot, not by us, so the executor uploads before
//! anyone arms, waits in WAIT_AUTO for the pilot's AUTO, and never sends an
//! arm command of its own.

use mxd_core::executor::Variant;
use mxd_core::intent::Intent;
use mxd_sitl_runner::sitl::SitlVehicle;

use crate::util;

/// The plan ends with a NAV_LAND on the ground at the return point; a plane
/// touches down on its glide slope and rolls out, so it stops short of or
/// past the point (the simulated plane: 8 m on the windy survey).
const PLANE_LANDING_RADIUS_M: f64 = 50.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plane_waits_for_auto_flies_the_seed_sequence_and_lands() {
    let f = util::fly(util::options(SitlVehicle::Plane, "plane")).await;
    util::assert_completed(&f);
    util::assert_sequence(&f, Variant::FixedWing);
    util::assert_landed_disarmed_near_return(&f, PLANE_LANDING_RADIUS_M);
    util::assert_report(&f);
    assert!(
        f.sent(|i| matches!(i, Intent::Arm)).is_empty(),
        "the executor armed a plane itself\n{}",
        f.describe()
    );
    assert_eq!(f.uploads().len(), 1, "{}", f.describe());
}

/// The heading of the last leg of the landing the first upload carried:
/// from the waypoint before NAV_LAND to it.
fn uploaded_final_heading(f: &util::Flown) -> (usize, f64) {
    use mxd_core::executor::{Command, Output};
    use mxd_core::mission::PlanItem;
    let uploads = f.commands_where(|c| matches!(c, Output::Command(Command::UploadMission { .. })));
    let Some((_, Output::Command(Command::UploadMission { plan, .. }))) = uploads.first() else {
        panic!("no upload\n{}", f.describe());
    };
    let start = plan.items.iter().position(PlanItem::is_land_start).unwrap();
    let n = plan.items.len();
    let (PlanItem::Waypoint { location: a, .. }, PlanItem::Land { location: t }) =
        (&plan.items[n - 2], &plan.items[n - 1])
    else {
        panic!("{:?}", &plan.items[start..]);
    };
    (n - 2 - start, a.lat_lon().bearing_deg(&t.lat_lon()))
}

/// A forecast of 6 m/s from 056° (`sitl-plane-wind.toml`; the simulator
/// blows the same) is a tailwind on the plane survey's last leg home: the
/// landing is uploaded turned into it (a pattern: the route comes home
/// downwind), and flown without a second upload.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plane_lands_into_the_forecast_wind() {
    let mut opts = util::options(SitlVehicle::Plane, "plane-forecast-wind");
    opts.config = Some(util::fixture("sitl-plane-wind.toml"));
    opts.vehicle_params.extend([
        ("SIM_WIND_SPD".to_string(), 6.0),
        ("SIM_WIND_DIR".to_string(), 56.0),
    ]);
    let f = util::fly(opts).await;
    util::assert_completed(&f);
    util::assert_landed_disarmed_near_return(&f, PLANE_LANDING_RADIUS_M);
    let (waypoints, heading) = uploaded_final_heading(&f);
    // The route comes home downwind: a pattern onto the final.
    assert_eq!(waypoints, 3, "base, entry and approach\n{}", f.describe());
    assert!((heading - 56.0).abs() < 1.0, "final heading {heading}");
    assert_eq!(f.uploads().len(), 1, "{}", f.describe());
}
