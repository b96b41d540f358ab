//! The operator link: how a ground station and the daemon talk.
//!
//! Ground stations connect over WebSocket and speak the versioned JSON
//! protocol of `docs/operator-protocol.md`: heartbeats (which drive the
//! lost-link ladder), signed commands, and acknowledged, resumable events.
//! This crate is the whole link and nothing of the executor: the daemon
//! starts an [`OperatorServer`], reads [`Inbound`] messages and answers
//! through an [`OperatorHandle`]; [`core_conv`] maps to and from the
//! core's types.
//!
//! Module map:
//! - [`wire`]: the protocol's messages, and the two-step parse (version,
//!   then shape) with the size checked first.
//! - [`command`]: actions, command ids, and the canonical byte string a
//!   signature covers.
//! - [`verify`]: the pure verification of a command against the keys, the
//!   time window and the replay counters; the persisted counters.
//! - [`keys`]: public keys from configuration, private key files.
//! - [`audit`]: the append-only, hash-chained audit log and its verifier.
//! - [`disk`]: the state folder's writes, quarantine of unreadable files,
//!   and the full-disk switch tests use.
//! - [`queue`]: the on-disk event queue, bounded, resumable.
//! - [`events`]: what the daemon tells the ground station.
//! - [`server`]: the WebSocket server and its handle: the limits every
//!   connection lives within, the hub, the safety lane.
//! - [`session`]: the challenge and what a session signs (hello,
//!   heartbeats, acks).
//! - [`client`]: signing, a connection, a resuming watcher (the CLI's,
//!   the tests' and the SITL runner's).
//! - [`console`]: how `mxd-operator watch` shows events and telemetry to a person.
//! - [`web`]: `mxd-operator console`, the same in a browser, with the
//!   buttons signed by this process (the page never holds the key).
//! - [`config`]: the `[operator]` TOML section.
//! - [`core_conv`]: conversions with `mxd-core`.
//!
//! **Invariant:** a command that fails any check changes nothing — no
//! counter moves, nothing reaches [`Inbound`] — and is audited as refused.
//! A verified `abort` or `rtl` is never refused for the disk, the audit log
//! or back-pressure: it reaches [`Inbound`] first and is recorded as soon
//! as the disk allows.

pub mod audit;
pub mod client;
pub mod clock;
pub mod command;
pub mod config;
pub mod console;
pub mod core_conv;
pub mod disk;
pub mod events;
pub mod keys;
pub mod queue;
pub mod server;
pub mod session;
pub mod verify;
pub mod web;
pub mod wire;

pub use audit::{AuditError, AuditLog, AuditRecord, AuditSummary, verify_audit};
pub use command::{Action, CommandId, SignedCommand};
pub use config::{OperatorSection, ServerConfig};
pub use events::{OutboundEvent, TelemetryOverlay};
pub use server::{ExecutorDecision, Inbound, OperatorHandle, OperatorServer, Refused};
pub use verify::{Rejection, VerifiedCommand, Verifier};
