//! MAVLink framing: raw bytes in, checked frames and decoded messages out.
//!
//! We frame the byte stream ourselves instead of using the mavlink crate's
//! connections because a companion computer must never lose its link to a
//! bad frame: the crate's TCP reader returns an error on an unknown enum
//! value, and it hides the raw bytes we must write to the tlog. This parser
//! resynchronises after garbage, checks every CRC, counts what it skips
//! (bad CRC, unknown message id, undecodable payload) and hands back the raw
//! frame next to the decoded message. It works the same for datagrams and
//! streams, so every transport shares it.

use std::sync::OnceLock;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;
const V1_HEADER_LEN: usize = 6;
const V2_HEADER_LEN: usize = 10;
const CRC_LEN: usize = 2;
/// Bytes kept waiting for the rest of a frame before the buffer is compacted.
const COMPACT_AT: usize = 8 * 1024;

/// Counters for one direction of the link.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct FrameCounters {
    /// Frames that passed the CRC check and decoded.
    pub frames_ok: u64,
    pub bad_crc: u64,
    /// Well-formed frames with a message id outside the dialect.
    pub unknown_id: u64,
    /// Frames with a good CRC whose payload did not decode (e.g. an enum value
    /// the dialect does not know).
    pub undecodable: u64,
    /// Bytes skipped while looking for a frame start.
    pub garbage_bytes: u64,
}

/// Why a framed candidate was not turned into a message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FrameError {
    BadCrc { message_id: u32 },
    UnknownId { message_id: u32 },
    Undecodable { message_id: u32, reason: String },
}

/// One frame cut from the stream.
#[derive(Debug)]
pub struct Frame<'a> {
    /// The whole frame, STX to CRC (and signature, if any).
    pub raw: &'a [u8],
    pub result: Result<(MavHeader, MavMessage), FrameError>,
}

fn known_ids() -> &'static [bool] {
    static KNOWN: OnceLock<Vec<bool>> = OnceLock::new();
    KNOWN.get_or_init(|| {
        (0..=u16::MAX as u32)
            .map(|id| MavMessage::default_message_from_id(id).is_some())
            .collect()
    })
}

fn is_known_id(id: u32) -> bool {
    known_ids().get(id as usize).copied().unwrap_or(false)
}

/// A byte-stream MAVLink 1/2 parser. Push bytes, then pull frames until `None`.
#[derive(Debug, Default)]
pub struct FrameParser {
    buf: Vec<u8>,
    start: usize,
    counters: FrameCounters,
}

impl FrameParser {
    pub fn new() -> FrameParser {
        known_ids();
        FrameParser::default()
    }

    pub fn counters(&self) -> FrameCounters {
        self.counters
    }

    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && (self.start >= self.buf.len() || self.start > COMPACT_AT) {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Drops a partial frame left at the end of a datagram.
    pub fn end_of_datagram(&mut self) {
        let left = self.buf.len() - self.start;
        self.counters.garbage_bytes += left as u64;
        self.buf.clear();
        self.start = 0;
    }

    /// The next frame in the buffer, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Frame<'_>> {
        loop {
            let avail = &self.buf[self.start..];
            let Some(stx_at) = avail.iter().position(|b| *b == STX_V1 || *b == STX_V2) else {
                self.counters.garbage_bytes += avail.len() as u64;
                self.start = self.buf.len();
                return None;
            };
            self.counters.garbage_bytes += stx_at as u64;
            self.start += stx_at;
            let avail = &self.buf[self.start..];
            let v2 = avail[0] == STX_V2;
            if avail.len() < 3 {
                return None;
            }
            let payload_len = avail[1] as usize;
            let (header_len, incompat) = if v2 {
                (V2_HEADER_LEN, avail[2])
            } else {
                (V1_HEADER_LEN, 0)
            };
            if incompat & !IFLAG_SIGNED != 0 {
                self.counters.garbage_bytes += 1;
                self.start += 1;
                continue;
            }
            let sig_len = if incompat & IFLAG_SIGNED != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            let frame_len = header_len + payload_len + CRC_LEN + sig_len;
            if avail.len() < frame_len {
                return None;
            }
            let (sequence, system_id, component_id, message_id) = if v2 {
                (
                    avail[4],
                    avail[5],
                    avail[6],
                    u32::from_le_bytes([avail[7], avail[8], avail[9], 0]),
                )
            } else {
                (avail[2], avail[3], avail[4], u32::from(avail[5]))
            };
            if !is_known_id(message_id) {
                // An unknown id cannot have its CRC checked. Trust the length
                // only when the next frame starts right after it (or nothing
                // follows yet); otherwise this was garbage that looked like STX.
                let next = avail.get(frame_len).copied();
                if next.is_some_and(|b| b != STX_V1 && b != STX_V2) {
                    self.counters.garbage_bytes += 1;
                    self.start += 1;
                    continue;
                }
                self.counters.unknown_id += 1;
                let at = self.start;
                self.start += frame_len;
                return Some(Frame {
                    raw: &self.buf[at..at + frame_len],
                    result: Err(FrameError::UnknownId { message_id }),
                });
            }
            let crc_at = header_len + payload_len;
            let got_crc = u16::from_le_bytes([avail[crc_at], avail[crc_at + 1]]);
            let want_crc =
                mavlink::calculate_crc(&avail[1..crc_at], MavMessage::extra_crc(message_id));
            if got_crc != want_crc {
                self.counters.bad_crc += 1;
                self.start += 1;
                continue;
            }
            let version = if v2 {
                MavlinkVersion::V2
            } else {
                MavlinkVersion::V1
            };
            let payload = &avail[header_len..crc_at];
            let header = MavHeader {
                system_id: u32::from(system_id),
                component_id,
                sequence,
            };
            let result = match MavMessage::parse(version, message_id, payload) {
                Ok(msg) => {
                    self.counters.frames_ok += 1;
                    Ok((header, msg))
                }
                Err(e) => {
                    self.counters.undecodable += 1;
                    Err(FrameError::Undecodable {
                        message_id,
                        reason: e.to_string(),
                    })
                }
            };
            let at = self.start;
            self.start += frame_len;
            return Some(Frame {
                raw: &self.buf[at..at + frame_len],
                result,
            });
        }
    }
}

/// Serialises MAVLink 2 frames with our own sequence counter.
#[derive(Debug, Default)]
pub struct FrameEncoder {
    sequence: u8,
    raw: Box<MAVLinkV2MessageRaw>,
}

impl FrameEncoder {
    pub fn new() -> FrameEncoder {
        FrameEncoder::default()
    }

    /// Encodes `message` from `system_id`/`component_id`; the bytes stay valid until the next call.
    pub fn encode(&mut self, system_id: u8, component_id: u8, message: &MavMessage) -> &[u8] {
        let header = MavHeader {
            system_id: u32::from(system_id),
            component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.raw.serialize_message(header, message);
        self.raw.raw_bytes()
    }
}

/// Encodes one frame into a fresh buffer (tests and fixtures).
pub fn encode_frame(header: MavHeader, message: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, message);
    raw.raw_bytes().to_vec()
}

/// Encodes a MAVLink 1 frame (tests and fixtures).
pub fn encode_frame_v1(header: MavHeader, message: &MavMessage) -> Vec<u8> {
    let mut raw = mavlink::MAVLinkV1MessageRaw::new();
    raw.serialize_message(header, message);
    raw.raw_bytes().to_vec()
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::*;

    use super::*;

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn header() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 7,
        }
    }

    fn collect(p: &mut FrameParser) -> Vec<Result<MavMessage, FrameError>> {
        let mut out = Vec::new();
        while let Some(f) = p.next_frame() {
            out.push(f.result.map(|(_, m)| m));
        }
        out
    }

    #[test]
    fn frames_split_across_pushes_are_reassembled() {
        let bytes = encode_frame(header(), &hb());
        let mut p = FrameParser::new();
        for b in &bytes {
            assert!(collect(&mut p).is_empty());
            p.push(std::slice::from_ref(b));
        }
        let got = collect(&mut p);
        assert_eq!(got.len(), 1);
        assert!(matches!(got[0], Ok(MavMessage::HEARTBEAT(_))));
        assert_eq!(p.counters().frames_ok, 1);
    }

    #[test]
    fn garbage_bad_crc_unknown_id_and_bad_enum_are_counted_and_skipped() {
        let good = encode_frame(header(), &hb());
        let mut bad_crc = good.clone();
        let n = bad_crc.len();
        bad_crc[n - 1] ^= 0xff;
        let mut unknown = encode_frame(header(), &hb());
        // Message id 0x00_7f_ff is outside the dialect; CRC is irrelevant then.
        unknown[7] = 0xff;
        unknown[8] = 0x7f;
        let mut bad_enum = good.clone();
        // HEARTBEAT payload byte 4 is `mavtype`; 200 is no MAV_TYPE.
        bad_enum[10 + 4] = 200;
        let crc = mavlink::calculate_crc(&bad_enum[1..n - 2], MavMessage::extra_crc(0));
        bad_enum[n - 2..].copy_from_slice(&crc.to_le_bytes());
        let v1 = encode_frame_v1(header(), &hb());

        let mut stream = vec![0x00, 0x13, 0xFD, 0x02];
        for part in [
            &good, &bad_crc, &good, &unknown, &good, &bad_enum, &v1, &good,
        ] {
            stream.extend_from_slice(part);
        }
        let mut p = FrameParser::new();
        p.push(&stream);
        let got = collect(&mut p);
        let oks = got.iter().filter(|r| r.is_ok()).count();
        assert_eq!(oks, 5, "{got:?}");
        let c = p.counters();
        assert_eq!(c.frames_ok, 5);
        assert_eq!(c.bad_crc, 1);
        assert_eq!(c.unknown_id, 1);
        assert_eq!(c.undecodable, 1);
        assert!(c.garbage_bytes >= 4);
    }

    #[test]
    fn encoder_counts_sequence_and_roundtrips() {
        let mut e = FrameEncoder::new();
        let mut p = FrameParser::new();
        for _ in 0..3 {
            let bytes = e.encode(1, 191, &hb()).to_vec();
            p.push(&bytes);
        }
        let mut seqs = Vec::new();
        while let Some(f) = p.next_frame() {
            let (h, m) = f.result.unwrap();
            assert_eq!((h.system_id, h.component_id), (1, 191));
            assert_eq!(m, hb());
            seqs.push(h.sequence);
        }
        assert_eq!(seqs, vec![0, 1, 2]);
    }
}
