//! What kind of vehicle to simulate and how fast it becomes ready. These are
//! the knobs a test or the `just sitl` runner turns; everything else about the
//! vehicle's behaviour follows from the profile, like a real autopilot build.

pub use crate::firmware::{Readiness, Timing};
use crate::geo::GeoPoint;
pub use crate::profile::Profile;
use crate::scenario::Scenario;

impl std::str::FromStr for Profile {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "copter" | "arducopter" => Ok(Profile::ArduCopter),
            "plane" | "arduplane" => Ok(Profile::ArduPlane),
            "px4" | "px4quad" => Ok(Profile::Px4Quad),
            _ => Err(ConfigError::UnknownProfile(s.to_string())),
        }
    }
}

impl std::str::FromStr for Timing {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "ardupilot" | "real" => Ok(Timing::ArduPilot),
            "fast" => Ok(Timing::Fast),
            _ => Err(ConfigError::UnknownTiming(s.to_string())),
        }
    }
}

/// Everything needed to boot one simulated vehicle.
#[derive(Debug, Clone)]
pub struct SimConfig {
    pub profile: Profile,
    pub timing: Timing,
    /// Sim seconds per wall second for the network shell; ignored by the pure [`crate::Sim`].
    /// `f64::INFINITY` runs as fast as the CPU allows.
    pub speedup: f64,
    pub seed: u64,
    /// Boot position = EKF origin = initial home.
    pub home: GeoPoint,
    pub scenario: Scenario,
    /// GPS (SYSTEM_TIME) wall-clock time at boot, in µs since the Unix epoch.
    /// Fixed by default so a seed reproduces a flight byte for byte; the
    /// network shell's callers set it to the host clock, as ArduPilot SITL
    /// does, when the companion's wall-clock check should pass.
    pub boot_unix_us: u64,
}

/// 2026-01-01T00:00:00Z.
pub const DEFAULT_BOOT_UNIX_US: u64 = 1_767_225_600_000_000;

impl SimConfig {
    /// Defaults: ArduPilot timing, real time, seed 1, CMAC home, no faults.
    pub fn new(profile: Profile) -> Self {
        SimConfig {
            profile,
            timing: Timing::ArduPilot,
            speedup: 1.0,
            seed: 1,
            home: GeoPoint::CMAC,
            scenario: Scenario::default(),
            boot_unix_us: DEFAULT_BOOT_UNIX_US,
        }
    }

    /// Same as [`SimConfig::new`] with the fast timing profile.
    pub fn fast(profile: Profile) -> Self {
        SimConfig {
            timing: Timing::Fast,
            ..SimConfig::new(profile)
        }
    }

    /// Boot-to-ready times after applying a scenario's `ready_after` override.
    pub fn readiness(&self) -> Readiness {
        let base = self.timing.readiness(self.profile);
        match self.scenario.ready_after {
            Some(d) => base.ready_at(d.as_secs_f64()),
            None => base,
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    #[error("unknown profile {0:?}: expected copter, plane or px4")]
    UnknownProfile(String),
    #[error("unknown timing {0:?}: expected ardupilot or fast")]
    UnknownTiming(String),
}
