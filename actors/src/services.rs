//! What the executor needs from the rest of the daemon, as one trait.
//!
//! The pre-flight BIT needs facts the executor cannot see (MapObjects pull,
//! free space on the flight-log store, the wall clock against GPS time,
//! whether the operator link and peer components are up), and the
//! post-flight step needs somebody to push the MapObjects diff. The daemon
//! implements this trait over its real components; the executor actor calls
//! it from a task so a slow answer never blocks the state machine.

use std::future::Future;
use std::pin::Pin;

use mxd_core::bit::BitEnvironment;
use mxd_core::executor::SyncOutcome;
use mxd_core::mission::MissionId;
use mxd_core::telemetry::Telemetry;

pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// The executor's view of the daemon's other components.
pub trait FlightServices: Send + Sync + 'static {
    /// Gathers the BIT's facts; `telemetry` is the latest snapshot, for the
    /// wall-clock check against GPS time.
    fn bit_environment(&self, telemetry: Telemetry) -> BoxFuture<'_, BitEnvironment>;

    /// Pushes the MapObjects created or changed during the flight. Must
    /// always finish: a failed push is persisted and reported, never retried
    /// forever.
    fn push_map_objects(&self, mission_id: MissionId) -> BoxFuture<'_, SyncOutcome>;
}
