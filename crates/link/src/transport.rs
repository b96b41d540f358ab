//! Byte transports: UDP in/out, TCP in/out, serial, and in-memory.
//!
//! We own the sockets (rather than using the mavlink crate's connections) so
//! framing, error counting and the tlog see every byte the same way on every
//! transport, and so a broken stream reconnects instead of ending the link:
//! ArduPilot SITL listens on TCP 5760 and does not even boot until a client
//! connects, and a USB serial port comes and goes. Every wait here is
//! cancellation-safe, because the driver polls it inside `select!` next to
//! its timers; connection attempts run in their own task for that reason.
//! The in-memory transport carries datagram-like chunks so tests can drop,
//! duplicate or corrupt frames under tokio's paused clock.
//!
//! `udpin` answers whoever sent last only until the autopilot's first
//! heartbeat: then the link pins that address ([`Transport::pin_udp_peer`])
//! and a datagram from anywhere else is refused before it is parsed, so one
//! spoofed packet cannot take the link's commands and missions. Moving the
//! vehicle to another address needs that address configured (`udpout:`).

use std::io;
use std::net::SocketAddr;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::conn::ConnectionSpec;

/// Backoff between reconnection attempts.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct ReconnectConfig {
    pub initial: Duration,
    pub max: Duration,
    /// One connection attempt's limit.
    pub connect_timeout: Duration,
    /// A write that takes longer than this drops the connection.
    pub write_timeout: Duration,
}

impl Default for ReconnectConfig {
    fn default() -> ReconnectConfig {
        ReconnectConfig {
            initial: Duration::from_millis(250),
            max: Duration::from_secs(5),
            connect_timeout: Duration::from_secs(3),
            write_timeout: Duration::from_secs(1),
        }
    }
}

/// What a receive produced.
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum Received {
    /// `n` bytes in the buffer; `datagram` when they were one whole datagram.
    Bytes {
        n: usize,
        datagram: bool,
    },
    Connected,
    Disconnected,
    /// A datagram from another address than the pinned peer; dropped unread.
    Refused {
        from: SocketAddr,
    },
}

/// The far end of an in-memory transport, for tests and simulations.
#[derive(Debug)]
pub struct MemoryPeer {
    /// Chunks the link sent.
    pub rx: mpsc::Receiver<Vec<u8>>,
    /// Chunks for the link to receive.
    pub tx: mpsc::Sender<Vec<u8>>,
}

#[derive(Debug)]
pub struct MemoryTransport {
    rx: mpsc::Receiver<Vec<u8>>,
    tx: mpsc::Sender<Vec<u8>>,
}

/// A connected in-memory pair; each side buffers up to `capacity` chunks.
pub fn memory_pair(capacity: usize) -> (MemoryTransport, MemoryPeer) {
    let (to_link, link_rx) = mpsc::channel(capacity);
    let (link_tx, from_link) = mpsc::channel(capacity);
    (
        MemoryTransport {
            rx: link_rx,
            tx: link_tx,
        },
        MemoryPeer {
            rx: from_link,
            tx: to_link,
        },
    )
}

#[derive(Debug)]
enum Stream {
    Tcp(TcpStream),
    Serial(tokio_serial::SerialStream),
}

#[derive(Debug)]
enum Opener {
    TcpOut(String),
    TcpIn(TcpListener),
    Serial { path: String, baud: u32 },
}

#[derive(Debug)]
struct Reconnecting {
    opener: Opener,
    stream: Option<Stream>,
    pending: Option<JoinHandle<io::Result<Stream>>>,
    next_attempt: Instant,
    backoff: Duration,
    config: ReconnectConfig,
}

#[derive(Debug)]
enum Inner {
    Udp {
        socket: UdpSocket,
        peer: Option<SocketAddr>,
        fixed_peer: bool,
    },
    Stream(Box<Reconnecting>),
    Memory {
        link: MemoryTransport,
        pending: Vec<u8>,
    },
}

/// An open byte transport.
#[derive(Debug)]
pub struct Transport {
    inner: Inner,
    describe: String,
}

impl Transport {
    /// Opens the endpoint. Listeners bind now; outgoing TCP and serial
    /// connect in the background and keep retrying with backoff.
    pub async fn open(spec: &ConnectionSpec, config: ReconnectConfig) -> io::Result<Transport> {
        let describe = spec.to_string();
        let inner = match spec {
            ConnectionSpec::UdpIn { bind } => {
                let socket = UdpSocket::bind(bind.to_socket_string()).await?;
                Inner::Udp {
                    socket,
                    peer: None,
                    fixed_peer: false,
                }
            }
            ConnectionSpec::UdpOut { remote } => {
                let peer = tokio::net::lookup_host(remote.to_socket_string())
                    .await?
                    .next()
                    .ok_or_else(|| {
                        io::Error::new(
                            io::ErrorKind::NotFound,
                            format!("{remote} resolves to nothing"),
                        )
                    })?;
                let bind = if peer.is_ipv4() {
                    "0.0.0.0:0"
                } else {
                    "[::]:0"
                };
                let socket = UdpSocket::bind(bind).await?;
                Inner::Udp {
                    socket,
                    peer: Some(peer),
                    fixed_peer: true,
                }
            }
            ConnectionSpec::TcpIn { bind } => {
                let listener = TcpListener::bind(bind.to_socket_string()).await?;
                Inner::Stream(Box::new(Reconnecting::new(Opener::TcpIn(listener), config)))
            }
            ConnectionSpec::TcpOut { remote } => Inner::Stream(Box::new(Reconnecting::new(
                Opener::TcpOut(remote.to_socket_string()),
                config,
            ))),
            ConnectionSpec::Serial { path, baud } => Inner::Stream(Box::new(Reconnecting::new(
                Opener::Serial {
                    path: path.clone(),
                    baud: *baud,
                },
                config,
            ))),
        };
        Ok(Transport { inner, describe })
    }

    pub fn memory(link: MemoryTransport) -> Transport {
        Transport {
            inner: Inner::Memory {
                link,
                pending: Vec::new(),
            },
            describe: "memory".into(),
        }
    }

    /// The local address of a UDP socket or TCP listener (tests bind port 0).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        match &self.inner {
            Inner::Udp { socket, .. } => socket.local_addr().ok(),
            Inner::Stream(r) => match &r.opener {
                Opener::TcpIn(l) => l.local_addr().ok(),
                _ => None,
            },
            Inner::Memory { .. } => None,
        }
    }

    pub fn describe(&self) -> &str {
        &self.describe
    }

    /// Waits for bytes or a connection change. Cancellation-safe.
    pub(crate) async fn recv(&mut self, buf: &mut [u8]) -> Received {
        match &mut self.inner {
            Inner::Udp {
                socket,
                peer,
                fixed_peer,
            } => loop {
                match socket.recv_from(buf).await {
                    Ok((n, from)) => {
                        if *fixed_peer {
                            if *peer != Some(from) {
                                return Received::Refused { from };
                            }
                        } else {
                            *peer = Some(from);
                        }
                        return Received::Bytes { n, datagram: true };
                    }
                    // ICMP port unreachable on a connected-style peer shows up here; keep listening.
                    Err(e) => tracing::debug!("udp receive error: {e}"),
                }
            },
            Inner::Memory { link, pending } => {
                if pending.is_empty() {
                    match link.rx.recv().await {
                        Some(chunk) => *pending = chunk,
                        None => return std::future::pending().await,
                    }
                }
                let n = pending.len().min(buf.len());
                buf[..n].copy_from_slice(&pending[..n]);
                pending.drain(..n);
                Received::Bytes {
                    n,
                    datagram: pending.is_empty(),
                }
            }
            Inner::Stream(r) => r.recv(buf).await,
        }
    }

    /// From now on take datagrams only from `addr` and send only there (a
    /// `udpin` link, once the autopilot's heartbeat came from it); an
    /// `udpout` link is pinned from the start. Returns the peer now pinned.
    pub(crate) fn pin_udp_peer(&mut self, addr: SocketAddr) -> Option<SocketAddr> {
        match &mut self.inner {
            Inner::Udp {
                peer, fixed_peer, ..
            } => {
                if !*fixed_peer {
                    *peer = Some(addr);
                    *fixed_peer = true;
                }
                *peer
            }
            _ => None,
        }
    }

    /// The address the last datagram came from (`udpin`) or goes to (`udpout`).
    pub(crate) fn udp_peer(&self) -> Option<SocketAddr> {
        match &self.inner {
            Inner::Udp { peer, .. } => *peer,
            _ => None,
        }
    }

    /// Sends one frame; returns false when it could not go out (no peer yet, not connected, error).
    pub(crate) async fn send(&mut self, bytes: &[u8]) -> bool {
        match &mut self.inner {
            Inner::Udp { socket, peer, .. } => match peer {
                Some(p) => socket.send_to(bytes, *p).await.is_ok(),
                None => false,
            },
            Inner::Memory { link, .. } => link.tx.try_send(bytes.to_vec()).is_ok(),
            Inner::Stream(r) => r.send(bytes).await,
        }
    }
}

impl Reconnecting {
    fn new(opener: Opener, config: ReconnectConfig) -> Reconnecting {
        Reconnecting {
            opener,
            stream: None,
            pending: None,
            next_attempt: Instant::now(),
            backoff: config.initial,
            config,
        }
    }

    fn drop_stream(&mut self) {
        self.stream = None;
        self.next_attempt = Instant::now() + self.backoff;
    }

    async fn recv(&mut self, buf: &mut [u8]) -> Received {
        loop {
            if let Some(stream) = &mut self.stream {
                let got = match stream {
                    Stream::Tcp(s) => s.read(buf).await,
                    Stream::Serial(s) => s.read(buf).await,
                };
                return match got {
                    Ok(0) | Err(_) => {
                        self.backoff = self.config.initial;
                        self.drop_stream();
                        Received::Disconnected
                    }
                    Ok(n) => Received::Bytes { n, datagram: false },
                };
            }
            if let Opener::TcpIn(listener) = &self.opener {
                if let Ok((s, from)) = listener.accept().await {
                    tracing::info!("MAVLink TCP client connected from {from}");
                    s.set_nodelay(true).ok();
                    self.stream = Some(Stream::Tcp(s));
                    return Received::Connected;
                }
                continue;
            }
            if let Some(pending) = &mut self.pending {
                let outcome = pending.await;
                self.pending = None;
                match outcome {
                    Ok(Ok(stream)) => {
                        self.stream = Some(stream);
                        self.backoff = self.config.initial;
                        return Received::Connected;
                    }
                    Ok(Err(e)) => tracing::debug!("connect failed: {e}"),
                    Err(e) => tracing::warn!("connect task failed: {e}"),
                }
                self.next_attempt = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(self.config.max);
                continue;
            }
            tokio::time::sleep_until(self.next_attempt).await;
            let connect_timeout = self.config.connect_timeout;
            self.pending = Some(match &self.opener {
                Opener::TcpOut(addr) => {
                    let addr = addr.clone();
                    tokio::spawn(async move {
                        let s = tokio::time::timeout(connect_timeout, TcpStream::connect(addr))
                            .await
                            .map_err(|_| {
                                io::Error::new(io::ErrorKind::TimedOut, "connect timed out")
                            })??;
                        s.set_nodelay(true).ok();
                        Ok(Stream::Tcp(s))
                    })
                }
                Opener::Serial { path, baud } => {
                    let (path, baud) = (path.clone(), *baud);
                    tokio::spawn(async move {
                        let port = tokio_serial::SerialStream::open(&tokio_serial::new(path, baud))
                            .map_err(io::Error::other)?;
                        Ok(Stream::Serial(port))
                    })
                }
                Opener::TcpIn(_) => continue,
            });
        }
    }

    async fn send(&mut self, bytes: &[u8]) -> bool {
        let Some(stream) = &mut self.stream else {
            return false;
        };
        let write = async {
            match stream {
                Stream::Tcp(s) => s.write_all(bytes).await,
                Stream::Serial(s) => s.write_all(bytes).await,
            }
        };
        match tokio::time::timeout(self.config.write_timeout, write).await {
            Ok(Ok(())) => true,
            _ => {
                self.drop_stream();
                false
            }
        }
    }
}

impl Drop for Reconnecting {
    fn drop(&mut self) {
        if let Some(p) = self.pending.take() {
            p.abort();
        }
    }
}
