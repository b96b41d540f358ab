//! The mission executor: the variant state machine that ties the flight
//! rules together (seed `mission_executor.md`).
//!
//! - [`state`]: flight states and the two variants' sequences.
//! - [`events`] / [`commands`]: the closed input and output vocabularies
//!   (an [`Output`] is a [`Command`] for the world or a [`Notice`] to tell).
//! - [`config`]: every limit the machine applies, with the seed's defaults.
//! - [`machine`]: [`Executor`], a pure `(state, event, now) -> outputs`.
//! - [`adopt`]: taking over a flight already in progress after a restart.
//! - [`metrics`]: the health metric the aggregator publishes.
//! - [`on_board`]: which mission the vehicle holds, across a restart.
//!
//! Architecture invariant: nothing here does I/O or reads a clock. The actor
//! shell turns messages into [`Event`]s and the returned [`Output`]s into
//! messages, so a recorded event sequence replays to the same outputs.

pub mod adopt;
pub mod commands;
pub mod config;
pub mod events;
pub mod machine;
pub mod metrics;
pub mod on_board;
pub mod state;

pub use commands::{Alert, AlertKind, AlertSeverity, AuditRecord, Command, Notice, Output};
pub use config::{
    ExecutorConfig, ExecutorConfigError, LaunchPolicy, LinkQuality, UploadTiming, upload_timeout,
};
pub use events::{
    CommandOutcome, Event, Identified, MissionRejection, OperatorAction, OperatorCommand,
    SyncOutcome, TargetFollowEvent, UploadOutcome,
};
pub use machine::Executor;
pub use metrics::{ExecutorMetrics, Transition};
pub use on_board::{FlightRecord, OnBoard, Resume};
pub use state::{FlightState, Variant};
