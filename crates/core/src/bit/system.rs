//! The companion computer itself: room on the persistent store for the
//! tlog, audit log and pending MapObjects diffs, and a wall clock bound to
//! GPS time so that logs and signed-command timestamps mean something.

use std::time::Duration;

use super::{BitConfig, BitItem, BitItemId, human_duration};
use crate::telemetry::Telemetry;

fn mib(bytes: u64) -> String {
    format!("{:.1} MiB", bytes as f64 / (1024.0 * 1024.0))
}

pub(super) fn store_free_space(free_bytes: Option<u64>, cfg: &BitConfig) -> BitItem {
    let id = BitItemId::StoreFreeSpace;
    match free_bytes {
        None => BitItem::fail(id, "free space on the persistent store could not be read"),
        Some(free) if free < cfg.min_free_bytes => BitItem::fail(
            id,
            format!("{} free, need {}", mib(free), mib(cfg.min_free_bytes)),
        ),
        Some(free) => BitItem::pass(id, format!("{} free", mib(free))),
    }
}

pub(super) fn wall_clock(
    offset_ms: Option<i64>,
    telemetry: &Telemetry,
    cfg: &BitConfig,
) -> BitItem {
    let id = BitItemId::WallClock;
    let Some(offset_ms) = offset_ms else {
        let why = if telemetry.gps_time_unix_ms.is_none() {
            "not bound: no GPS time from the autopilot yet"
        } else {
            "not bound: wall clock not yet compared with GPS time"
        };
        return BitItem::fail(id, why);
    };
    let off = Duration::from_millis(offset_ms.unsigned_abs());
    let side = if offset_ms >= 0 { "ahead of" } else { "behind" };
    if off > cfg.clock_tolerance {
        BitItem::fail(
            id,
            format!(
                "{} {side} GPS time, tolerance {}",
                human_duration(off),
                human_duration(cfg.clock_tolerance)
            ),
        )
    } else {
        BitItem::pass(id, format!("{} {side} GPS time", human_duration(off)))
    }
}
