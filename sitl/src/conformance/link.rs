//! What a probe conversation runs over: the pure [`Sim`] stepped in-process, or a real autopilot
//! over TCP or UDP. Both tell time by the vehicle's own clock (time since boot), so a probe that
//! waits "3 s" waits 3 s of the vehicle's time whatever the speed-up or the machine's load.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{MavMessage, TIMESYNC_DATA};

use crate::config::SimConfig;
use crate::sim::Sim;

/// The probes speak as a ground station: MAV_GCS_SYSID's default and Mission Planner's component.
pub const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("vehicle link closed")]
    Closed,
    #[error("vehicle clock stalled: nothing new from the vehicle for {0:?} of wall time")]
    Stalled(Duration),
    #[error("i/o on the vehicle link: {0}")]
    Io(#[from] std::io::Error),
}

/// One vehicle on the other end of a conversation.
pub trait VehicleLink {
    /// Sends one message as [`GCS`].
    fn send(&mut self, msg: &MavMessage) -> Result<(), LinkError>;
    /// The next message (with its sender), or `None` once the vehicle's clock reaches `until_ms`.
    fn recv_until(&mut self, until_ms: u64) -> Result<Option<(MavHeader, MavMessage)>, LinkError>;
    /// The vehicle's time since boot as far as the link knows, in ms.
    fn now_ms(&self) -> u64;
}

/// The simulated vehicle, stepped in-process: deterministic and as fast as the CPU allows.
#[derive(Debug)]
pub struct SimLink {
    sim: Sim,
    queue: VecDeque<MavMessage>,
}

impl SimLink {
    pub fn new(cfg: &SimConfig) -> Self {
        let mut sim = Sim::new(cfg);
        let queue = sim.drain_outbox().into();
        SimLink { sim, queue }
    }

    pub fn sim(&self) -> &Sim {
        &self.sim
    }
}

const VEHICLE: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};

impl VehicleLink for SimLink {
    fn send(&mut self, msg: &MavMessage) -> Result<(), LinkError> {
        self.sim.handle(GCS, msg);
        self.queue.extend(self.sim.drain_outbox());
        Ok(())
    }

    fn recv_until(&mut self, until_ms: u64) -> Result<Option<(MavHeader, MavMessage)>, LinkError> {
        loop {
            if let Some(m) = self.queue.pop_front() {
                return Ok(Some((VEHICLE, m)));
            }
            if self.sim.time_ms() >= until_ms {
                return Ok(None);
            }
            self.sim.step();
            self.queue.extend(self.sim.drain_outbox());
        }
    }

    fn now_ms(&self) -> u64 {
        self.sim.time_ms()
    }
}

/// How a real vehicle is reached.
#[derive(Debug, Clone, Copy)]
pub enum NetTarget {
    /// ArduPilot SITL's SERIAL0: connect (it boots when the first client connects).
    TcpConnect(SocketAddr),
    /// PX4's onboard link: listen here; PX4 sends to it and we answer whoever sent.
    UdpListen(SocketAddr),
}

enum Writer {
    Tcp(TcpStream),
    Udp {
        sock: UdpSocket,
        peer: std::sync::Arc<std::sync::Mutex<Option<SocketAddr>>>,
    },
}

/// A real autopilot over the network. The vehicle's clock is the newest time it has reported
/// (SYSTEM_TIME, ATTITUDE, GLOBAL_POSITION_INT, TIMESYNC); the link pings TIMESYNC every few
/// milliseconds of wall time so the clock moves even when the vehicle streams nothing.
pub struct NetLink {
    writer: Writer,
    rx: mpsc::Receiver<(MavHeader, MavMessage)>,
    now_ms: u64,
    last_progress: Instant,
    last_ping: Instant,
    seq: u8,
    stall_after: Duration,
}

impl std::fmt::Debug for NetLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NetLink")
            .field("now_ms", &self.now_ms)
            .finish_non_exhaustive()
    }
}

const PING_EVERY: Duration = Duration::from_millis(10);

impl NetLink {
    /// Opens the link. TCP connects with retries for up to `wait`; UDP binds at once.
    pub fn open(target: NetTarget, wait: Duration) -> Result<Self, LinkError> {
        let (tx, rx) = mpsc::channel();
        let writer = match target {
            NetTarget::TcpConnect(addr) => {
                let deadline = Instant::now() + wait;
                let stream = loop {
                    match TcpStream::connect_timeout(&addr, Duration::from_secs(1)) {
                        Ok(s) => break s,
                        Err(e) if Instant::now() >= deadline => return Err(e.into()),
                        Err(_) => std::thread::sleep(Duration::from_millis(100)),
                    }
                };
                stream.set_nodelay(true)?;
                let reader = stream.try_clone()?;
                std::thread::spawn(move || read_stream(reader, tx));
                Writer::Tcp(stream)
            }
            NetTarget::UdpListen(addr) => {
                let sock = UdpSocket::bind(addr)?;
                let peer = std::sync::Arc::new(std::sync::Mutex::new(None));
                let reader = sock.try_clone()?;
                let peer2 = peer.clone();
                std::thread::spawn(move || read_datagrams(reader, peer2, tx));
                Writer::Udp { sock, peer }
            }
        };
        Ok(NetLink {
            writer,
            rx,
            now_ms: 0,
            last_progress: Instant::now(),
            last_ping: Instant::now(),
            seq: 0,
            stall_after: wait.max(Duration::from_secs(20)),
        })
    }

    fn write(&mut self, msg: &MavMessage) -> Result<(), LinkError> {
        let header = MavHeader {
            sequence: self.seq,
            ..GCS
        };
        self.seq = self.seq.wrapping_add(1);
        let mut buf = Vec::with_capacity(280);
        mavlink::write_v2_msg(&mut buf, header, msg)
            .map_err(|e| LinkError::Io(std::io::Error::other(e.to_string())))?;
        match &mut self.writer {
            Writer::Tcp(s) => s.write_all(&buf)?,
            Writer::Udp { sock, peer } => {
                let to = *peer.lock().map_err(|_| LinkError::Closed)?;
                if let Some(to) = to {
                    sock.send_to(&buf, to)?;
                }
            }
        }
        Ok(())
    }

    fn observe(&mut self, msg: &MavMessage) {
        let t = match msg {
            MavMessage::SYSTEM_TIME(m) => Some(u64::from(m.time_boot_ms)),
            MavMessage::ATTITUDE(m) => Some(u64::from(m.time_boot_ms)),
            MavMessage::GLOBAL_POSITION_INT(m) => Some(u64::from(m.time_boot_ms)),
            MavMessage::TIMESYNC(m) if m.tc1 != 0 => Some((m.tc1 / 1_000_000) as u64),
            MavMessage::TIMESYNC(m) => Some((m.ts1 / 1_000_000) as u64),
            _ => None,
        };
        if let Some(t) = t
            && t > self.now_ms
            && t < self.now_ms + 3_600_000
        {
            self.now_ms = t;
            self.last_progress = Instant::now();
        } else if let Some(t) = t
            && self.now_ms == 0
        {
            self.now_ms = t;
            self.last_progress = Instant::now();
        }
    }
}

fn read_stream(mut r: TcpStream, tx: mpsc::Sender<(MavHeader, MavMessage)>) {
    let mut buf = vec![0u8; 4096];
    let mut pending: Vec<u8> = Vec::new();
    loop {
        let n = match r.read(&mut buf) {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        pending.extend_from_slice(&buf[..n]);
        let consumed = parse_frames(&pending, &tx);
        pending.drain(..consumed);
    }
}

fn read_datagrams(
    sock: UdpSocket,
    peer: std::sync::Arc<std::sync::Mutex<Option<SocketAddr>>>,
    tx: mpsc::Sender<(MavHeader, MavMessage)>,
) {
    let mut buf = vec![0u8; 65536];
    loop {
        let Ok((n, from)) = sock.recv_from(&mut buf) else {
            continue;
        };
        if let Ok(mut p) = peer.lock() {
            *p = Some(from);
        }
        parse_frames(&buf[..n], &tx);
    }
}

/// Decodes every complete MAVLink 2 frame in `data`; returns how many bytes were used up.
/// Frames of unknown messages or with bad CRCs are skipped, as a ground station would.
fn parse_frames(data: &[u8], tx: &mpsc::Sender<(MavHeader, MavMessage)>) -> usize {
    let mut i = 0;
    while i < data.len() {
        if data[i] != 0xFD {
            i += 1;
            continue;
        }
        if data.len() < i + 10 {
            return i;
        }
        let len = usize::from(data[i + 1]);
        let signed = data[i + 2] & 0x01 != 0;
        let total = 10 + len + 2 + if signed { 13 } else { 0 };
        if data.len() < i + total {
            return i;
        }
        let mut reader = mavlink::MavlinkReader::new(&data[i..i + total]);
        if let Ok((h, m)) = reader.read_any_message::<MavMessage>() {
            let _ = tx.send((h, m));
        }
        i += total;
    }
    i
}

impl VehicleLink for NetLink {
    fn send(&mut self, msg: &MavMessage) -> Result<(), LinkError> {
        self.write(msg)
    }

    fn recv_until(&mut self, until_ms: u64) -> Result<Option<(MavHeader, MavMessage)>, LinkError> {
        loop {
            if self.now_ms >= until_ms {
                return Ok(None);
            }
            if self.last_ping.elapsed() >= PING_EVERY {
                self.last_ping = Instant::now();
                let wall_ns = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(1, |d| d.as_nanos() as i64);
                self.write(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: 0,
                    ts1: wall_ns,
                    target_system: 0,
                    target_component: 0,
                }))?;
            }
            match self.rx.recv_timeout(PING_EVERY) {
                Ok((h, m)) => {
                    // Our own TIMESYNC echoed back by nobody else would carry our wall clock.
                    if !(matches!(&m, MavMessage::TIMESYNC(_)) && h.system_id == GCS.system_id) {
                        self.observe(&m);
                    }
                    return Ok(Some((h, m)));
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if self.last_progress.elapsed() > self.stall_after {
                        return Err(LinkError::Stalled(self.stall_after));
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => return Err(LinkError::Closed),
            }
        }
    }

    fn now_ms(&self) -> u64 {
        self.now_ms
    }
}
