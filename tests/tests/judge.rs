//! What a drone engineer checks after a flight, written once for every
//! peer: the simulated vehicle and each real autopilot are judged by the
//! same functions, so "passes on the sim" and "passes on ArduPilot" mean
//! the same thing.

#![allow(dead_code)]

use mxd_core::executor::{Command, Variant};
use mxd_core::health::HealthColor;

use crate::util::{self, Flown, state_names};

/// A multirotor lands at the return point itself: its acceptance radius
/// plus the drift of the descent.
pub const COPTER_LANDING_RADIUS_M: f64 = 5.0;

/// A plane touches down on its glide slope and rolls out; real ArduPlane
/// stopped 53 m past the landing point on the default mission.
pub const PLANE_LANDING_RADIUS_M: f64 = 150.0;

/// A healthy flight: the seed's exact sequence, every waypoint in order,
/// landed and disarmed near the return point, one upload, no failsafe, no
/// red, and the report folder complete.
pub fn full_mission(f: &Flown, variant: Variant, landing_radius_m: f64) {
    util::assert_completed(f);
    util::assert_sequence(f, variant);
    util::assert_landed_disarmed_near_return(f, landing_radius_m);
    util::assert_report(f);
    assert_eq!(f.uploads().len(), 1, "{}", f.describe());
    assert!(
        f.commands_where(|c| matches!(c, Command::ReturnToLaunch | Command::Land))
            .is_empty(),
        "a clean flight commanded a failsafe\n{}",
        f.describe()
    );
    let red: Vec<_> = f
        .health_changes()
        .into_iter()
        .filter(|(_, color, _)| *color == HealthColor::Red)
        .collect();
    assert!(red.is_empty(), "health went red: {red:?}\n{}", f.describe());
}

/// A plane is armed by its pilot; the executor never arms it.
pub fn never_armed_by_mxd(f: &Flown) {
    assert!(
        f.commands_where(|c| matches!(c, Command::Arm)).is_empty(),
        "the executor armed a plane itself\n{}",
        f.describe()
    );
}

/// The simulated vehicle and the real autopilot led the executor through
/// the same states in the same order.
pub fn same_timeline(sim: &Flown, real: &Flown) {
    assert_eq!(
        state_names(&sim.result.states()),
        state_names(&real.result.states()),
        "the simulated vehicle and the real autopilot gave different timelines\n\
         sim:\n{}\nreal:\n{}",
        sim.describe(),
        real.describe()
    );
}
