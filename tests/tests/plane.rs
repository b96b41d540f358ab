//! The fixed-wing flight: ArduPlane with the runner's default pilot scenario
//! (`sitl/scenarios/plane_wait_auto.toml`: the pilot arms and switches to
//! AUTO after the upload).
//!
//! A plane is armed by its pilot, not by us, so the executor uploads before
//! anyone arms, waits in WAIT_AUTO for the pilot's AUTO, and never sends an
//! arm command of its own.

use mxd::sitl::SitlVehicle;
use mxd_core::executor::Variant;
use mxd_core::intent::Intent;

use crate::util;

/// The plan ends with a NAV_LAND at the return point; a plane touches down
/// on its glide slope and rolls out, so it stops short of or past the point.
const PLANE_LANDING_RADIUS_M: f64 = 150.0;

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
