//! `mxd-link`: the only crate that knows MAVLink.
//!
//! It turns frames from the flight controller into domain values
//! (`mxd_core::telemetry::Telemetry`, link events) and the executor's
//! intents (`VehicleCommand`, `MissionPlan`) into frames. Protocol logic is
//! written as pure state machines driven by `(message, now)` so it is tested
//! without sockets; thin async drivers put them on a transport.
//!
//! Module map:
//! - [`conn`]: connection strings.
//! - [`frame`]: framing, CRC checks, counters; the only place bytes become messages.
//! - [`modes`]: autopilot / airframe detection and flight-mode numbers.

pub mod conn;
pub mod frame;
pub mod modes;
