//! `mxd-sitl`: a simulated vehicle that behaves on the wire like ArduPilot
//! Copter/Plane 4.7 (and a PX4 quad profile) for everything a companion daemon
//! uses. It is an independent implementation — it shares no code with
//! `mxd-core`/`mxd-link` — so that the daemon's integration tests can catch the
//! daemon's own protocol bugs.
//!
//! Module map:
//! - [`profile`]: which autopilot the vehicle impersonates (every module's first word).
//! - [`geo`]: flat-earth degrees ↔ metres, point-in-polygon.
//! - [`physics`]: multirotor and fixed-wing kinematics, stepped with `dt`.
//! - [`firmware`]: each autopilot's quirks (start-up timeline, SYS_STATUS, arming checks).
//! - [`ekf`]: the estimator stage model behind EKF_STATUS_REPORT.
//! - [`mode`]: flight modes and their `custom_mode` / `base_mode` encoding.
//! - [`mission`]: the mission/fence/rally item protocol server.
//! - [`storage`]: what each autopilot keeps of an item, and what a download gives back.
//! - [`streams`]: telemetry stream scheduler (SET_MESSAGE_INTERVAL).
//! - [`params`]: the small parameter table.
//! - [`sim`]: the autopilot itself — pure `handle(msg)` + `step()`.
//! - [`scenario`], [`faults`]: fault injection from TOML; seeded link loss.
//! - [`signing`]: MAVLink 2 signing as ArduPilot does it (SETUP_SIGNING, signed frames both ways).
//! - [`net`]: the shell: UDP, TCP or in-memory channels, paced in accelerated sim time.
//! - [`detector`]: a scripted detector: a scenario's targets as detection-feed lines.
//! - [`proxy`]: a lossy frame-aware MAVLink proxy between a client and a vehicle.
//! - [`conformance`]: probes that record what a vehicle (real or simulated) answers, and the diff
//!   that holds the simulated vehicle to the real autopilots' recordings.
//!
//! Architecture invariant: the vehicle (everything but [`net`], [`proxy`] and the
//! conformance runner's links) is pure and driven by sim time, so a seed and a
//! scenario reproduce a flight exactly.

// ArduPilot still speaks MISSION_REQUEST, MISSION_ITEM, SET_MODE and the *_INT frames that
// MAVLink marks deprecated; matching it on the wire means using them.
#![allow(deprecated)]

pub mod config;
pub mod conformance;
pub mod detector;
pub mod ekf;
pub mod faults;
pub mod firmware;
pub mod geo;
pub mod mission;
pub mod mode;
pub mod net;
pub mod params;
pub mod physics;
pub mod profile;
pub mod proxy;
pub mod scenario;
pub mod signing;
pub mod sim;
pub mod storage;
pub mod streams;

pub use config::{ConfigError, Profile, Readiness, SimConfig, Timing};
pub use geo::GeoPoint;
pub use mode::FlightMode;
pub use net::{Endpoint, SimHandle, SimSummary, run, spawn, spawn_memory};
pub use scenario::Scenario;
pub use sim::{LandedState, STEP_MS, Sim, Snapshot};
