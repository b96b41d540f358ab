//! The simulated vehicle (`mxd-sitl`, held to the real autopilots by its conformance check) on
//! the far end of an in-memory link, with a wiretap between the two that records every frame
//! each way. Tests judge the link by what crossed the wire and by what the vehicle did with
//! it. The vehicle applies its scenario's link faults before the tap on the way down and after
//! it on the way up, so the tap shows what the link sent and what reached it.
//!
//! At speed-up 1 under tokio's paused clock the vehicle steps in virtual time: a 40 s boot
//! or a flight costs only the CPU time of its steps.

#![allow(dead_code, deprecated)]

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;
use mxd_link::frame::FrameParser;
use mxd_link::transport::{MemoryPeer, memory_pair};
use mxd_link::{Link, LinkConfig, LinkEvent, LinkEvents, LinkHandle};
use mxd_sitl::mission::{Item, ListKind};
use mxd_sitl::{SimConfig, SimHandle, Snapshot};
use tokio::sync::mpsc;
use tokio::time::Instant;

/// MISSION_REQUEST or MISSION_REQUEST_INT.
pub fn is_item_request(m: &MavMessage) -> bool {
    matches!(
        m,
        MavMessage::MISSION_REQUEST(_) | MavMessage::MISSION_REQUEST_INT(_)
    )
}

/// Every frame that crossed the tap, in order.
#[derive(Default, Debug)]
pub struct Wire {
    /// Link → vehicle.
    pub up: Vec<(MavHeader, MavMessage)>,
    /// Vehicle → link.
    pub down: Vec<(MavHeader, MavMessage)>,
}

impl Wire {
    /// COMMAND_LONGs the link sent for `command`, in order.
    pub fn command_longs(&self, command: MavCmd) -> Vec<COMMAND_LONG_DATA> {
        self.up
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::COMMAND_LONG(c) if c.command == command => Some(c.clone()),
                _ => None,
            })
            .collect()
    }

    /// The results of the COMMAND_ACKs for `command` that reached the link, in order.
    pub fn acks(&self, command: MavCmd) -> Vec<MavResult> {
        self.down
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                _ => None,
            })
            .collect()
    }

    /// The MISSION_ACK results that reached the link, in order.
    pub fn mission_acks(&self) -> Vec<MavMissionResult> {
        self.down
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::MISSION_ACK(a) => Some(a.mavtype),
                _ => None,
            })
            .collect()
    }

    /// MISSION_COUNTs the link sent for `kind`.
    pub fn counts_sent(&self, kind: MavMissionType) -> usize {
        self.up
            .iter()
            .filter(|(_, m)| matches!(m, MavMessage::MISSION_COUNT(c) if c.mission_type == kind))
            .count()
    }

    /// The item requests of the vehicle that reached the link: (seq, as MISSION_REQUEST_INT).
    pub fn requests(&self, kind: MavMissionType) -> Vec<(u16, bool)> {
        self.down
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::MISSION_REQUEST(r) if r.mission_type == kind => Some((r.seq, false)),
                MavMessage::MISSION_REQUEST_INT(r) if r.mission_type == kind => Some((r.seq, true)),
                _ => None,
            })
            .collect()
    }

    /// STATUSTEXTs that reached the link.
    pub fn texts(&self) -> Vec<String> {
        self.down
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or_default().to_string()),
                _ => None,
            })
            .collect()
    }

    pub fn sent(&self, pred: impl Fn(&MavMessage) -> bool) -> usize {
        self.up.iter().filter(|(_, m)| pred(m)).count()
    }

    pub fn received(&self, pred: impl Fn(&MavMessage) -> bool) -> usize {
        self.down.iter().filter(|(_, m)| pred(m)).count()
    }
}

/// A running simulated vehicle and the tap in front of it.
pub struct Vehicle {
    pub sim: SimHandle,
    pub cfg: SimConfig,
    wire: Arc<Mutex<Wire>>,
    /// When the vehicle booted: its sim time `s` is this plus `s` (speed-up 1).
    pub booted: Instant,
}

impl Vehicle {
    pub fn wire(&self) -> MutexGuard<'_, Wire> {
        self.wire.lock().unwrap()
    }

    /// Stops the vehicle; the wire stays readable (frames still in flight may land on it).
    pub async fn stop(self) -> (mxd_sitl::SimSummary, Arc<Mutex<Wire>>) {
        (self.sim.stop().await.unwrap(), self.wire)
    }

    /// The list as the vehicle stores it.
    pub async fn stored(&self, kind: ListKind) -> Vec<Item> {
        self.sim.stored(kind).await
    }

    /// Waits (in virtual time, at most `limit` of it) until the vehicle's state satisfies `pred`.
    pub async fn until(
        &self,
        what: &str,
        limit: Duration,
        pred: impl FnMut(&Snapshot) -> bool,
    ) -> Snapshot {
        let mut state = self.sim.state();
        match tokio::time::timeout(limit, state.wait_for(pred)).await {
            Ok(Ok(s)) => s.clone(),
            _ => panic!(
                "the vehicle never got to {what} within {limit:?}: {:?}",
                self.sim.snapshot()
            ),
        }
    }

    /// Waits until the vehicle is ready to arm and fly in position modes.
    pub async fn ready(&self) {
        let at = self.cfg.readiness().position_s;
        self.until("position readiness", Duration::from_secs(120), |s| {
            s.time_s >= at
        })
        .await;
    }
}

/// Boots `cfg` (speed-up 1) behind a tap and waits for the link to see it.
pub async fn start(cfg: SimConfig) -> (LinkHandle, LinkEvents, Vehicle) {
    start_with(cfg, LinkConfig::default()).await
}

pub async fn start_with(
    mut cfg: SimConfig,
    link_cfg: LinkConfig,
) -> (LinkHandle, LinkEvents, Vehicle) {
    cfg.speedup = 1.0;
    let (link, peer) = memory_pair(4096);
    let (to_sim, from_tap) = mpsc::channel(4096);
    let (to_tap, from_sim) = mpsc::channel(4096);
    let booted = Instant::now();
    let sim = mxd_sitl::spawn_memory(cfg.clone(), from_tap, to_tap);
    let wire = Arc::new(Mutex::new(Wire::default()));
    tap(peer, to_sim, from_sim, Arc::clone(&wire));
    let (handle, mut events) = Link::connect_memory(link, link_cfg).unwrap();
    loop {
        match tokio::time::timeout(Duration::from_secs(10), events.recv()).await {
            Ok(Some(LinkEvent::Up { .. })) => break,
            Ok(Some(_)) => continue,
            other => panic!("no link up: {other:?}"),
        }
    }
    let vehicle = Vehicle {
        sim,
        cfg,
        wire,
        booted,
    };
    (handle, events, vehicle)
}

fn record(into: &mut Vec<(MavHeader, MavMessage)>, chunk: &[u8]) {
    let mut p = FrameParser::new();
    p.push(chunk);
    while let Some(f) = p.next_frame() {
        if let Ok(m) = f.result {
            into.push(m);
        }
    }
}

fn tap(
    mut link_side: MemoryPeer,
    to_sim: mpsc::Sender<Vec<u8>>,
    mut from_sim: mpsc::Receiver<Vec<u8>>,
    wire: Arc<Mutex<Wire>>,
) {
    let up = Arc::clone(&wire);
    tokio::spawn(async move {
        while let Some(chunk) = link_side.rx.recv().await {
            record(&mut up.lock().unwrap().up, &chunk);
            if to_sim.send(chunk).await.is_err() {
                return;
            }
        }
    });
    let to_link = link_side.tx;
    tokio::spawn(async move {
        while let Some(chunk) = from_sim.recv().await {
            record(&mut wire.lock().unwrap().down, &chunk);
            if to_link.send(chunk).await.is_err() {
                return;
            }
        }
    });
}
