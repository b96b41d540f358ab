//! The detection feed's wire format: one JSON object per line, one or more
//! lines per UDP datagram, from a detector on the companion computer
//! (`docs/detection-feed.md`).
//!
//! The detector and the daemon share a wall clock but not a monotonic one,
//! so a report carries the Unix time it was seen at and the decoder turns
//! it into an age, then into the daemon's [`MonoTime`]. Everything a
//! detector can get wrong is refused here with the field and the value, so
//! the scan controller only ever sees a well-formed, recent, finite
//! sighting; a bad line never reaches it and never stops the feed.

use std::time::Duration;

use serde::Deserialize;
use thiserror::Error;

use crate::time::MonoTime;

use super::{Detection, DetectionPosition};

/// The version this decoder reads.
pub const FEED_VERSION: u32 = 1;
/// Longer lines are refused unread.
pub const MAX_LINE_BYTES: usize = 1024;
/// Longest class name.
pub const MAX_CLASS_LEN: usize = 64;

/// How old and how early a sighting may be.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct FeedLimits {
    /// Older sightings describe where a target was, not where it is.
    pub max_age: Duration,
    /// Clock jitter allowed between the detector and the daemon.
    pub max_ahead: Duration,
}

impl Default for FeedLimits {
    fn default() -> FeedLimits {
        FeedLimits {
            max_age: Duration::from_secs(5),
            max_ahead: Duration::from_millis(500),
        }
    }
}

/// Why one line of the feed was refused.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum FeedError {
    #[error("line of {len} bytes is longer than {MAX_LINE_BYTES}")]
    TooLong { len: usize },
    #[error("not a detection: {0}")]
    Malformed(String),
    #[error("feed version {0} is not supported (this daemon reads {FEED_VERSION})")]
    Version(u32),
    #[error("class must be 1 to {MAX_CLASS_LEN} characters, got {len}")]
    Class { len: usize },
    #[error("confidence {0} is not between 0 and 1")]
    Confidence(f64),
    #[error("{field} {value} is out of range")]
    OutOfRange { field: &'static str, value: f64 },
    #[error("seen {age_ms} ms ago, older than the {max_ms} ms allowed")]
    Stale { age_ms: u64, max_ms: u64 },
    #[error("seen {ahead_ms} ms in the future: the detector's clock is ahead")]
    Ahead { ahead_ms: u64 },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Wire {
    v: u32,
    track_id: u64,
    class: String,
    confidence: f64,
    position: DetectionPosition,
    seen_unix_ms: u64,
}

/// Decodes one line received at `now` (monotonic) and `now_unix_ms` (the
/// wall clock at the same moment).
pub fn decode_line(
    line: &[u8],
    now: MonoTime,
    now_unix_ms: u64,
    limits: FeedLimits,
) -> Result<Detection, FeedError> {
    if line.len() > MAX_LINE_BYTES {
        return Err(FeedError::TooLong { len: line.len() });
    }
    let w: Wire = serde_json::from_slice(line).map_err(|e| FeedError::Malformed(e.to_string()))?;
    if w.v != FEED_VERSION {
        return Err(FeedError::Version(w.v));
    }
    let class_len = w.class.chars().count();
    if class_len == 0 || class_len > MAX_CLASS_LEN {
        return Err(FeedError::Class { len: class_len });
    }
    if !(0.0..=1.0).contains(&w.confidence) {
        return Err(FeedError::Confidence(w.confidence));
    }
    check_position(w.position)?;
    let seen_at = if w.seen_unix_ms > now_unix_ms {
        let ahead_ms = w.seen_unix_ms - now_unix_ms;
        if ahead_ms > millis(limits.max_ahead) {
            return Err(FeedError::Ahead { ahead_ms });
        }
        now
    } else {
        let age_ms = now_unix_ms - w.seen_unix_ms;
        if age_ms > millis(limits.max_age) {
            return Err(FeedError::Stale {
                age_ms,
                max_ms: millis(limits.max_age),
            });
        }
        MonoTime::from_ms(now.as_ms().saturating_sub(age_ms))
    };
    Ok(Detection {
        track_id: w.track_id,
        class: w.class,
        confidence: w.confidence,
        position: w.position,
        seen_at,
    })
}

/// Decodes every line of one datagram; blank lines are skipped.
pub fn decode_datagram(
    bytes: &[u8],
    now: MonoTime,
    now_unix_ms: u64,
    limits: FeedLimits,
) -> Vec<Result<Detection, FeedError>> {
    bytes
        .split(|b| *b == b'\n')
        .filter(|l| !l.iter().all(u8::is_ascii_whitespace))
        .map(|l| decode_line(l, now, now_unix_ms, limits))
        .collect()
}

fn check_position(p: DetectionPosition) -> Result<(), FeedError> {
    let checks: &[(&'static str, f64, f64, f64)] = match &p {
        DetectionPosition::At { lat_deg, lon_deg } => &[
            ("position.lat_deg", *lat_deg, -90.0, 90.0),
            ("position.lon_deg", *lon_deg, -180.0, 180.0),
        ],
        DetectionPosition::BearingRange {
            bearing_deg,
            range_m,
        } => &[
            ("position.bearing_deg", *bearing_deg, 0.0, 360.0),
            ("position.range_m", *range_m, 0.0, 10_000.0),
        ],
    };
    for (field, value, lo, hi) in checks {
        // A NaN fails the range check too.
        if !(*lo..=*hi).contains(value) {
            return Err(FeedError::OutOfRange {
                field,
                value: *value,
            });
        }
    }
    if let DetectionPosition::At { lat_deg, lon_deg } = p
        && lat_deg == 0.0
        && lon_deg == 0.0
    {
        // A detector without a fix of its own says (0, 0); nothing is there.
        return Err(FeedError::OutOfRange {
            field: "position",
            value: 0.0,
        });
    }
    Ok(())
}

fn millis(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW_UNIX: u64 = 1_800_000_000_000;

    fn now() -> MonoTime {
        MonoTime::from_ms(60_000)
    }

    fn decode(s: &str) -> Result<Detection, FeedError> {
        decode_line(s.as_bytes(), now(), NOW_UNIX, FeedLimits::default())
    }

    fn line(position: &str, seen_unix_ms: u64) -> String {
        format!(
            r#"{{"v":1,"track_id":7,"class":"vehicle","confidence":0.8,"position":{position},"seen_unix_ms":{seen_unix_ms}}}"#
        )
    }

    const AT: &str = r#"{"kind":"at","lat_deg":-35.36,"lon_deg":149.16}"#;

    #[test]
    fn a_good_line_becomes_a_detection_aged_into_monotonic_time() {
        let d = decode(&line(AT, NOW_UNIX - 1_500)).unwrap();
        assert_eq!(d.track_id, 7);
        assert_eq!(d.class, "vehicle");
        assert_eq!(d.seen_at, MonoTime::from_ms(58_500));
        assert_eq!(
            d.position,
            DetectionPosition::At {
                lat_deg: -35.36,
                lon_deg: 149.16
            }
        );
        let br = decode(&line(
            r#"{"kind":"bearing_range","bearing_deg":90,"range_m":40}"#,
            NOW_UNIX,
        ))
        .unwrap();
        assert_eq!(
            br.position,
            DetectionPosition::BearingRange {
                bearing_deg: 90.0,
                range_m: 40.0
            }
        );
    }

    #[test]
    fn every_bad_field_is_refused_by_name() {
        let cases = [
            ("{", "not a detection"),
            (
                &line(AT, NOW_UNIX).replace(r#""v":1"#, r#""v":2"#),
                "version 2",
            ),
            (&line(AT, NOW_UNIX).replace("0.8", "1.5"), "confidence 1.5"),
            (&line(AT, NOW_UNIX).replace("vehicle", ""), "class"),
            (
                &line(AT, NOW_UNIX).replace("-35.36", "-95"),
                "position.lat_deg -95",
            ),
            (
                &line(
                    r#"{"kind":"bearing_range","bearing_deg":90,"range_m":-1}"#,
                    NOW_UNIX,
                ),
                "position.range_m -1",
            ),
            (
                &line(r#"{"kind":"at","lat_deg":0,"lon_deg":0}"#, NOW_UNIX),
                "position 0",
            ),
            (&line(AT, NOW_UNIX - 6_000), "seen 6000 ms ago"),
            (&line(AT, NOW_UNIX + 2_000), "2000 ms in the future"),
            (
                &line(AT, NOW_UNIX).replace(r#""v":1"#, r#""v":1,"extra":true"#),
                "unknown field",
            ),
        ];
        for (input, expected) in cases {
            let err = decode(input).expect_err(input).to_string();
            assert!(err.contains(expected), "{input}: {err}");
        }
        let long = " ".repeat(MAX_LINE_BYTES + 1);
        assert!(matches!(decode(&long), Err(FeedError::TooLong { .. })));
    }

    #[test]
    fn a_datagram_of_several_lines_decodes_each_and_a_bad_one_spoils_nothing_else() {
        let datagram = format!(
            "{}\n\nnot json\n{}\n",
            line(AT, NOW_UNIX),
            line(AT, NOW_UNIX)
        );
        let out = decode_datagram(datagram.as_bytes(), now(), NOW_UNIX, FeedLimits::default());
        assert_eq!(out.len(), 3);
        assert!(out[0].is_ok() && out[1].is_err() && out[2].is_ok());
    }
}
