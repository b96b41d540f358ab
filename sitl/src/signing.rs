//! MAVLink 2 signing as ArduPilot does it (`GCS_Signing.cpp` and the
//! MAVLink C library's signature check), so a daemon that signs its link can
//! be flown against the simulated vehicle and one that does not is refused.
//!
//! - SETUP_SIGNING stores the key and the initial timestamp, refused while
//!   armed ("ERROR: Won't setup signing when armed"); an all-zero key with a
//!   zero timestamp turns signing off.
//! - With a key every frame sent is signed (link id 0 here: the vehicle's one
//!   port), with a timestamp that only grows: one more per frame, at least the
//!   GPS time (10 µs units since 2015-01-01, whole seconds as ArduPilot takes
//!   it), at least the newest timestamp accepted.
//! - An incoming frame needs a good signature. A new stream (link id, system,
//!   component) may be up to a minute behind the vehicle's timestamp, a known
//!   one must move forward; at most 16 streams are kept, as the C library's
//!   table. Unsigned frames, MAVLink 1 included, are refused except
//!   RADIO_STATUS and RADIO, which ArduPilot lets through from radios.
//! - ArduPilot also takes unsigned frames on SERIAL0 (a board's USB). The
//!   vehicle's one link plays a telemetry port, where it does not; the
//!   network shell's [`crate::SimHandle::setup_signing`] plays the USB cable
//!   a key is set over.
//!
//! Written from the protocol and ArduPilot's behaviour, sharing no code with
//! `mxd-link`'s signing, so each checks the other.

use sha2::{Digest, Sha256};

/// 2015-01-01T00:00:00Z in Unix seconds.
const EPOCH_UNIX_S: u64 = 1_420_070_400;
/// Timestamp units (10 µs) per second.
const UNITS_PER_S: u64 = 100_000;
/// How far behind the vehicle's timestamp a new stream may start (one minute).
const NEW_STREAM_WINDOW: u64 = 60 * UNITS_PER_S;
const MAX_STREAMS: usize = 16;
const SIGNATURE_LEN: usize = 13;
const IFLAG_SIGNED: u8 = 0x01;
/// RADIO_STATUS and RADIO: accepted unsigned, as radios cannot sign.
const UNSIGNED_ACCEPTED: [u32; 2] = [109, 166];

/// Why a frame was not taken.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Refused {
    Unsigned,
    BadSignature,
    /// A timestamp not after the stream's last one, or a new stream's more
    /// than a minute old.
    OldTimestamp,
    /// The stream table is full.
    TooManyStreams,
}

/// The signing state of the vehicle's link.
#[derive(Clone, Debug, Default)]
pub struct Signing {
    key: Option<[u8; 32]>,
    timestamp: u64,
    streams: Vec<((u8, u8, u8), u64)>,
    /// Frames refused, by reason, for tests and the summary.
    pub refused: u64,
}

/// A Unix time in µs as a signing timestamp, as ArduPilot converts GPS time.
pub fn timestamp_of_unix_us(unix_us: u64) -> u64 {
    (unix_us / 1_000_000).saturating_sub(EPOCH_UNIX_S) * UNITS_PER_S
}

impl Signing {
    pub fn active(&self) -> bool {
        self.key.is_some()
    }

    /// SETUP_SIGNING's effect (the caller has checked the vehicle is disarmed).
    pub fn setup(&mut self, key: [u8; 32], initial_timestamp: u64) {
        if initial_timestamp == 0 && key.iter().all(|b| *b == 0) {
            *self = Signing::default();
            return;
        }
        self.key = Some(key);
        self.timestamp = initial_timestamp;
        self.streams.clear();
    }

    /// Raises the timestamp to the GPS time, as ArduPilot does once it has one.
    pub fn on_gps_time(&mut self, unix_us: u64) {
        self.timestamp = self.timestamp.max(timestamp_of_unix_us(unix_us));
    }

    /// Whether the vehicle takes this CRC-checked frame (`raw`, STX to the
    /// end of the signature).
    pub fn check(&mut self, raw: &[u8]) -> Result<(), Refused> {
        let Some(key) = self.key else {
            return Ok(());
        };
        let v2 = raw.first() == Some(&0xFD);
        let msg_id = if v2 && raw.len() >= 10 {
            u32::from_le_bytes([raw[7], raw[8], raw[9], 0])
        } else {
            raw.get(5).copied().map_or(u32::MAX, u32::from)
        };
        let result = self.verify(&key, raw, v2);
        match result {
            Err(_) if UNSIGNED_ACCEPTED.contains(&msg_id) => Ok(()),
            Err(r) => {
                self.refused += 1;
                Err(r)
            }
            Ok(()) => Ok(()),
        }
    }

    fn verify(&mut self, key: &[u8; 32], raw: &[u8], v2: bool) -> Result<(), Refused> {
        if !v2 || raw.len() < 12 + SIGNATURE_LEN || raw[2] & IFLAG_SIGNED == 0 {
            return Err(Refused::Unsigned);
        }
        let sig_at = raw.len() - 6;
        let digest = Sha256::new()
            .chain_update(key)
            .chain_update(&raw[..sig_at])
            .finalize();
        if digest[..6] != raw[sig_at..] {
            return Err(Refused::BadSignature);
        }
        let link_id = raw[raw.len() - SIGNATURE_LEN];
        let mut ts = [0u8; 8];
        ts[..6].copy_from_slice(&raw[raw.len() - 12..sig_at]);
        let ts = u64::from_le_bytes(ts);
        let stream = (link_id, raw[5], raw[6]);
        match self.streams.iter_mut().find(|(s, _)| *s == stream) {
            Some((_, last)) => {
                if ts <= *last {
                    return Err(Refused::OldTimestamp);
                }
                *last = ts;
            }
            None => {
                if self.streams.len() >= MAX_STREAMS {
                    return Err(Refused::TooManyStreams);
                }
                if ts.saturating_add(NEW_STREAM_WINDOW) < self.timestamp {
                    return Err(Refused::OldTimestamp);
                }
                self.streams.push((stream, ts));
            }
        }
        self.timestamp = self.timestamp.max(ts);
        Ok(())
    }

    /// Signs an unsigned MAVLink 2 frame (sets the flag, recomputes the CRC
    /// over the new header, appends link id, timestamp and signature); other
    /// frames, or any frame without a key, are returned as they are.
    pub fn sign(&mut self, mut frame: Vec<u8>) -> Vec<u8> {
        let Some(key) = self.key else {
            return frame;
        };
        if frame.len() < 12 || frame[0] != 0xFD || frame[2] & IFLAG_SIGNED != 0 {
            return frame;
        }
        frame[2] |= IFLAG_SIGNED;
        let msg_id = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
        let crc_at = frame.len() - 2;
        let extra =
            <mavlink::dialects::ardupilotmega::MavMessage as mavlink::Message>::extra_crc(msg_id);
        let crc = mavlink::calculate_crc(&frame[1..crc_at], extra);
        frame[crc_at..].copy_from_slice(&crc.to_le_bytes());
        frame.push(0);
        frame.extend_from_slice(&self.timestamp.to_le_bytes()[..6]);
        self.timestamp += 1;
        let digest = Sha256::new()
            .chain_update(key)
            .chain_update(&frame)
            .finalize();
        frame.extend_from_slice(&digest[..6]);
        frame
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavHeader;
    use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavMessage};

    fn heartbeat(system_id: u8) -> Vec<u8> {
        let mut buf = Vec::new();
        mavlink::write_v2_msg(
            &mut buf,
            MavHeader {
                system_id: u32::from(system_id),
                component_id: 191,
                sequence: 0,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        )
        .unwrap();
        buf
    }

    const KEY: [u8; 32] = [3; 32];
    /// Late 2026, in signing units.
    const NOW: u64 = 375_000_000 * UNITS_PER_S;

    /// What the vehicle signs it takes back, once; unsigned and badly
    /// signed frames are refused once it has a key.
    #[test]
    fn signed_frames_are_taken_once_and_unsigned_ones_refused() {
        let mut vehicle = Signing::default();
        assert_eq!(vehicle.check(&heartbeat(255)), Ok(()), "no key: anything");
        vehicle.setup(KEY, NOW);
        let mut gcs = Signing::default();
        gcs.setup(KEY, NOW + 5);
        let signed = gcs.sign(heartbeat(255));
        assert_eq!(signed.len(), heartbeat(255).len() + SIGNATURE_LEN);
        assert_eq!(vehicle.check(&signed), Ok(()));
        assert_eq!(vehicle.check(&signed), Err(Refused::OldTimestamp));
        assert_eq!(vehicle.check(&heartbeat(255)), Err(Refused::Unsigned));
        let mut forged = gcs.sign(heartbeat(255));
        let last = forged.len() - 1;
        forged[last] ^= 1;
        assert_eq!(vehicle.check(&forged), Err(Refused::BadSignature));
        let mut other = Signing::default();
        other.setup([4; 32], NOW + 10);
        assert_eq!(
            vehicle.check(&other.sign(heartbeat(255))),
            Err(Refused::BadSignature)
        );
        assert_eq!(vehicle.refused, 4);
    }

    /// A new stream more than a minute behind the vehicle's clock is a
    /// replay; RADIO_STATUS passes unsigned.
    #[test]
    fn an_old_new_stream_is_refused_and_radio_status_passes_unsigned() {
        let mut vehicle = Signing::default();
        vehicle.setup(KEY, NOW);
        let mut old = Signing::default();
        old.setup(KEY, NOW - 61 * UNITS_PER_S);
        assert_eq!(
            vehicle.check(&old.sign(heartbeat(250))),
            Err(Refused::OldTimestamp)
        );
        let mut recent = Signing::default();
        recent.setup(KEY, NOW - 59 * UNITS_PER_S);
        assert_eq!(vehicle.check(&recent.sign(heartbeat(251))), Ok(()));
        let mut radio = Vec::new();
        mavlink::write_v2_msg(
            &mut radio,
            MavHeader::default(),
            &MavMessage::RADIO_STATUS(Default::default()),
        )
        .unwrap();
        assert_eq!(vehicle.check(&radio), Ok(()));
    }

    /// All zeros turn signing off; the vehicle's own timestamps only grow
    /// and follow the GPS clock.
    #[test]
    fn zero_key_turns_signing_off_and_timestamps_grow() {
        let mut vehicle = Signing::default();
        vehicle.setup(KEY, 10);
        vehicle.on_gps_time((EPOCH_UNIX_S + 100) * 1_000_000);
        assert_eq!(vehicle.timestamp, 100 * UNITS_PER_S);
        vehicle.on_gps_time(EPOCH_UNIX_S * 1_000_000);
        assert_eq!(vehicle.timestamp, 100 * UNITS_PER_S, "never backwards");
        let a = vehicle.sign(heartbeat(1));
        let b = vehicle.sign(heartbeat(1));
        let ts = |f: &[u8]| {
            let mut t = [0u8; 8];
            t[..6].copy_from_slice(&f[f.len() - 12..f.len() - 6]);
            u64::from_le_bytes(t)
        };
        assert!(ts(&b) > ts(&a));
        vehicle.setup([0; 32], 0);
        assert!(!vehicle.active());
        assert_eq!(vehicle.sign(heartbeat(1)), heartbeat(1));
    }
}
