//! Loopback ports for the processes a flight starts, handed out so that two
//! flights in one test binary never get the same one.
//!
//! Asking the kernel for port 0 and letting go of the socket leaves a window
//! in which the next `bind(0)` or outgoing connection — another test's
//! daemon, a health endpoint, a station retrying its connection — may take
//! the same number. Then two daemons share a port and one test's station
//! talks to the other test's daemon. Ports here come from below the
//! kernel's ephemeral range, which neither `bind(0)` nor `connect` uses,
//! from a counter shared by the whole process and started at an offset of
//! the process id; each is checked free for TCP and UDP before it is given.

use std::net::{Ipv4Addr, SocketAddr, TcpListener, UdpSocket};
use std::sync::atomic::{AtomicU32, Ordering};

/// Lowest port handed out.
const FLOOR: u32 = 10_000;

static NEXT: AtomicU32 = AtomicU32::new(0);

/// The first port of the kernel's ephemeral range (32768 if unreadable).
fn ephemeral_start() -> u32 {
    std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .filter(|p| *p > FLOOR + 1_000)
        .unwrap_or(32_768)
}

/// A loopback port free for both TCP and UDP, never handed out before by
/// this process.
///
/// # Panics
/// When every port below the ephemeral range is taken.
pub fn port() -> u16 {
    let span = ephemeral_start() - FLOOR;
    let _ = NEXT.compare_exchange(
        0,
        std::process::id().wrapping_mul(2_654_435_761) % span + 1,
        Ordering::AcqRel,
        Ordering::Acquire,
    );
    for _ in 0..span {
        let n = NEXT.fetch_add(1, Ordering::AcqRel);
        let Ok(p) = u16::try_from(FLOOR + n % span) else {
            continue;
        };
        let at = SocketAddr::from((Ipv4Addr::LOCALHOST, p));
        if TcpListener::bind(at).is_ok() && UdpSocket::bind(at).is_ok() {
            return p;
        }
    }
    panic!("no free loopback port between {FLOOR} and {}", FLOOR + span);
}

/// [`port`] as a loopback socket address.
pub fn addr() -> SocketAddr {
    SocketAddr::from((Ipv4Addr::LOCALHOST, port()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ports_are_distinct_free_and_below_the_ephemeral_range() {
        let taken: Vec<u16> = (0..200).map(|_| port()).collect();
        let mut unique = taken.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), taken.len());
        assert!(taken.iter().all(|p| u32::from(*p) < ephemeral_start()));
        // A port given out is free to bind.
        let p = port();
        TcpListener::bind((Ipv4Addr::LOCALHOST, p)).unwrap();
    }
}
