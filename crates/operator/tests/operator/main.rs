//! The operator link's tests, one binary, every one over real loopback
//! WebSocket connections or real files (no mocks).
//!
//! - `util`: the harness: a daemon-side server with a test double of the
//!   executor, operators and their keys, a few waits.
//! - `rejections`: every way a command is refused, each with a reason and
//!   without any effect (no `Inbound`, no counter moved), and audited.
//! - `session`: a full session, heartbeats, resume after a drop, a daemon
//!   restart, the send window, telemetry coalescing, the queue bound.
//! - `audit`: the chain against edits, deletions, swaps, truncation, torn
//!   tails, and the anchors a ground station keeps.
//! - `queue_props`: property tests (fixed seed) of the queue alone and of
//!   the whole server: random publish / ack / disconnect / restart
//!   sequences deliver every event exactly once, in order.
//! - `auth`: sessions (challenge, signed hello, signed heartbeats and
//!   acks), the Origin check, and the limits: connection and session caps,
//!   message rate, coalesced heartbeats.
//! - `cli`: the `mxd-operator` binary end to end, with its exit codes.
//! - `authz`: roles, the vehicle binding, the override floor, reloads, and
//!   the audit anchor every event carries.

mod audit;
mod auth;
mod authz;
mod cli;
mod queue_props;
mod rejections;
mod session;
mod state_files;
mod util;
