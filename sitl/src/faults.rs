//! Seeded link faults: random datagram loss and outage windows, in sim time, plus the
//! deterministic ones a scenario names (frames of one message lost or damaged, a TCP client
//! cut off). One RNG per direction so that how much the vehicle sends (which depends on
//! requested stream rates) does not change which inbound packets are lost.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::scenario::{
    CorruptFrames, Corruption, DropFrames, LinkDirection, LinkFaultSpec, Window,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Client → vehicle.
    Uplink,
    /// Vehicle → client.
    Downlink,
}

#[derive(Debug)]
pub struct LinkFaults {
    loss_fraction: f64,
    outages: Vec<Window>,
    drop: Vec<DropFrames>,
    corrupt: Vec<CorruptFrames>,
    /// Sim times (s) at which a TCP client is cut off, earliest first.
    disconnects: Vec<f64>,
    /// TCP: write each frame in pieces of this many bytes.
    pub write_chunk_bytes: Option<usize>,
    uplink_rng: SmallRng,
    downlink_rng: SmallRng,
    pub dropped_uplink: u64,
    pub dropped_downlink: u64,
}

/// An id no MAVLink dialect defines (0x7f00 + the original low byte).
const UNKNOWN_ID_MIDDLE_BYTE: u8 = 0x7f;

impl LinkFaults {
    pub fn new(spec: &LinkFaultSpec, seed: u64) -> Self {
        let mut disconnects: Vec<f64> =
            spec.disconnect.iter().map(|d| d.at.as_secs_f64()).collect();
        disconnects.sort_by(f64::total_cmp);
        LinkFaults {
            loss_fraction: spec.loss_percent / 100.0,
            outages: spec.outage.clone(),
            drop: spec.drop.clone(),
            corrupt: spec.corrupt.clone(),
            disconnects,
            write_chunk_bytes: spec.write_chunk_bytes,
            uplink_rng: SmallRng::seed_from_u64(seed ^ 0x5eed_0001),
            downlink_rng: SmallRng::seed_from_u64(seed ^ 0x5eed_0002),
            dropped_uplink: 0,
            dropped_downlink: 0,
        }
    }

    pub fn in_outage(&self, now_s: f64) -> bool {
        self.outages.iter().any(|w| w.contains(now_s))
    }

    /// Decides whether the next datagram in `dir` at sim time `now_s`, carrying message
    /// `message_id`, is lost.
    pub fn drops(&mut self, dir: Direction, now_s: f64, message_id: u32) -> bool {
        let rng = match dir {
            Direction::Uplink => &mut self.uplink_rng,
            Direction::Downlink => &mut self.downlink_rng,
        };
        // Always draw, so that an outage does not shift the loss pattern after it.
        let lost = self.loss_fraction > 0.0 && rng.random::<f64>() < self.loss_fraction;
        let dropped = lost
            || self.outages.iter().any(|w| w.contains(now_s))
            || self.drops_message(dir, message_id);
        if dropped {
            match dir {
                Direction::Uplink => self.dropped_uplink += 1,
                Direction::Downlink => self.dropped_downlink += 1,
            }
        }
        dropped
    }

    fn drops_message(&mut self, dir: Direction, message_id: u32) -> bool {
        let want = match dir {
            Direction::Uplink => LinkDirection::Uplink,
            Direction::Downlink => LinkDirection::Downlink,
        };
        let Some(d) = self
            .drop
            .iter_mut()
            .find(|d| d.direction == want && d.message == message_id && d.times > 0)
        else {
            return false;
        };
        d.times -= 1;
        true
    }

    /// Damages an encoded MAVLink 2 downlink frame if the scenario says so.
    pub fn corrupt(&mut self, message_id: u32, frame: &mut Vec<u8>) {
        let Some(c) = self
            .corrupt
            .iter_mut()
            .find(|c| c.message == message_id && c.times > 0)
        else {
            return;
        };
        c.times -= 1;
        let n = frame.len();
        match c.how {
            Corruption::Crc => frame[n - 2] ^= 0x55,
            Corruption::UnknownId => frame[8] = UNKNOWN_ID_MIDDLE_BYTE,
            Corruption::Payload => {
                let (Some(byte), Some(value)) = (c.byte, c.value) else {
                    return;
                };
                const HEADER: usize = 10;
                let mut payload = frame[HEADER..n - 2].to_vec();
                // MAVLink 2 trims trailing zero bytes; put them back to reach `byte`.
                if payload.len() <= byte {
                    payload.resize(byte + 1, 0);
                }
                payload[byte] = value;
                let mut out = frame[..HEADER].to_vec();
                out[1] = payload.len() as u8;
                out.extend_from_slice(&payload);
                let extra =
                    <mavlink::dialects::ardupilotmega::MavMessage as mavlink::Message>::extra_crc(
                        message_id,
                    );
                let crc = mavlink::calculate_crc(&out[1..], extra);
                out.extend_from_slice(&crc.to_le_bytes());
                *frame = out;
            }
        }
    }

    /// Whether a TCP client is to be cut off by sim time `now_s` (each time fires once).
    pub fn disconnect_due(&mut self, now_s: f64) -> bool {
        match self.disconnects.first() {
            Some(&t) if now_s >= t => {
                self.disconnects.remove(0);
                true
            }
            _ => false,
        }
    }
}
