//! Ractor actors: the thin shells around the flight core and the MAVLink
//! link.
//!
//! No flight rule lives here. Each actor turns the messages it receives into
//! `mxd_core` events, steps the pure machine, and turns the commands that
//! come back into messages for other actors. That keeps every decision
//! replayable in `mxd-core`'s tests, and leaves the actors with only the
//! plumbing: timers, tasks for slow I/O, and who talks to whom.
//!
//! - [`executor`]: owns the `mxd_core::executor::Executor` state machine.
//! - [`link`]: owns the `mxd_link` connection to the flight controller.
//! - [`services`]: what the executor needs from the rest of the daemon
//!   (BIT facts, post-flight sync), as a trait the shell implements.
//! - [`tree`]: the daemon's supervision tree (root supervisor, restart
//!   policy carried out).
//! - [`peers`]: the children's current addresses, as each child that
//!   needs its siblings names them (`HealthPeers`, `BridgePeers`).
//! - [`health`]: the health aggregator, `/health` and `/metrics`.
//! - [`telemetry`]: the telemetry stream, per-subscriber rates.
//! - [`operator`]: the operator bridge (ground-station link).
//! - [`flight`]: the link and executor alone under one supervisor that
//!   stops the flight on any failure (the SITL runner's).
//! - [`mission`]: the mission client: pre-flight pull, the flight's diff,
//!   the post-flight push and its retries.
//! - [`scan`]: the scan controller: detection feed in, hints and
//!   target-follow out.
//! - [`record`]: the flight record, which mission the vehicle holds.
//! - [`clock`]: the shell's monotonic clock, the only place `now` is read.

pub mod clock;
pub mod executor;
pub mod flight;
pub mod health;
pub mod link;
pub mod mission;
pub mod operator;
pub mod peers;
pub mod record;
pub mod scan;
pub mod services;
pub mod telemetry;
pub mod tree;
