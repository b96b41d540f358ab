//! The pure flight core of the mission executor daemon.
//!
//! Everything that decides what the aircraft should do lives here, as plain
//! functions of `(state, event, now)`: no tokio, no ractor, no sockets, no
//! files and no clock. Shells in `mxd-actors` turn messages into events and
//! the commands that come back into messages. That split is what lets the
//! state machines be fuzzed with random event sequences and replayed
//! deterministically.
//!
//! Module map:
//! - [`vocab`], [`time`], [`position`]: the floor, the words every room
//!   shares (airframe, autopilot, its parameters, wind, locations and
//!   frames); they import nothing else of the crate.
//! - [`telemetry`]: the vehicle as the executor sees it.
//! - [`mission`]: the mission model, its JSON form and QGroundControl
//!   `.plan` import/export, validation, and the plan uploaded to the
//!   autopilot.
//! - [`geofence`]: point and leg checks against INCLUSION/EXCLUSION fences.
//! - [`intent`]: what mxd asks of an autopilot, and the id of each attempt
//!   that its outcome echoes.
//! - [`executor`]: the variant state machine that ties the rules together.
//! - [`failsafe`]: the lost-link, battery and geofence ladders, combined by
//!   severity.
//! - [`retry`]: bounded retry with exponential backoff.
//! - [`restart`]: when a supervisor restarts a failed actor and when it
//!   gives up (escalates).
//! - [`bit`]: the pre-flight built-in test (F9).
//! - [`patch`]: middle-waypoint insertion and resume after target-follow.
//! - [`scan`]: detections to target candidates, operator decisions to
//!   middle-waypoint hints and target-follow.
//! - [`safety`]: the safety judge, the seed's safety rules as invariants
//!   over a flight's record, applied to every flight on every peer.
//! - [`health`]: health colours, per-component reports and their
//!   aggregate, staleness included.
//! - [`config`]: the daemon's TOML configuration, parsed and validated.

pub mod bit;
pub mod config;
pub mod executor;
pub mod failsafe;
pub mod geofence;
pub mod health;
pub mod intent;
pub mod mission;
pub mod patch;
pub mod position;
pub mod restart;
pub mod retry;
pub mod safety;
pub mod scan;
pub mod telemetry;
pub mod time;
pub mod vocab;
