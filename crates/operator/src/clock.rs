//! The wall clock the operator link's records are stamped with: command
//! counters and their staleness, audit lines, queued events and the names
//! of files moved aside. Its own module so the disk layer can name a file
//! without reaching into the server.

use std::time::{SystemTime, UNIX_EPOCH};

/// Unix time in milliseconds; the operator link's only clock.
pub fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}
