//! Telemetry log (tlog): every frame in and out, as the ground tools read it.
//!
//! The format is the one MAVProxy and QGroundControl write: an 8-byte
//! big-endian count of microseconds since the Unix epoch, then the raw frame.
//! It is the flight's black box, so it is written as frames pass, flushed
//! periodically (a crash loses at most one flush interval) and fsync'd on
//! close. The wall clock is right here: this is the shell, and tlog
//! timestamps are meant to be compared with other logs.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

pub fn unix_now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// What a tlog's timestamps are read from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TlogClock {
    /// The wall clock at each frame: what the daemon writes, comparable
    /// with every other log on the drone.
    #[default]
    Wall,
    /// The wall clock once, when the link starts, then tokio's clock: a
    /// flight on a paused (virtual) clock gets its virtual times in the
    /// tlog, so the safety judge reads them as the vehicle's.
    Runtime,
}

/// Stamps frames by a [`TlogClock`].
#[derive(Clone, Copy, Debug)]
pub struct TlogStamp {
    clock: TlogClock,
    origin_unix_us: u64,
    origin: tokio::time::Instant,
}

impl TlogStamp {
    pub fn start(clock: TlogClock) -> TlogStamp {
        TlogStamp {
            clock,
            origin_unix_us: unix_now_us(),
            origin: tokio::time::Instant::now(),
        }
    }

    pub fn now_us(&self) -> u64 {
        match self.clock {
            TlogClock::Wall => unix_now_us(),
            TlogClock::Runtime => self.origin_unix_us.saturating_add(
                u64::try_from(self.origin.elapsed().as_micros()).unwrap_or(u64::MAX),
            ),
        }
    }
}

#[derive(Debug)]
pub struct TlogWriter {
    out: BufWriter<File>,
    flush_interval: Duration,
    last_flush: Instant,
    frames: u64,
}

impl TlogWriter {
    /// Creates `path`, or appends to it: a link that restarts within one
    /// daemon run keeps writing the same record instead of erasing it.
    pub fn create(path: &Path, flush_interval: Duration) -> io::Result<TlogWriter> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        Ok(TlogWriter {
            out: BufWriter::with_capacity(64 * 1024, file),
            flush_interval,
            last_flush: Instant::now(),
            frames: 0,
        })
    }

    pub fn write_frame(&mut self, unix_us: u64, frame: &[u8]) -> io::Result<()> {
        self.out.write_all(&unix_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.frames += 1;
        if self.last_flush.elapsed() >= self.flush_interval {
            self.out.flush()?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    pub fn frames_written(&self) -> u64 {
        self.frames
    }

    /// Flushes and fsyncs.
    pub fn close(mut self) -> io::Result<()> {
        self.out.flush()?;
        self.out.get_ref().sync_all()
    }
}

/// One tlog record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlogRecord {
    pub unix_us: u64,
    pub frame: Vec<u8>,
}

/// The length of the MAVLink frame at the start of `bytes`, if complete.
fn frame_len(bytes: &[u8]) -> Option<usize> {
    let len = usize::from(*bytes.get(1)?);
    let n = match bytes.first()? {
        0xFD => 10 + len + 2 + if bytes.get(2)? & 0x01 != 0 { 13 } else { 0 },
        0xFE => 6 + len + 2,
        _ => return None,
    };
    (bytes.len() >= n).then_some(n)
}

#[derive(Debug, thiserror::Error)]
pub enum TlogReadError {
    #[error("reading tlog: {0}")]
    Io(#[from] io::Error),
    #[error("tlog byte {offset}: no MAVLink frame after the timestamp")]
    BadRecord { offset: usize },
}

/// Parses a whole tlog.
pub fn parse_tlog(bytes: &[u8]) -> Result<Vec<TlogRecord>, TlogReadError> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let ts: [u8; 8] = bytes
            .get(at..at + 8)
            .and_then(|s| s.try_into().ok())
            .ok_or(TlogReadError::BadRecord { offset: at })?;
        let rest = &bytes[at + 8..];
        let n = frame_len(rest).ok_or(TlogReadError::BadRecord { offset: at })?;
        out.push(TlogRecord {
            unix_us: u64::from_be_bytes(ts),
            frame: rest[..n].to_vec(),
        });
        at += 8 + n;
    }
    Ok(out)
}

pub fn read_tlog(path: &Path) -> Result<Vec<TlogRecord>, TlogReadError> {
    parse_tlog(&std::fs::read(path)?)
}

/// A tlog whose writer was killed mid-record: every whole record, and the
/// number of bytes of the torn one at the end. A record is torn when what
/// is left is shorter than its timestamp and frame header, or starts a frame
/// longer than what is left; a bad record anywhere else is still an error.
pub fn read_tlog_torn_tail(path: &Path) -> Result<(Vec<TlogRecord>, usize), TlogReadError> {
    let bytes = std::fs::read(path)?;
    match parse_tlog(&bytes) {
        Ok(records) => Ok((records, 0)),
        Err(TlogReadError::BadRecord { offset }) if is_torn(&bytes[offset..]) => {
            Ok((parse_tlog(&bytes[..offset])?, bytes.len() - offset))
        }
        Err(e) => Err(e),
    }
}

fn is_torn(rest: &[u8]) -> bool {
    match rest.get(8..) {
        None | Some([]) => true,
        Some(frame) => matches!(frame[0], 0xFD | 0xFE) && frame_len(frame).is_none(),
    }
}

#[cfg(test)]
mod tests {
    use mavlink::MavHeader;
    use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavMessage, STATUSTEXT_DATA};

    use super::*;
    use crate::frame::{FrameParser, encode_frame, encode_frame_v1};

    #[test]
    fn written_frames_read_back_with_timestamps() {
        let dir = std::env::temp_dir().join(format!("mxd-link-tlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.tlog");
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let frames = [
            encode_frame(h, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())),
            encode_frame_v1(h, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())),
            encode_frame(
                h,
                &MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    text: "hello".into(),
                    ..Default::default()
                }),
            ),
        ];
        let mut w = TlogWriter::create(&path, Duration::from_secs(1)).unwrap();
        for (i, f) in frames.iter().enumerate() {
            w.write_frame(1_700_000_000_000_000 + i as u64, f).unwrap();
        }
        assert_eq!(w.frames_written(), 3);
        w.close().unwrap();
        let back = read_tlog(&path).unwrap();
        assert_eq!(back.len(), 3);
        for (i, r) in back.iter().enumerate() {
            assert_eq!(r.unix_us, 1_700_000_000_000_000 + i as u64);
            assert_eq!(r.frame, frames[i]);
            let mut p = FrameParser::new();
            p.push(&r.frame);
            assert!(p.next_frame().unwrap().result.is_ok());
        }
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.truncate(bytes.len() - 3);
        assert!(matches!(
            parse_tlog(&bytes),
            Err(TlogReadError::BadRecord { .. })
        ));
        // Torn in its last record: the whole ones are read.
        std::fs::write(&path, &bytes).unwrap();
        let (whole, torn) = read_tlog_torn_tail(&path).unwrap();
        assert_eq!((whole.len(), torn), (2, 8 + frames[2].len() - 3));
        // Damaged in the middle: an error still.
        let mut middle = std::fs::read(&path).unwrap();
        middle[8] = 0x00;
        std::fs::write(&path, &middle).unwrap();
        assert!(read_tlog_torn_tail(&path).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
