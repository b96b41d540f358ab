//! `mxd-link`: the only crate that knows MAVLink.
//!
//! It turns frames from the flight controller into domain values
//! (`mxd_core::telemetry::Telemetry`, link events) and the executor's
//! intents (`mxd_core::intent::Intent`, `MissionPlan`) into frames. Protocol logic is
//! written as pure state machines driven by `(message, now)` so it is tested
//! without sockets; thin async drivers put them on a transport.
//!
//! Module map:
//! - [`conn`]: connection strings.
//! - [`frame`]: framing, CRC checks, counters; the only place bytes become messages.
//! - [`modes`]: autopilot / airframe detection and flight-mode numbers.
//! - [`identity`]: our ids, the vehicle's heartbeat, link up / lost.
//! - [`command`]: intents to COMMAND_LONG/INT, and the ACK state machine.
//! - [`mission`]: mission / fence / rally upload, download and clear.
//! - [`param`]: reading and setting autopilot parameters.
//! - [`signing`]: MAVLink 2 signing: the key, the timestamps, sign and check.
//! - [`stored`]: what each autopilot keeps of an item, for upload verification.
//! - [`telemetry`]: stream requests, folding messages into `Telemetry`, events.
//! - [`terrain`]: terrain heights for the autopilot when the ground is declared flat.
//! - [`tlog`]: the frame log.
//! - [`flight_log`]: a tlog read back as what the vehicle did, for the flight report.
//! - [`transport`]: UDP, TCP, serial and in-memory byte transports.
//! - [`wire_record`]: a tlog read back as the safety judge's record.
//! - [`link`]: the receive loop and the `LinkHandle` API the actor wraps.

pub mod command;
pub mod conn;
pub mod flight_log;
pub mod frame;
pub mod identity;
pub mod link;
pub mod mission;
pub mod modes;
pub mod param;
pub mod signing;
pub mod stored;
pub mod telemetry;
pub mod terrain;
pub mod tlog;
pub mod transport;
pub mod wire_record;

pub use command::{CommandDenial, CommandReply, NotSentReason};
pub use conn::{ConnSpecError, ConnectionSpec};
pub use identity::VehicleLock;
pub use link::{
    Link, LinkConfig, LinkError, LinkEvents, LinkHandle, LinkState, LinkStats, UploadError,
    UploadReport, UploadResult,
};
pub use mission::{MissionAckError, MissionError, MissionKind};
pub use modes::VehicleClass;
pub use telemetry::{LinkEvent, Severity};
