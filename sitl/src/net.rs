//! The network shell: binds UDP or TCP like ArduPilot SITL does (or takes a pair of in-memory
//! byte-chunk channels), paces the pure [`Sim`] in accelerated sim time (`speedup`), applies the
//! scenario's link faults and encodes/decodes MAVLink 2 with the `mavlink` crate. This is the
//! only module with sockets or a clock, and the clock is tokio's: under a paused tokio clock
//! (`#[tokio::test(start_paused = true)]`) a vehicle on the in-memory transport boots and flies
//! in virtual time, step by step, with no wall-clock wait.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{AsyncMavlinkReader, MavHeader, MavlinkReader};
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;

use crate::config::SimConfig;
use crate::faults::{Direction, LinkFaults};
use crate::mission::{Item, ListKind};
use crate::sim::{STEP_MS, Sim, Snapshot};

/// Where the vehicle talks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// Bind an ephemeral UDP port and send to this address; reply to whoever talks last.
    UdpOut(SocketAddr),
    /// Bind this UDP address; reply to whoever talked last (silent until then).
    UdpIn(SocketAddr),
    /// Listen on TCP; like ArduPilot SITL's port 5760 the vehicle boots when a client connects.
    TcpListen(SocketAddr),
}

impl std::str::FromStr for Endpoint {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (kind, addr) = s.split_once(':').with_context(|| {
            format!("endpoint {s:?}: expected udpout:ADDR, udpin:ADDR or tcp:ADDR")
        })?;
        let addr: SocketAddr = addr
            .parse()
            .with_context(|| format!("endpoint {s:?}: bad address"))?;
        match kind {
            "udpout" => Ok(Endpoint::UdpOut(addr)),
            "udpin" => Ok(Endpoint::UdpIn(addr)),
            "tcp" | "tcpin" => Ok(Endpoint::TcpListen(addr)),
            other => anyhow::bail!("endpoint {s:?}: unknown kind {other:?}"),
        }
    }
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct SimSummary {
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub rx_messages: u64,
    pub tx_messages: u64,
    pub dropped_uplink: u64,
    pub dropped_downlink: u64,
    /// Frames refused by MAVLink 2 signing (unsigned or badly signed once a key is set).
    pub refused_frames: u64,
    pub final_state: Snapshot,
}

/// A vehicle running in the background (see [`spawn`] and [`spawn_memory`]).
#[derive(Debug)]
pub struct SimHandle {
    /// `None` on the in-memory transport.
    local_addr: Option<SocketAddr>,
    state: watch::Receiver<Snapshot>,
    queries: mpsc::Sender<Query>,
    stop: Option<oneshot::Sender<()>>,
    join: tokio::task::JoinHandle<anyhow::Result<SimSummary>>,
}

/// A question for the running vehicle, answered between two steps.
#[derive(Debug)]
enum Query {
    Stored {
        kind: ListKind,
        reply: oneshot::Sender<Vec<Item>>,
    },
    /// A key set over the vehicle's USB port (SERIAL0), where ArduPilot takes
    /// SETUP_SIGNING unsigned whatever key it holds.
    SetupSigning {
        key: [u8; 32],
        initial_timestamp: u64,
        reply: oneshot::Sender<()>,
    },
}

impl SimHandle {
    /// The address the vehicle's socket is bound to (connect or send here).
    ///
    /// # Panics
    ///
    /// On a vehicle started with [`spawn_memory`], which has no socket.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
            .expect("a vehicle on the in-memory transport has no socket address")
    }

    /// The list of `kind` as the vehicle stores it now (ArduPilot's mission slot 0 holds what
    /// was uploaded there; a download shows the home instead). Empty once the vehicle stopped.
    pub async fn stored(&self, kind: ListKind) -> Vec<Item> {
        let (reply, answer) = oneshot::channel();
        if self
            .queries
            .send(Query::Stored { kind, reply })
            .await
            .is_err()
        {
            return Vec::new();
        }
        answer.await.unwrap_or_default()
    }
    /// Sets a MAVLink 2 signing key as a ground station on the vehicle's USB
    /// port would (SETUP_SIGNING; refused while armed, as ArduPilot does):
    /// from then on the vehicle signs every frame and takes only frames
    /// signed with that key on its link.
    pub async fn setup_signing(&self, key: [u8; 32], initial_timestamp: u64) {
        let (reply, done) = oneshot::channel();
        let query = Query::SetupSigning {
            key,
            initial_timestamp,
            reply,
        };
        if self.queries.send(query).await.is_ok() {
            let _ = done.await;
        }
    }

    /// A receiver of state snapshots, updated every few sim steps.
    pub fn state(&self) -> watch::Receiver<Snapshot> {
        self.state.clone()
    }
    pub fn snapshot(&self) -> Snapshot {
        self.state.borrow().clone()
    }
    /// Stops the vehicle and returns its summary.
    pub async fn stop(mut self) -> anyhow::Result<SimSummary> {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        self.join.await.context("sim task panicked")?
    }
}

enum Link {
    Udp {
        sock: Arc<UdpSocket>,
        peer: Option<SocketAddr>,
    },
    Tcp {
        writer: Option<tokio::net::tcp::OwnedWriteHalf>,
    },
    /// One chunk per frame, like a datagram; a full channel drops the frame.
    Memory { to_client: mpsc::Sender<Vec<u8>> },
}

struct Inbound {
    header: MavHeader,
    msg: MavMessage,
    /// The whole frame, for the signature check.
    raw: Vec<u8>,
    from: Option<SocketAddr>,
}

/// A CRC-checked frame as a message, if this dialect decodes it.
fn inbound(raw: &mavlink::MAVLinkMessageRaw, from: Option<SocketAddr>) -> Option<Inbound> {
    let msg =
        <MavMessage as mavlink::Message>::parse(raw.version(), raw.message_id(), raw.payload())
            .ok()?;
    let header = MavHeader {
        system_id: raw.system_id(),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    let bytes = match raw {
        mavlink::MAVLinkMessageRaw::V1(r) => r.raw_bytes().to_vec(),
        mavlink::MAVLinkMessageRaw::V2(r) => r.raw_bytes().to_vec(),
    };
    Some(Inbound {
        header,
        msg,
        raw: bytes,
        from,
    })
}

struct Bound {
    local_addr: Option<SocketAddr>,
    link: Link,
    inbound: mpsc::Receiver<Inbound>,
    /// TCP only: new client connections.
    accepted: Option<mpsc::Receiver<tokio::net::tcp::OwnedWriteHalf>>,
}

async fn bind(endpoint: Endpoint) -> anyhow::Result<Bound> {
    let (tx, rx) = mpsc::channel::<Inbound>(1024);
    match endpoint {
        Endpoint::UdpOut(_) | Endpoint::UdpIn(_) => {
            let (bind_addr, peer) = match endpoint {
                Endpoint::UdpOut(addr) => {
                    let any: SocketAddr = if addr.is_ipv4() {
                        "0.0.0.0:0"
                    } else {
                        "[::]:0"
                    }
                    .parse()?;
                    (any, Some(addr))
                }
                Endpoint::UdpIn(addr) => (addr, None),
                Endpoint::TcpListen(_) => unreachable!("matched above"),
            };
            let sock = Arc::new(
                UdpSocket::bind(bind_addr)
                    .await
                    .with_context(|| format!("bind UDP {bind_addr}"))?,
            );
            let local_addr = sock.local_addr()?;
            let rsock = sock.clone();
            tokio::spawn(async move {
                let mut buf = vec![0u8; 65536];
                loop {
                    let Ok((n, from)) = rsock.recv_from(&mut buf).await else {
                        // ICMP port-unreachable surfaces as an error on some OSes; keep listening.
                        tokio::task::yield_now().await;
                        continue;
                    };
                    for inbound in decode_datagram(&buf[..n], Some(from)) {
                        if tx.send(inbound).await.is_err() {
                            return;
                        }
                    }
                }
            });
            Ok(Bound {
                local_addr: Some(local_addr),
                link: Link::Udp { sock, peer },
                inbound: rx,
                accepted: None,
            })
        }
        Endpoint::TcpListen(addr) => {
            let listener = TcpListener::bind(addr)
                .await
                .with_context(|| format!("listen TCP {addr}"))?;
            let local_addr = listener.local_addr()?;
            let (acc_tx, acc_rx) = mpsc::channel(4);
            tokio::spawn(async move {
                loop {
                    let Ok((stream, _)) = listener.accept().await else {
                        continue;
                    };
                    let _ = stream.set_nodelay(true);
                    let (r, w) = stream.into_split();
                    if acc_tx.send(w).await.is_err() {
                        return;
                    }
                    let tx = tx.clone();
                    tokio::spawn(read_tcp(r, tx));
                }
            });
            Ok(Bound {
                local_addr: Some(local_addr),
                link: Link::Tcp { writer: None },
                inbound: rx,
                accepted: Some(acc_rx),
            })
        }
    }
}

/// The frames of one datagram (or in-memory chunk); undecodable ones are skipped, as the
/// autopilots skip them.
fn decode_datagram(bytes: &[u8], from: Option<SocketAddr>) -> Vec<Inbound> {
    let mut reader = MavlinkReader::new(bytes);
    let mut out = Vec::new();
    for _ in 0..64 {
        match reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => out.extend(inbound(&raw, from)),
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Err(_) => continue,
        }
    }
    out
}

fn bind_memory(
    mut from_client: mpsc::Receiver<Vec<u8>>,
    to_client: mpsc::Sender<Vec<u8>>,
) -> Bound {
    let (tx, rx) = mpsc::channel::<Inbound>(1024);
    tokio::spawn(async move {
        while let Some(chunk) = from_client.recv().await {
            for inbound in decode_datagram(&chunk, None) {
                if tx.send(inbound).await.is_err() {
                    return;
                }
            }
        }
    });
    Bound {
        local_addr: None,
        link: Link::Memory { to_client },
        inbound: rx,
        accepted: None,
    }
}

async fn read_tcp(r: tokio::net::tcp::OwnedReadHalf, tx: mpsc::Sender<Inbound>) {
    let mut reader = AsyncMavlinkReader::new(r);
    loop {
        match reader.read_any_raw_message::<MavMessage>().await {
            Ok(raw) => {
                let Some(m) = inbound(&raw, None) else {
                    continue;
                };
                if tx.send(m).await.is_err() {
                    return;
                }
            }
            Err(mavlink::error::MessageReadError::Io(_)) => return,
            Err(_) => continue,
        }
    }
}

/// Runs a vehicle until `shutdown` fires (or its sender is dropped).
pub async fn run(
    cfg: SimConfig,
    endpoint: Endpoint,
    shutdown: oneshot::Receiver<()>,
) -> anyhow::Result<SimSummary> {
    let bound = bind(endpoint).await?;
    let sim = Sim::new(&cfg);
    let (state_tx, _state_rx) = watch::channel(sim.snapshot());
    let (_queries, queries_rx) = mpsc::channel(1);
    drive(cfg, bound, sim, shutdown, state_tx, queries_rx).await
}

/// Binds the endpoint and runs the vehicle in a background task.
pub async fn spawn(cfg: SimConfig, endpoint: Endpoint) -> anyhow::Result<SimHandle> {
    let bound = bind(endpoint).await?;
    Ok(spawn_bound(cfg, bound))
}

/// Runs the vehicle in a background task on a pair of in-memory channels: every chunk from
/// `from_client` is one or more whole MAVLink frames (as a datagram is), and every frame the
/// vehicle sends is one chunk on `to_client` (dropped, as on a lossy link, when the channel is
/// full). The vehicle boots at once and stops when `from_client` closes or on
/// [`SimHandle::stop`]. With `speedup` 1 under a paused tokio clock it runs in virtual time.
/// Must be called inside a tokio runtime.
pub fn spawn_memory(
    cfg: SimConfig,
    from_client: mpsc::Receiver<Vec<u8>>,
    to_client: mpsc::Sender<Vec<u8>>,
) -> SimHandle {
    spawn_bound(cfg, bind_memory(from_client, to_client))
}

fn spawn_bound(cfg: SimConfig, bound: Bound) -> SimHandle {
    let local_addr = bound.local_addr;
    let sim = Sim::new(&cfg);
    let (state_tx, state_rx) = watch::channel(sim.snapshot());
    let (stop_tx, stop_rx) = oneshot::channel();
    let (queries, queries_rx) = mpsc::channel(8);
    let join = tokio::spawn(drive(cfg, bound, sim, stop_rx, state_tx, queries_rx));
    SimHandle {
        local_addr,
        state: state_rx,
        queries,
        stop: Some(stop_tx),
        join,
    }
}

struct Counters {
    rx: u64,
    tx: u64,
    seq: u8,
}

/// Writes one frame, in pieces of `chunk` bytes when a scenario asks for it.
async fn write_frame(
    w: &mut tokio::net::tcp::OwnedWriteHalf,
    frame: &[u8],
    chunk: Option<usize>,
) -> std::io::Result<()> {
    let Some(n) = chunk else {
        return w.write_all(frame).await;
    };
    for piece in frame.chunks(n) {
        w.write_all(piece).await?;
        w.flush().await?;
        tokio::task::yield_now().await;
    }
    Ok(())
}

async fn send_all(
    link: &mut Link,
    msgs: Vec<MavMessage>,
    faults: &mut LinkFaults,
    sim: &mut Sim,
    c: &mut Counters,
) {
    let now_s = sim.time_s();
    for msg in msgs {
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: c.seq,
        };
        c.seq = c.seq.wrapping_add(1);
        let id = mavlink::Message::message_id(&msg);
        if faults.drops(Direction::Downlink, now_s, id) {
            continue;
        }
        let mut buf = Vec::with_capacity(280);
        if mavlink::write_v2_msg(&mut buf, header, &msg).is_err() {
            continue;
        }
        let mut buf = sim.sign_frame(buf);
        faults.corrupt(id, &mut buf);
        match link {
            Link::Udp {
                sock,
                peer: Some(peer),
            } => {
                if sock.send_to(&buf, *peer).await.is_ok() {
                    c.tx += 1;
                }
            }
            Link::Udp { peer: None, .. } => {}
            Link::Tcp { writer } => {
                if let Some(w) = writer {
                    if write_frame(w, &buf, faults.write_chunk_bytes).await.is_ok() {
                        c.tx += 1;
                    } else {
                        *writer = None;
                    }
                }
            }
            Link::Memory { to_client } => {
                if to_client.try_send(buf).is_ok() {
                    c.tx += 1;
                }
            }
        }
    }
}

async fn drive(
    cfg: SimConfig,
    mut bound: Bound,
    mut sim: Sim,
    mut shutdown: oneshot::Receiver<()>,
    state_tx: watch::Sender<Snapshot>,
    mut queries: mpsc::Receiver<Query>,
) -> anyhow::Result<SimSummary> {
    let mut faults = LinkFaults::new(&cfg.scenario.link, cfg.seed);
    let mut c = Counters {
        rx: 0,
        tx: 0,
        seq: 0,
    };
    let speedup = if cfg.speedup > 0.0 { cfg.speedup } else { 1.0 };
    let wall_start = std::time::Instant::now();

    // TCP: the vehicle does not boot until a client connects.
    if let Some(acc) = bound.accepted.as_mut() {
        tokio::select! {
            w = acc.recv() => {
                if let (Some(w), Link::Tcp { writer }) = (w, &mut bound.link) {
                    *writer = Some(w);
                }
            }
            _ = &mut shutdown => return Ok(summary(&sim, &faults, &c, wall_start)),
        }
    }
    let boot = Instant::now();
    let boot_msgs = sim.drain_outbox();
    send_all(&mut bound.link, boot_msgs, &mut faults, &mut sim, &mut c).await;

    loop {
        // Catch sim time up with wall time × speedup (bounded batch so I/O keeps flowing).
        let target_ms = if speedup.is_infinite() {
            sim.time_ms() + 50 * STEP_MS
        } else {
            // A microsecond of slack: the wake-up at `next_wall` below must step even when
            // float rounding puts it a hair early (under a paused clock no later wake-up comes).
            (boot.elapsed().as_secs_f64() * speedup * 1000.0 + 1e-3) as u64
        };
        let mut batch = 0;
        while sim.time_ms() + STEP_MS <= target_ms && batch < 500 {
            sim.step();
            batch += 1;
            let out = sim.drain_outbox();
            if !out.is_empty() {
                send_all(&mut bound.link, out, &mut faults, &mut sim, &mut c).await;
            }
            if sim.time_ms().is_multiple_of(5 * STEP_MS) {
                state_tx.send_replace(sim.snapshot());
            }
            if faults.disconnect_due(sim.time_s())
                && let Link::Tcp { writer } = &mut bound.link
            {
                // Dropping the write half sends FIN; the client's next read sees the end.
                *writer = None;
            }
        }
        let next_wall = if speedup.is_infinite() {
            Instant::now()
        } else {
            boot + Duration::from_secs_f64((sim.time_ms() + STEP_MS) as f64 / 1000.0 / speedup)
        };
        let accepted = async {
            match bound.accepted.as_mut() {
                Some(a) => a.recv().await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            biased;
            _ = &mut shutdown => break,
            w = accepted => {
                if let (Some(w), Link::Tcp { writer }) = (w, &mut bound.link) {
                    *writer = Some(w);
                }
            }
            Some(q) = queries.recv() => match q {
                Query::Stored { kind, reply } => {
                    let _ = reply.send(sim.stored(kind).to_vec());
                }
                Query::SetupSigning { key, initial_timestamp, reply } => {
                    sim.setup_signing(key, initial_timestamp);
                    let out = sim.drain_outbox();
                    send_all(&mut bound.link, out, &mut faults, &mut sim, &mut c).await;
                    let _ = reply.send(());
                }
            },
            m = bound.inbound.recv() => {
                let Some(m) = m else { break };
                if faults.drops(Direction::Uplink, sim.time_s(), mavlink::Message::message_id(&m.msg)) {
                    continue;
                }
                // Refused before it is read, and the sender not learnt: an
                // unsigned frame does not move the vehicle's replies either.
                if sim.accept_frame(&m.raw).is_err() {
                    continue;
                }
                c.rx += 1;
                if let (Link::Udp { peer, .. }, Some(from)) = (&mut bound.link, m.from) {
                    *peer = Some(from);
                }
                sim.handle(m.header, &m.msg);
                let out = sim.drain_outbox();
                send_all(&mut bound.link, out, &mut faults, &mut sim, &mut c).await;
            }
            _ = tokio::time::sleep_until(next_wall) => {}
        }
        if speedup.is_infinite() {
            tokio::task::yield_now().await;
        }
    }
    state_tx.send_replace(sim.snapshot());
    Ok(summary(&sim, &faults, &c, wall_start))
}

fn summary(
    sim: &Sim,
    faults: &LinkFaults,
    c: &Counters,
    wall_start: std::time::Instant,
) -> SimSummary {
    SimSummary {
        sim_time_s: sim.time_s(),
        wall_time_s: wall_start.elapsed().as_secs_f64(),
        rx_messages: c.rx,
        tx_messages: c.tx,
        dropped_uplink: faults.dropped_uplink,
        dropped_downlink: faults.dropped_downlink,
        refused_frames: sim.signing().refused,
        final_state: sim.snapshot(),
    }
}
