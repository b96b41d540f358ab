//! MAVLink 2 message signing on the autopilot link.
//!
//! Without signing, anything that can put a frame on the link (a radio in
//! range, a host on the UDP network) speaks as the vehicle to mxd and as
//! mxd to the vehicle. With a key, every frame mxd sends carries a
//! signature (SHA-256 of key, frame, link id and timestamp, first 6 bytes)
//! and every frame it takes must carry a valid one: unsigned frames,
//! MAVLink 1 frames, bad signatures and replays are refused before they are
//! read. ArduPilot signs all its links once a key is set with SETUP_SIGNING
//! (Mission Planner, MAVProxy's `signing setup`, or
//! [`crate::LinkHandle::setup_signing`]); PX4 does not sign.
//!
//! Timestamps count 10 µs since 2015-01-01 and never go backwards, across
//! restarts too, which is what makes a recorded frame useless later. The
//! timestamp file (fsync'd) holds the highest timestamp mxd may have
//! signed with, reserved a minute ahead so it is written once a minute, and
//! the highest it accepted: after a restart mxd signs above the first and
//! refuses anything at or below the second, so neither a replay of mxd's
//! frames to the vehicle nor of the vehicle's to mxd works, even on a
//! computer without a real-time clock. The accepted one is written every
//! 10 s of the autopilot's clock and on close, so after a crash the
//! autopilot's frames of those last seconds are the replay window.
//!
//! The key file holds a passphrase (the key is its SHA-256, as in Mission
//! Planner and MAVProxy) or 64 hex digits (the key itself), and must not be
//! readable by anyone but its owner.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use sha2::{Digest, Sha256};

/// Where the key and the timestamps live.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SigningSetup {
    pub key_file: PathBuf,
    pub timestamp_file: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    #[error("reading the signing key {path}: {source}")]
    ReadKey {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "the signing key {path} is readable by others (mode {mode:o}): `chmod 600 {path}` and keep it so"
    )]
    KeyReadableByOthers { path: PathBuf, mode: u32 },
    #[error("the signing key {path} is empty")]
    EmptyKey { path: PathBuf },
    #[error("the signing timestamps {path}: {reason}")]
    Timestamps { path: PathBuf, reason: String },
}

/// The 32-byte secret both ends share.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

impl SigningKey {
    pub fn from_bytes(key: [u8; 32]) -> SigningKey {
        SigningKey(key)
    }

    /// The key Mission Planner and MAVProxy derive from a passphrase.
    pub fn from_passphrase(passphrase: &str) -> SigningKey {
        SigningKey(Sha256::digest(passphrase.as_bytes()).into())
    }

    pub fn bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// Reads a key file: refused when group or others may read or write it.
    pub fn load(path: &Path) -> Result<SigningKey, SigningError> {
        let read_err = |source| SigningError::ReadKey {
            path: path.to_path_buf(),
            source,
        };
        let meta = std::fs::metadata(path).map_err(read_err)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = meta.permissions().mode() & 0o777;
            if mode & 0o077 != 0 {
                return Err(SigningError::KeyReadableByOthers {
                    path: path.to_path_buf(),
                    mode,
                });
            }
        }
        #[cfg(not(unix))]
        let _ = meta;
        let text = std::fs::read_to_string(path).map_err(read_err)?;
        let text = text.trim_end_matches(['\n', '\r']);
        if text.is_empty() {
            return Err(SigningError::EmptyKey {
                path: path.to_path_buf(),
            });
        }
        Ok(parse_hex_key(text).unwrap_or_else(|| SigningKey::from_passphrase(text)))
    }
}

fn parse_hex_key(text: &str) -> Option<SigningKey> {
    if text.len() != 64 || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    let mut key = [0u8; 32];
    for (i, byte) in key.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(SigningKey(key))
}

/// 2015-01-01T00:00:00Z in Unix seconds: the signing epoch.
const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;
/// Timestamp units in one second (10 µs each).
pub const UNITS_PER_S: u64 = 100_000;
/// How far ahead of use the sending timestamp is reserved on disk.
const RESERVE_UNITS: u64 = 60 * UNITS_PER_S;
/// How far the accepted timestamp may run ahead of the file before it is written again.
const RECEIVED_SAVE_UNITS: u64 = 10 * UNITS_PER_S;

pub const SIGNATURE_LEN: usize = 13;
const IFLAG_SIGNED: u8 = 0x01;

/// The signing clock: 10 µs units since 2015-01-01, 0 before it.
pub fn timestamp_now() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| {
            let us = d
                .as_micros()
                .saturating_sub(u128::from(SIGNING_EPOCH_UNIX_S) * 1_000_000);
            u64::try_from(us / 10).unwrap_or(u64::MAX)
        })
}

/// The 6-byte signature of a frame whose signature block starts at `frame[..n - 6]`.
fn signature(key: &SigningKey, signed_part: &[u8]) -> [u8; 6] {
    let mut hasher = Sha256::new();
    hasher.update(key.0);
    hasher.update(signed_part);
    let digest = hasher.finalize();
    let mut out = [0u8; 6];
    out.copy_from_slice(&digest[..6]);
    out
}

/// Why a received frame was refused.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// No signature (MAVLink 1 frames cannot carry one).
    Unsigned,
    BadSignature,
    /// A timestamp at or below one already accepted from that stream (or
    /// before the last restart).
    Replayed,
}

/// What the two persisted timestamps are.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct Persisted {
    /// mxd signs only above this.
    pub sent_reserved: u64,
    /// mxd accepts only above this from a stream it has not heard since the start.
    pub received: u64,
}

/// The timestamp file: two numbers, written whole and fsync'd.
#[derive(Debug)]
pub struct TimestampFile {
    path: PathBuf,
}

impl TimestampFile {
    pub fn new(path: PathBuf) -> TimestampFile {
        TimestampFile { path }
    }

    fn error(&self, reason: impl Into<String>) -> SigningError {
        SigningError::Timestamps {
            path: self.path.clone(),
            reason: reason.into(),
        }
    }

    /// The saved timestamps; none yet is zeros, an unreadable file an error
    /// (starting from zero would open the replay window it exists to close).
    pub fn read(&self) -> Result<Persisted, SigningError> {
        let text = match std::fs::read_to_string(&self.path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Ok(Persisted::default());
            }
            Err(e) => return Err(self.error(e.to_string())),
        };
        let mut saved = Persisted::default();
        for line in text.lines() {
            let (name, value) = line
                .split_once(' ')
                .ok_or_else(|| self.error(format!("line `{line}` is not `NAME VALUE`")))?;
            let value: u64 = value
                .trim()
                .parse()
                .map_err(|_| self.error(format!("`{value}` is not a timestamp")))?;
            match name {
                "sent_reserved" => saved.sent_reserved = value,
                "received" => saved.received = value,
                other => return Err(self.error(format!("unknown entry `{other}`"))),
            }
        }
        Ok(saved)
    }

    /// Replaces the file (write, fsync, rename, fsync the folder).
    pub fn write(&self, saved: Persisted) -> Result<(), SigningError> {
        let fail = |e: std::io::Error| self.error(e.to_string());
        let tmp = self.path.with_extension("tmp");
        let mut file = std::fs::File::create(&tmp).map_err(fail)?;
        write!(
            file,
            "sent_reserved {}\nreceived {}\n",
            saved.sent_reserved, saved.received
        )
        .map_err(fail)?;
        file.sync_all().map_err(fail)?;
        std::fs::rename(&tmp, &self.path).map_err(fail)?;
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::File::open(dir)
                .and_then(|d| d.sync_all())
                .map_err(fail)?;
        }
        Ok(())
    }
}

/// Signs outgoing frames and checks incoming ones for one link.
#[derive(Debug)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    next: u64,
    saved: Persisted,
    /// The floor for streams first heard after the start.
    received_floor: u64,
    received_max: u64,
    /// Last accepted timestamp per (link id, system, component).
    streams: HashMap<(u8, u8, u8), u64>,
    file: TimestampFile,
}

/// Streams remembered at most (a link carries a handful).
const STREAMS_MAX: usize = 256;

impl Signer {
    /// Opens the key and the timestamps of `setup`, and writes the
    /// timestamps back once: a file that cannot be written fails the start,
    /// not every frame after it.
    pub fn open(setup: &SigningSetup) -> Result<Signer, SigningError> {
        let key = SigningKey::load(&setup.key_file)?;
        let signer = Signer::with_key(key, TimestampFile::new(setup.timestamp_file.clone()))?;
        signer.file.write(signer.saved)?;
        Ok(signer)
    }

    pub fn with_key(key: SigningKey, file: TimestampFile) -> Result<Signer, SigningError> {
        let saved = file.read()?;
        Ok(Signer {
            key,
            link_id: 0,
            next: saved.sent_reserved.saturating_add(1),
            saved,
            received_floor: saved.received,
            received_max: saved.received,
            streams: HashMap::new(),
            file,
        })
    }

    /// Signs an unsigned MAVLink 2 frame (STX to CRC) with a timestamp
    /// above every earlier one and at least `now`; an error if the
    /// timestamps could not be persisted (the frame is then not sent: a
    /// restart could sign with its timestamp again).
    pub fn sign(&mut self, frame: &[u8], now: u64) -> Result<Vec<u8>, SigningError> {
        let ts = self.next.max(now);
        if ts >= self.saved.sent_reserved {
            let saved = Persisted {
                sent_reserved: ts.saturating_add(RESERVE_UNITS),
                received: self.received_max,
            };
            self.file.write(saved)?;
            self.saved = saved;
        }
        self.next = ts.saturating_add(1);
        let mut out = Vec::with_capacity(frame.len() + SIGNATURE_LEN);
        out.extend_from_slice(frame);
        out[2] |= IFLAG_SIGNED;
        let crc_at = frame.len() - 2;
        let msg_id = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
        let crc = mavlink::calculate_crc(
            &out[1..crc_at],
            <mavlink::dialects::ardupilotmega::MavMessage as mavlink::Message>::extra_crc(msg_id),
        );
        out[crc_at..].copy_from_slice(&crc.to_le_bytes());
        out.push(self.link_id);
        out.extend_from_slice(&ts.to_le_bytes()[..6]);
        let sig = signature(&self.key, &out);
        out.extend_from_slice(&sig);
        Ok(out)
    }

    /// Checks one framed (CRC-checked) frame.
    pub fn check(&mut self, raw: &[u8]) -> Result<(), Refusal> {
        if raw.first() != Some(&0xFD)
            || raw.len() < 12 + SIGNATURE_LEN
            || raw[2] & IFLAG_SIGNED == 0
        {
            return Err(Refusal::Unsigned);
        }
        let block = raw.len() - SIGNATURE_LEN;
        let link_id = raw[block];
        let mut ts_bytes = [0u8; 8];
        ts_bytes[..6].copy_from_slice(&raw[block + 1..block + 7]);
        let ts = u64::from_le_bytes(ts_bytes);
        if signature(&self.key, &raw[..raw.len() - 6]) != raw[raw.len() - 6..] {
            return Err(Refusal::BadSignature);
        }
        let stream = (link_id, raw[5], raw[6]);
        let floor = self
            .streams
            .get(&stream)
            .copied()
            .unwrap_or(self.received_floor);
        if ts <= floor {
            return Err(Refusal::Replayed);
        }
        if self.streams.len() < STREAMS_MAX || self.streams.contains_key(&stream) {
            self.streams.insert(stream, ts);
        }
        self.received_max = self.received_max.max(ts);
        Ok(())
    }

    /// Writes the accepted timestamp when it ran well ahead of the file
    /// (call now and then; `force` on close).
    pub fn save_received(&mut self, force: bool) -> Result<(), SigningError> {
        let ahead = self.received_max.saturating_sub(self.saved.received);
        if ahead == 0 || (!force && ahead < RECEIVED_SAVE_UNITS) {
            return Ok(());
        }
        let saved = Persisted {
            received: self.received_max,
            ..self.saved
        };
        self.file.write(saved)?;
        self.saved = saved;
        Ok(())
    }

    pub fn key(&self) -> &SigningKey {
        &self.key
    }
}

#[cfg(test)]
mod tests {
    use mavlink::MavHeader;
    use mavlink::dialects::ardupilotmega::*;

    use super::*;
    use crate::frame::{FrameParser, encode_frame, encode_frame_v1};

    fn dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("mxd-signing-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn hb_frame() -> Vec<u8> {
        encode_frame(
            MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: 3,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        )
    }

    fn signer(dir: &Path) -> Signer {
        Signer::with_key(
            SigningKey::from_passphrase("correct horse"),
            TimestampFile::new(dir.join("ts")),
        )
        .unwrap()
    }

    /// A heartbeat pymavlink signed (`heartbeat_encode(0, 0, 128, 0, 0,
    /// 3)`, seq 3, secret key SHA-256 of "correct horse", link id 7,
    /// timestamp 123456789): mxd signs it to the same
    /// bytes and accepts pymavlink's.
    #[test]
    fn signatures_are_the_ones_pymavlink_makes() {
        const PYMAVLINK: [u8; 34] = [
            0xfd, 0x09, 0x01, 0x00, 0x03, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
            0x00, 0x00, 0x80, 0x00, 0x03, 0x19, 0xee, 0x07, 0x15, 0xcd, 0x5b, 0x07, 0x00, 0x00,
            0x29, 0x95, 0xbd, 0x6b, 0x6b, 0x73,
        ];
        let d = dir("pymavlink");
        let mut s = signer(&d);
        s.link_id = 7;
        s.next = 123_456_789;
        assert_eq!(s.sign(&hb_frame(), 0).unwrap(), PYMAVLINK);
        let mut other = signer(&dir("pymavlink-other"));
        assert_eq!(other.check(&PYMAVLINK), Ok(()));
        let mut p = FrameParser::new();
        p.push(&PYMAVLINK);
        let f = p.next_frame().unwrap();
        assert!(f.result.is_ok(), "a signed frame frames and decodes");
        assert_eq!(f.raw.len(), PYMAVLINK.len());
    }

    #[test]
    fn unsigned_v1_forged_and_replayed_frames_are_refused() {
        let d = dir("refused");
        let mut ours = signer(&d);
        let mut theirs = signer(&dir("refused-theirs"));
        assert_eq!(theirs.check(&hb_frame()), Err(Refusal::Unsigned));
        let v1 = encode_frame_v1(
            MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: 0,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        assert_eq!(theirs.check(&v1), Err(Refusal::Unsigned));
        let signed = ours.sign(&hb_frame(), 1_000).unwrap();
        assert_eq!(theirs.check(&signed), Ok(()));
        assert_eq!(theirs.check(&signed), Err(Refusal::Replayed));
        let mut forged = ours.sign(&hb_frame(), 2_000).unwrap();
        forged[12] ^= 1; // a payload byte: CRC and signature no longer match
        assert_eq!(theirs.check(&forged), Err(Refusal::BadSignature));
        let wrong_key = Signer::with_key(
            SigningKey::from_passphrase("another"),
            TimestampFile::new(d.join("other")),
        )
        .unwrap()
        .sign(&hb_frame(), 3_000)
        .unwrap();
        assert_eq!(theirs.check(&wrong_key), Err(Refusal::BadSignature));
    }

    #[test]
    fn timestamps_never_go_back_across_restarts_even_with_the_clock() {
        let d = dir("restart");
        let ts_of = |frame: &[u8]| {
            let at = frame.len() - 12;
            let mut b = [0u8; 8];
            b[..6].copy_from_slice(&frame[at..at + 6]);
            u64::from_le_bytes(b)
        };
        let mut first = signer(&d);
        let a = ts_of(&first.sign(&hb_frame(), 5_000_000).unwrap());
        let b = ts_of(&first.sign(&hb_frame(), 5_000_000).unwrap());
        assert_eq!((a, b), (5_000_000, 5_000_001));
        // The vehicle's frames it accepted, then a restart with the clock
        // set back (a computer without a real-time clock).
        let mut vehicle = Signer::with_key(
            SigningKey::from_passphrase("correct horse"),
            TimestampFile::new(d.join("vehicle")),
        )
        .unwrap();
        let recorded = vehicle.sign(&hb_frame(), 7_000_000).unwrap();
        assert_eq!(first.check(&recorded), Ok(()));
        first.save_received(true).unwrap();
        drop(first);
        let mut again = signer(&d);
        let c = ts_of(&again.sign(&hb_frame(), 10).unwrap());
        assert!(c > b, "{c} after {b}");
        assert_eq!(
            again.check(&recorded),
            Err(Refusal::Replayed),
            "a frame recorded before the restart is a replay after it"
        );
        let fresh = vehicle.sign(&hb_frame(), 7_000_100).unwrap();
        assert_eq!(again.check(&fresh), Ok(()));
    }

    #[test]
    fn a_key_file_others_can_read_is_refused_and_hex_or_a_passphrase_are_taken() {
        use std::os::unix::fs::PermissionsExt;
        let d = dir("keyfile");
        let path = d.join("key");
        std::fs::write(&path, "correct horse\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let err = SigningKey::load(&path).unwrap_err();
        assert!(
            matches!(err, SigningError::KeyReadableByOthers { mode: 0o644, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("chmod 600"), "{err}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(
            SigningKey::load(&path).unwrap(),
            SigningKey::from_passphrase("correct horse")
        );
        let hex = "00".repeat(31) + "ff";
        std::fs::write(&path, &hex).unwrap();
        let mut want = [0u8; 32];
        want[31] = 0xff;
        assert_eq!(
            SigningKey::load(&path).unwrap(),
            SigningKey::from_bytes(want)
        );
        std::fs::write(&path, "").unwrap();
        assert!(matches!(
            SigningKey::load(&path),
            Err(SigningError::EmptyKey { .. })
        ));
    }

    #[test]
    fn timestamps_that_cannot_be_written_fail_the_open() {
        use std::os::unix::fs::PermissionsExt;
        let d = dir("unwritable");
        let key_file = d.join("key");
        std::fs::write(&key_file, "k").unwrap();
        std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
        let setup = SigningSetup {
            key_file,
            timestamp_file: d.join("no-such-folder").join("ts"),
        };
        let err = Signer::open(&setup).unwrap_err();
        assert!(matches!(err, SigningError::Timestamps { .. }), "{err}");
    }

    #[test]
    fn a_damaged_timestamp_file_is_an_error_not_a_fresh_start() {
        let d = dir("damaged");
        std::fs::write(d.join("ts"), "sent_reserved banana\n").unwrap();
        let err = Signer::with_key(
            SigningKey::from_passphrase("k"),
            TimestampFile::new(d.join("ts")),
        )
        .unwrap_err();
        assert!(err.to_string().contains("banana"), "{err}");
    }
}
