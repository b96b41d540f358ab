//! Conformance of the simulated vehicle to the real autopilots. A scripted MAVLink conversation
//! ([`probes`]) talks raw MAVLink to a vehicle — the real ArduCopter / ArduPlane / PX4 SITL over
//! the network, or the pure [`crate::Sim`] in-process — and writes what the vehicle answered as a
//! normalised JSON recording: facts (ACK codes, stored items field by field, refusal texts, the
//! MISSION_CURRENT / MISSION_ITEM_REACHED sequences, stream rates, times in the vehicle's own
//! clock), not raw streams. The real autopilots' recordings are committed as fixtures
//! (`sitl/conformance/fixtures/<profile>/recording.json`); [`diff`] compares a recording of the
//! simulated vehicle with them, and `sitl/conformance/known_differences.toml` lists, with a reason,
//! every difference the simulated vehicle is allowed to keep.
//!
//! This speaks MAVLink with the `mavlink` crate directly, not through `mxd-link`: it checks the
//! vehicle that `mxd-link` is tested against.

pub mod conv;
pub mod diff;
pub mod link;
pub mod probes;
pub mod real;
pub mod record;

use std::path::PathBuf;

use serde_json::{Value, json};

use crate::config::{Profile, SimConfig};
use conv::Conversation;
use link::{LinkError, SimLink, VehicleLink};

/// The fixture directory name of a profile.
pub fn profile_key(p: Profile) -> &'static str {
    match p {
        Profile::ArduCopter => "arducopter",
        Profile::ArduPlane => "arduplane",
        Profile::Px4Quad => "px4",
    }
}

pub const PROFILES: [Profile; 3] = [Profile::ArduCopter, Profile::ArduPlane, Profile::Px4Quad];

/// How close a measured number must be: `|expected − actual| ≤ max(abs, rel·|expected|)`, chosen
/// by the unit suffix of the key. Real SITL runs differ from each other by about this much.
pub fn tolerances() -> Value {
    json!({
        "_s": {"abs": 3.0, "rel": 0.1},
        "_hz": {"abs": 0.3, "rel": 0.25},
        "_m": {"abs": 3.0, "rel": 0.15},
        "_m_s": {"abs": 0.4, "rel": 0.25},
    })
}

/// Runs every probe against `link` and returns the recording.
pub fn record(
    link: &mut dyn VehicleLink,
    profile: Profile,
    vehicle: &str,
    speedup: f64,
) -> Result<Value, LinkError> {
    let mut c = Conversation::new(link, profile);
    let mut out = probes::run_all(&mut c)?;
    out.insert(
        "meta".into(),
        json!({
            "profile": profile_key(profile),
            "vehicle": vehicle,
            "speedup": speedup,
            "vehicle_time_at_end_s": record::secs(c.now_ms()),
            "tolerances": tolerances(),
            "note": "Facts only; times are the vehicle's own (time_boot_ms). Keys ending _s/_hz/_m/_m_s compare within meta.tolerances, info* keys are not compared. See sitl/README.md.",
        }),
    );
    Ok(Value::Object(out))
}

/// The simulated vehicle as the conformance check runs it: ArduPilot/PX4 boot timing, seed 1.
pub fn sim_config(profile: Profile) -> SimConfig {
    SimConfig::new(profile)
}

/// A recording of the simulated vehicle, stepped in-process.
pub fn record_sim(profile: Profile) -> Value {
    let mut link = SimLink::new(&sim_config(profile));
    match record(&mut link, profile, "mxd-sim (in-process)", f64::INFINITY) {
        Ok(v) => v,
        Err(e) => json!({"error": e.to_string()}),
    }
}

/// `sitl/conformance`.
pub fn conformance_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("conformance")
}

pub fn fixture_path(profile: Profile) -> PathBuf {
    conformance_dir()
        .join("fixtures")
        .join(profile_key(profile))
        .join("recording.json")
}

#[derive(Debug, thiserror::Error)]
pub enum FixtureError {
    #[error("reading {}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{} is not a recording", path.display())]
    Parse {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{}", path.display())]
    Known {
        path: PathBuf,
        source: diff::KnownDifferencesError,
    },
}

pub fn load_fixture(profile: Profile) -> Result<Value, FixtureError> {
    let path = fixture_path(profile);
    let text = std::fs::read_to_string(&path).map_err(|source| FixtureError::Read {
        path: path.clone(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| FixtureError::Parse { path, source })
}

pub fn known_differences() -> Result<diff::KnownDifferences, FixtureError> {
    let path = conformance_dir().join("known_differences.toml");
    let text = std::fs::read_to_string(&path).map_err(|source| FixtureError::Read {
        path: path.clone(),
        source,
    })?;
    diff::KnownDifferences::parse(&text).map_err(|source| FixtureError::Known { path, source })
}

/// Pretty JSON with a trailing newline, as fixtures are committed.
pub fn to_pretty(v: &Value) -> String {
    let mut s = serde_json::to_string_pretty(v).unwrap_or_default();
    s.push('\n');
    s
}
