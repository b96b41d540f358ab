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
