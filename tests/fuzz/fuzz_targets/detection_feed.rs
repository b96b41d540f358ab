//! The detection feed's datagram decoder (`docs/detection-feed.md`): every
//! line refused by field or turned into a detection, with any stamp.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mxd_core::scan::feed::{FeedLimits, decode_datagram};
use mxd_core::time::MonoTime;

fuzz_target!(|data: &[u8]| {
    let limits = FeedLimits::default();
    for (now, unix_ms) in [
        (MonoTime::from_ms(5_000), 1_798_156_800_000),
        (MonoTime::ZERO, 0),
        (MonoTime::from_ms(u64::MAX), u64::MAX),
    ] {
        for line in decode_datagram(data, now, unix_ms, limits) {
            if let Ok(d) = line {
                assert!(d.seen_at <= now);
            }
        }
    }
});
