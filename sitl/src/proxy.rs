//! A lossy MAVLink proxy between a client and a vehicle, for tests against
//! real autopilots.
//!
//! A radio link loses whole frames, not bytes, so the proxy cuts each
//! direction's stream into MAVLink v1/v2 frames (by length, not by CRC: a
//! damaged frame is forwarded as it came) and drops each frame with that
//! direction's probability, from its own seeded generator so a seed replays
//! the same losses for the same traffic. An outage switch drops everything
//! both ways while it is on. TCP: the proxy listens for clients and opens one
//! upstream connection per client (ArduPilot SITL's serial ports), closing
//! the pair when either side goes, so a reconnecting client gets a fresh
//! upstream. UDP: datagrams from the last client go upstream, replies go back
//! to it; a datagram keeps whichever of its frames survive.
//!
//! ```no_run
//! # async fn demo() -> std::io::Result<()> {
//! use mxd_sitl::proxy::{Proxy, ProxyConfig, ProxyEndpoint};
//! let proxy = Proxy::spawn(ProxyConfig {
//!     listen: ProxyEndpoint::Tcp("127.0.0.1:0".parse().unwrap()),
//!     upstream: ProxyEndpoint::Tcp("127.0.0.1:5760".parse().unwrap()),
//!     loss_to_vehicle: 0.2,
//!     loss_from_vehicle: 0.2,
//!     seed: 1,
//! })
//! .await?;
//! let connect_to = proxy.local_addr();
//! proxy.set_outage(true);
//! # Ok(()) }
//! ```

use std::io;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::task::JoinSet;

/// Where the proxy listens or what it connects to.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum ProxyEndpoint {
    Tcp(SocketAddr),
    Udp(SocketAddr),
}

impl ProxyEndpoint {
    /// `tcp:HOST:PORT` or `udp:HOST:PORT` (HOST an IP address).
    pub fn parse(s: &str) -> Result<ProxyEndpoint, String> {
        let (kind, addr) = s
            .split_once(':')
            .ok_or_else(|| format!("{s:?}: expected tcp:HOST:PORT or udp:HOST:PORT"))?;
        let parse = || {
            addr.parse::<SocketAddr>()
                .map_err(|e| format!("{s:?}: address {addr:?}: {e}"))
        };
        match kind {
            "tcp" => Ok(ProxyEndpoint::Tcp(parse()?)),
            "udp" => Ok(ProxyEndpoint::Udp(parse()?)),
            other => Err(format!("{s:?}: unknown transport {other:?} (tcp or udp)")),
        }
    }

    fn addr(self) -> SocketAddr {
        match self {
            ProxyEndpoint::Tcp(a) | ProxyEndpoint::Udp(a) => a,
        }
    }
}

#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ProxyConfig {
    /// Where clients connect (port 0 picks a free one; see `ProxyHandle::local_addr`).
    pub listen: ProxyEndpoint,
    /// The vehicle.
    pub upstream: ProxyEndpoint,
    /// Probability in [0, 1] that a frame from the client is dropped.
    pub loss_to_vehicle: f64,
    /// Probability in [0, 1] that a frame from the vehicle is dropped.
    pub loss_from_vehicle: f64,
    pub seed: u64,
}

/// Counters for one direction.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct DirectionStats {
    /// Whole frames seen.
    pub frames: u64,
    /// Frames dropped (loss or outage).
    pub dropped: u64,
    /// Of those, dropped because of the outage switch.
    pub dropped_in_outage: u64,
    /// Bytes forwarded.
    pub bytes_forwarded: u64,
    /// Bytes outside any frame (forwarded untouched).
    pub stray_bytes: u64,
}

#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct ProxyStats {
    pub to_vehicle: DirectionStats,
    pub from_vehicle: DirectionStats,
    /// TCP client connections accepted (UDP: always 0).
    pub connections: u64,
    /// Upstream TCP connections that could not be opened.
    pub upstream_failures: u64,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum Direction {
    ToVehicle,
    FromVehicle,
}

#[derive(Debug)]
struct Shared {
    outage: AtomicBool,
    /// f64 bits, indexed by `Direction as usize`.
    loss: [AtomicU64; 2],
    rngs: [Mutex<SmallRng>; 2],
    stats: Mutex<ProxyStats>,
}

impl Shared {
    fn lock_stats(&self) -> std::sync::MutexGuard<'_, ProxyStats> {
        self.stats.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Keeps the frames that survive; returns the bytes to forward.
    fn filter(&self, dir: Direction, chunks: Vec<Chunk>) -> Vec<u8> {
        let loss = f64::from_bits(self.loss[dir as usize].load(Ordering::Relaxed));
        let outage = self.outage.load(Ordering::Relaxed);
        let mut out = Vec::new();
        let mut seen = DirectionStats::default();
        let mut rng = self.rngs[dir as usize]
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        for chunk in chunks {
            match chunk {
                Chunk::Frame(bytes) => {
                    seen.frames += 1;
                    // Draw for every frame, outage or not, so a seed's loss
                    // pattern does not depend on when the outage was flipped.
                    let lost = rng.random_bool(loss);
                    if outage {
                        seen.dropped += 1;
                        seen.dropped_in_outage += 1;
                    } else if lost {
                        seen.dropped += 1;
                    } else {
                        out.extend_from_slice(&bytes);
                    }
                }
                Chunk::Stray(bytes) => {
                    seen.stray_bytes += bytes.len() as u64;
                    if !outage {
                        out.extend_from_slice(&bytes);
                    }
                }
            }
        }
        drop(rng);
        seen.bytes_forwarded = out.len() as u64;
        let mut stats = self.lock_stats();
        let s = match dir {
            Direction::ToVehicle => &mut stats.to_vehicle,
            Direction::FromVehicle => &mut stats.from_vehicle,
        };
        s.frames += seen.frames;
        s.dropped += seen.dropped;
        s.dropped_in_outage += seen.dropped_in_outage;
        s.bytes_forwarded += seen.bytes_forwarded;
        s.stray_bytes += seen.stray_bytes;
        out
    }
}

/// A piece of one direction's byte stream.
#[derive(Debug, PartialEq, Eq)]
enum Chunk {
    Frame(Vec<u8>),
    Stray(Vec<u8>),
}

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;

/// Cuts a byte stream into MAVLink frames by their length fields.
#[derive(Debug, Default)]
struct Framer {
    buf: Vec<u8>,
}

impl Framer {
    fn push(&mut self, bytes: &[u8]) -> Vec<Chunk> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        let mut at = 0;
        while at < self.buf.len() {
            let rest = &self.buf[at..];
            match rest.iter().position(|b| *b == STX_V1 || *b == STX_V2) {
                Some(0) => {}
                Some(n) => {
                    out.push(Chunk::Stray(rest[..n].to_vec()));
                    at += n;
                    continue;
                }
                None => {
                    out.push(Chunk::Stray(rest.to_vec()));
                    at = self.buf.len();
                    break;
                }
            }
            let need = match rest {
                [STX_V2, len, flags, ..] => {
                    12 + usize::from(*len) + if flags & 1 != 0 { 13 } else { 0 }
                }
                [STX_V1, len, ..] => 8 + usize::from(*len),
                _ => break,
            };
            if rest.len() < need {
                break;
            }
            out.push(Chunk::Frame(rest[..need].to_vec()));
            at += need;
        }
        self.buf.drain(..at);
        out
    }

    /// What is left at the end of a datagram is no frame.
    fn flush(&mut self) -> Option<Chunk> {
        (!self.buf.is_empty()).then(|| Chunk::Stray(std::mem::take(&mut self.buf)))
    }
}

/// Starts proxies.
#[derive(Debug)]
pub struct Proxy;

impl Proxy {
    /// Binds the listening side and starts forwarding in the background.
    pub async fn spawn(cfg: ProxyConfig) -> io::Result<ProxyHandle> {
        for (name, p) in [
            ("loss_to_vehicle", cfg.loss_to_vehicle),
            ("loss_from_vehicle", cfg.loss_from_vehicle),
        ] {
            check_probability(name, p)?;
        }
        let shared = Arc::new(Shared {
            outage: AtomicBool::new(false),
            loss: [
                AtomicU64::new(cfg.loss_to_vehicle.to_bits()),
                AtomicU64::new(cfg.loss_from_vehicle.to_bits()),
            ],
            rngs: [
                Mutex::new(SmallRng::seed_from_u64(cfg.seed)),
                Mutex::new(SmallRng::seed_from_u64(cfg.seed ^ 0x9E37_79B9_7F4A_7C15)),
            ],
            stats: Mutex::new(ProxyStats::default()),
        });
        let mut tasks = JoinSet::new();
        let local_addr = match (cfg.listen, cfg.upstream) {
            (ProxyEndpoint::Tcp(listen), ProxyEndpoint::Tcp(upstream)) => {
                let listener = TcpListener::bind(listen).await?;
                let local = listener.local_addr()?;
                tasks.spawn(serve_tcp(listener, upstream, Arc::clone(&shared)));
                local
            }
            (ProxyEndpoint::Udp(listen), ProxyEndpoint::Udp(upstream)) => {
                let client_side = UdpSocket::bind(listen).await?;
                let local = client_side.local_addr()?;
                let bind: SocketAddr = if upstream.is_ipv4() {
                    "127.0.0.1:0".parse().unwrap_or(upstream)
                } else {
                    "[::1]:0".parse().unwrap_or(upstream)
                };
                let vehicle_side = UdpSocket::bind(bind).await?;
                vehicle_side.connect(upstream).await?;
                tasks.spawn(serve_udp(client_side, vehicle_side, Arc::clone(&shared)));
                local
            }
            (l, u) => {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!("proxy: listen {l:?} and upstream {u:?} must both be TCP or both UDP"),
                ));
            }
        };
        Ok(ProxyHandle {
            shared,
            local_addr,
            upstream: cfg.upstream.addr(),
            tasks,
        })
    }
}

fn check_probability(name: &str, p: f64) -> io::Result<()> {
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("proxy: {name} = {p} is not a probability in [0, 1]"),
        ))
    }
}

/// A running proxy; stops when dropped or shut down.
#[derive(Debug)]
pub struct ProxyHandle {
    shared: Arc<Shared>,
    local_addr: SocketAddr,
    upstream: SocketAddr,
    tasks: JoinSet<()>,
}

impl ProxyHandle {
    /// Where clients connect.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    pub fn upstream_addr(&self) -> SocketAddr {
        self.upstream
    }

    /// While on, every frame both ways is dropped (the link is out).
    pub fn set_outage(&self, on: bool) {
        self.shared.outage.store(on, Ordering::Relaxed);
    }

    pub fn outage(&self) -> bool {
        self.shared.outage.load(Ordering::Relaxed)
    }

    /// New loss probabilities, from the next frame on. Values outside [0, 1] are refused.
    pub fn set_loss(&self, to_vehicle: f64, from_vehicle: f64) -> io::Result<()> {
        check_probability("loss_to_vehicle", to_vehicle)?;
        check_probability("loss_from_vehicle", from_vehicle)?;
        self.shared.loss[Direction::ToVehicle as usize]
            .store(to_vehicle.to_bits(), Ordering::Relaxed);
        self.shared.loss[Direction::FromVehicle as usize]
            .store(from_vehicle.to_bits(), Ordering::Relaxed);
        Ok(())
    }

    pub fn stats(&self) -> ProxyStats {
        *self.shared.lock_stats()
    }

    /// Stops forwarding and closes every connection.
    pub async fn shutdown(mut self) {
        self.tasks.abort_all();
        while self.tasks.join_next().await.is_some() {}
    }
}

async fn serve_tcp(listener: TcpListener, upstream: SocketAddr, shared: Arc<Shared>) {
    let mut sessions = JoinSet::new();
    loop {
        let Ok((client, from)) = listener.accept().await else {
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        };
        shared.lock_stats().connections += 1;
        let vehicle = match connect_upstream(upstream).await {
            Ok(v) => v,
            Err(e) => {
                tracing::warn!("proxy: client {from}: upstream {upstream}: {e}");
                shared.lock_stats().upstream_failures += 1;
                continue;
            }
        };
        client.set_nodelay(true).ok();
        vehicle.set_nodelay(true).ok();
        sessions.spawn(tcp_session(client, vehicle, Arc::clone(&shared)));
        while sessions.try_join_next().is_some() {}
    }
}

/// A few quick attempts: SITL may be busy accepting its previous client's close.
async fn connect_upstream(upstream: SocketAddr) -> io::Result<TcpStream> {
    let mut last = None;
    for attempt in 0..5u32 {
        match tokio::time::timeout(Duration::from_secs(2), TcpStream::connect(upstream)).await {
            Ok(Ok(s)) => return Ok(s),
            Ok(Err(e)) => last = Some(e),
            Err(_) => last = Some(io::Error::new(io::ErrorKind::TimedOut, "connect timed out")),
        }
        tokio::time::sleep(Duration::from_millis(100 * u64::from(attempt + 1))).await;
    }
    Err(last.unwrap_or_else(|| io::Error::other("no attempt made")))
}

async fn tcp_session(client: TcpStream, vehicle: TcpStream, shared: Arc<Shared>) {
    let (client_rx, client_tx) = client.into_split();
    let (vehicle_rx, vehicle_tx) = vehicle.into_split();
    // Either direction ending (EOF or error) ends the pair; dropping the
    // halves closes both sockets.
    tokio::select! {
        _ = pump(client_rx, vehicle_tx, Direction::ToVehicle, Arc::clone(&shared)) => {}
        _ = pump(vehicle_rx, client_tx, Direction::FromVehicle, shared) => {}
    }
}

async fn pump(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    dir: Direction,
    shared: Arc<Shared>,
) {
    let mut framer = Framer::default();
    let mut buf = vec![0u8; 16 * 1024];
    loop {
        let n = match from.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        let out = shared.filter(dir, framer.push(&buf[..n]));
        if !out.is_empty() && to.write_all(&out).await.is_err() {
            return;
        }
    }
}

async fn serve_udp(client_side: UdpSocket, vehicle_side: UdpSocket, shared: Arc<Shared>) {
    let mut client: Option<SocketAddr> = None;
    let mut up_buf = vec![0u8; 65_536];
    let mut down_buf = vec![0u8; 65_536];
    loop {
        tokio::select! {
            got = client_side.recv_from(&mut up_buf) => {
                let Ok((n, from)) = got else { continue };
                client = Some(from);
                let out = datagram(&shared, Direction::ToVehicle, &up_buf[..n]);
                if !out.is_empty() {
                    // The vehicle not listening yet shows up as an error here; keep going.
                    let _ = vehicle_side.send(&out).await;
                }
            }
            got = vehicle_side.recv(&mut down_buf) => {
                let Ok(n) = got else { continue };
                let Some(to) = client else { continue };
                let out = datagram(&shared, Direction::FromVehicle, &down_buf[..n]);
                if !out.is_empty() {
                    let _ = client_side.send_to(&out, to).await;
                }
            }
        }
    }
}

fn datagram(shared: &Shared, dir: Direction, bytes: &[u8]) -> Vec<u8> {
    let mut framer = Framer::default();
    let mut chunks = framer.push(bytes);
    chunks.extend(framer.flush());
    shared.filter(dir, chunks)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v2(payload_len: u8, signed: bool) -> Vec<u8> {
        let mut f = vec![STX_V2, payload_len, u8::from(signed), 0, 0, 1, 1, 0, 0, 0];
        f.extend(std::iter::repeat_n(0xAA, usize::from(payload_len) + 2));
        if signed {
            f.extend([0x55; 13]);
        }
        f
    }

    fn v1(payload_len: u8) -> Vec<u8> {
        let mut f = vec![STX_V1, payload_len, 0, 1, 1, 0];
        f.extend(std::iter::repeat_n(0xBB, usize::from(payload_len) + 2));
        f
    }

    #[test]
    fn framer_cuts_v1_v2_and_signed_frames_across_reads() {
        let mut stream = vec![0x00, 0x11];
        let frames = [v2(9, false), v1(5), v2(20, true)];
        for f in &frames {
            stream.extend_from_slice(f);
        }
        let mut framer = Framer::default();
        let mut got = Vec::new();
        for piece in stream.chunks(7) {
            got.extend(framer.push(piece));
        }
        assert_eq!(got[0], Chunk::Stray(vec![0x00, 0x11]));
        let cut: Vec<&Vec<u8>> = got
            .iter()
            .filter_map(|c| match c {
                Chunk::Frame(f) => Some(f),
                Chunk::Stray(_) => None,
            })
            .collect();
        assert_eq!(cut, frames.iter().collect::<Vec<_>>());
        assert_eq!(framer.flush(), None);
    }

    fn shared(loss: f64, seed: u64) -> Shared {
        Shared {
            outage: AtomicBool::new(false),
            loss: [
                AtomicU64::new(loss.to_bits()),
                AtomicU64::new(0f64.to_bits()),
            ],
            rngs: [
                Mutex::new(SmallRng::seed_from_u64(seed)),
                Mutex::new(SmallRng::seed_from_u64(seed)),
            ],
            stats: Mutex::new(ProxyStats::default()),
        }
    }

    #[test]
    fn loss_drops_whole_frames_at_the_configured_rate_and_a_seed_replays_it() {
        let frames: Vec<Chunk> = (0..10_000).map(|_| Chunk::Frame(v2(9, false))).collect();
        let a = shared(0.2, 42);
        let out = a.filter(Direction::ToVehicle, frames);
        let st = a.lock_stats().to_vehicle;
        assert_eq!(out.len() % v2(9, false).len(), 0, "only whole frames pass");
        assert_eq!(st.frames, 10_000);
        assert!((1_800..2_200).contains(&st.dropped), "{st:?}");
        let b = shared(0.2, 42);
        let again = b.filter(
            Direction::ToVehicle,
            (0..10_000).map(|_| Chunk::Frame(v2(9, false))).collect(),
        );
        assert_eq!(out, again, "same seed, same losses");
    }

    #[test]
    fn outage_drops_everything() {
        let s = shared(0.0, 1);
        s.outage.store(true, Ordering::Relaxed);
        let out = s.filter(
            Direction::ToVehicle,
            vec![Chunk::Frame(v1(3)), Chunk::Stray(vec![1, 2])],
        );
        assert!(out.is_empty());
        assert_eq!(s.lock_stats().to_vehicle.dropped_in_outage, 1);
    }

    #[test]
    fn endpoints_parse_or_say_why_not() {
        assert_eq!(
            ProxyEndpoint::parse("tcp:127.0.0.1:5760"),
            Ok(ProxyEndpoint::Tcp("127.0.0.1:5760".parse().unwrap()))
        );
        assert!(
            ProxyEndpoint::parse("serial:/dev/tty")
                .unwrap_err()
                .contains("unknown transport")
        );
        assert!(ProxyEndpoint::parse("udp:localhost").is_err());
    }
}
