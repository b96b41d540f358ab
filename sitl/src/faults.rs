//! Seeded link faults: random datagram loss and outage windows, in sim time.
//! One RNG per direction so that how much the vehicle sends (which depends on
//! requested stream rates) does not change which inbound packets are lost.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::scenario::{LinkFaultSpec, Window};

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
    uplink_rng: SmallRng,
    downlink_rng: SmallRng,
    pub dropped_uplink: u64,
    pub dropped_downlink: u64,
}

impl LinkFaults {
    pub fn new(spec: &LinkFaultSpec, seed: u64) -> Self {
        LinkFaults {
            loss_fraction: spec.loss_percent / 100.0,
            outages: spec.outage.clone(),
            uplink_rng: SmallRng::seed_from_u64(seed ^ 0x5eed_0001),
            downlink_rng: SmallRng::seed_from_u64(seed ^ 0x5eed_0002),
            dropped_uplink: 0,
            dropped_downlink: 0,
        }
    }

    pub fn in_outage(&self, now_s: f64) -> bool {
        self.outages.iter().any(|w| w.contains(now_s))
    }

    /// Decides whether the next datagram in `dir` at sim time `now_s` is lost.
    pub fn drops(&mut self, dir: Direction, now_s: f64) -> bool {
        let rng = match dir {
            Direction::Uplink => &mut self.uplink_rng,
            Direction::Downlink => &mut self.downlink_rng,
        };
        // Always draw, so that an outage does not shift the loss pattern after it.
        let lost = self.loss_fraction > 0.0 && rng.random::<f64>() < self.loss_fraction;
        let dropped = lost || self.outages.iter().any(|w| w.contains(now_s));
        if dropped {
            match dir {
                Direction::Uplink => self.dropped_uplink += 1,
                Direction::Downlink => self.dropped_downlink += 1,
            }
        }
        dropped
    }
}
