//! What the link believes of its peer, over real loopback sockets with real
//! MAVLink frames: the UDP peer is pinned at the autopilot's first
//! heartbeat, so a spoofed datagram from another address redirects nothing,
//! and the vehicle that heartbeat named stays the vehicle for every link
//! opened with the same configuration (a supervisor's restart). With
//! MAVLink 2 signing on, an unsigned frame, even from the pinned address,
//! is refused, as are a forged signature and a replay; what mxd sends is
//! signed.

use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;
use mxd_core::intent::Intent;
use mxd_link::frame::encode_frame;
use mxd_link::transport::{ReconnectConfig, Transport};
use mxd_link::*;
use mxd_sitl::{Endpoint, FlightMode as SimMode, Profile, SimConfig};
use tokio::net::UdpSocket;

fn vehicle_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

/// The vehicle's own ids (system 1, the autopilot component).
fn as_the_vehicle(sequence: u8) -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 1,
        sequence,
    }
}

async fn udpin(config: LinkConfig) -> (LinkHandle, LinkEvents, std::net::SocketAddr) {
    // Port 0 (any free port) is only for tests; connection strings reject it.
    let spec = ConnectionSpec::UdpIn {
        bind: conn::HostPort::new("127.0.0.1", 0),
    };
    let transport = Transport::open(&spec, ReconnectConfig::default())
        .await
        .unwrap();
    let addr = transport.local_addr().unwrap();
    let (link, events) = Link::start(transport, config).unwrap();
    (link, events, addr)
}

async fn next_event(events: &mut LinkEvents, want: impl Fn(&LinkEvent) -> bool) -> LinkEvent {
    loop {
        match tokio::time::timeout(Duration::from_secs(5), events.recv()).await {
            Ok(Some(e)) if want(&e) => return e,
            Ok(Some(_)) => {}
            other => panic!("no such event: {other:?}"),
        }
    }
}

/// Nothing arrives at `socket` for `wait`.
async fn hears_nothing(socket: &UdpSocket, wait: Duration) -> bool {
    let mut buf = [0u8; 512];
    tokio::time::timeout(wait, socket.recv_from(&mut buf))
        .await
        .is_err()
}

fn heartbeat_in(mode: u32, armed: bool) -> MavMessage {
    let MavMessage::HEARTBEAT(mut hb) = vehicle_heartbeat() else {
        unreachable!()
    };
    hb.custom_mode = mode;
    if armed {
        hb.base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(hb)
}

#[tokio::test]
async fn a_spoofed_unsigned_frame_is_ignored_once_signing_is_on() {
    use mxd_link::signing::{Signer, SigningKey, SigningSetup, TimestampFile};
    use std::os::unix::fs::PermissionsExt;

    let dir = std::env::temp_dir().join(format!("mxd-trust-signing-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let key_file = dir.join("signing.key");
    std::fs::write(&key_file, "a long shared passphrase\n").unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let config = LinkConfig {
        signing: Some(SigningSetup {
            key_file,
            timestamp_file: dir.join("signing.timestamps"),
        }),
        ..LinkConfig::default()
    };
    let (link, mut events, addr) = udpin(config).await;
    // The vehicle signs with the same key (its own timestamps).
    let mut vehicle_signer = Signer::with_key(
        SigningKey::from_passphrase("a long shared passphrase"),
        TimestampFile::new(dir.join("vehicle.timestamps")),
    )
    .unwrap();
    let vehicle = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let now = mxd_link::signing::timestamp_now();
    let loiter = vehicle_signer
        .sign(
            &encode_frame(as_the_vehicle(0), &heartbeat_in(5, false)),
            now,
        )
        .unwrap();
    vehicle.send_to(&loiter, addr).await.unwrap();
    next_event(&mut events, |e| matches!(e, LinkEvent::Up { sysid: 1, .. })).await;
    let mut telemetry = link.telemetry();
    telemetry
        .wait_for(|t| t.link_signing == mxd_core::telemetry::LinkSigning::Signed)
        .await
        .unwrap();
    assert_eq!(
        telemetry.borrow().mode,
        Some(mxd_core::telemetry::FlightMode::Loiter)
    );

    // What mxd sends is signed with the key: its heartbeat verifies.
    let mut buf = [0u8; 512];
    let (n, _) = tokio::time::timeout(Duration::from_secs(3), vehicle.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        vehicle_signer.check(&buf[..n]),
        Ok(()),
        "{:02x?}",
        &buf[..n]
    );

    // From the vehicle's own address: an unsigned heartbeat saying
    // "armed, RTL", the same with a forged signature, and a replay of the
    // first signed frame. None of them is taken.
    let spoof = encode_frame(as_the_vehicle(1), &heartbeat_in(6, true));
    vehicle.send_to(&spoof, addr).await.unwrap();
    let mut forged = vehicle_signer
        .sign(&spoof, mxd_link::signing::timestamp_now())
        .unwrap();
    let last = forged.len() - 1;
    forged[last] ^= 0x5a;
    vehicle.send_to(&forged, addr).await.unwrap();
    vehicle.send_to(&loiter, addr).await.unwrap();
    let refused = next_event(&mut events, |e| matches!(e, LinkEvent::Refused { .. })).await;
    assert!(
        matches!(&refused, LinkEvent::Refused { what } if what.contains("unsigned frames from the autopilot")),
        "{refused:?}"
    );
    let wait_for_counts = async {
        loop {
            let s = link.stats();
            if (s.rx_unsigned_refused, s.rx_bad_signature, s.rx_replayed) == (1, 1, 1) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    };
    tokio::time::timeout(Duration::from_secs(5), wait_for_counts)
        .await
        .unwrap_or_else(|_| panic!("{:?}", link.stats()));
    let now = telemetry.borrow().clone();
    assert!(
        !now.armed,
        "the spoof did not arm the vehicle in mxd's eyes"
    );
    assert_eq!(now.mode, Some(mxd_core::telemetry::FlightMode::Loiter));
    link.shutdown().await;
}

#[tokio::test]
async fn a_spoofed_udp_datagram_does_not_redirect_the_link() {
    let (link, mut events, addr) = udpin(LinkConfig::default()).await;
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    cfg.speedup = 10.0;
    let sim = mxd_sitl::spawn(cfg, Endpoint::UdpOut(addr)).await.unwrap();
    next_event(&mut events, |e| matches!(e, LinkEvent::Up { .. })).await;

    // Another socket speaks as the vehicle: its heartbeat, its ids.
    let spoofer = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    for seq in 0..3 {
        let frame = encode_frame(as_the_vehicle(seq), &vehicle_heartbeat());
        spoofer.send_to(&frame, addr).await.unwrap();
    }
    let refused = next_event(&mut events, |e| matches!(e, LinkEvent::Refused { .. })).await;
    let spoofer_addr = spoofer.local_addr().unwrap().to_string();
    assert!(
        matches!(&refused, LinkEvent::Refused { what } if what.contains(&spoofer_addr)),
        "{refused:?}"
    );
    assert_eq!(link.stats().rx_refused_datagrams, 3);

    // The link still talks to the vehicle: a command goes there and back,
    // and not one frame (not even a heartbeat) goes to the spoofer.
    assert_eq!(link.command(Intent::Land).await, CommandReply::Accepted);
    let mut state = sim.state();
    tokio::time::timeout(
        Duration::from_secs(5),
        state.wait_for(|s| s.mode == SimMode::Land),
    )
    .await
    .unwrap()
    .unwrap();
    assert!(hears_nothing(&spoofer, Duration::from_millis(1500)).await);
    link.shutdown().await;
    sim.stop().await.unwrap();
}

#[tokio::test]
async fn a_restarted_link_keeps_the_vehicles_address_and_identity() {
    let config = LinkConfig::default();
    let (link, mut events, addr) = udpin(config.clone()).await;
    let vehicle = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    vehicle
        .send_to(&encode_frame(as_the_vehicle(0), &vehicle_heartbeat()), addr)
        .await
        .unwrap();
    next_event(&mut events, |e| matches!(e, LinkEvent::Up { sysid: 1, .. })).await;
    link.shutdown().await;

    // The supervisor's new link, on a new socket: while the link is down,
    // neither another address nor another system id becomes the vehicle.
    let (link, mut events, addr) = udpin(config).await;
    let spoofer = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    spoofer
        .send_to(&encode_frame(as_the_vehicle(0), &vehicle_heartbeat()), addr)
        .await
        .unwrap();
    let other_system = MavHeader {
        system_id: 2,
        ..as_the_vehicle(1)
    };
    vehicle
        .send_to(&encode_frame(other_system, &vehicle_heartbeat()), addr)
        .await
        .unwrap();
    for _ in 0..2 {
        next_event(&mut events, |e| matches!(e, LinkEvent::Refused { .. })).await;
    }
    assert!(!link.link_state().borrow().up);
    let stats = link.stats();
    assert_eq!(
        (stats.rx_refused_datagrams, stats.impostor_heartbeats),
        (1, 1)
    );
    assert!(hears_nothing(&spoofer, Duration::from_millis(1500)).await);

    // The vehicle itself, from its address, brings the link up again.
    vehicle
        .send_to(&encode_frame(as_the_vehicle(2), &vehicle_heartbeat()), addr)
        .await
        .unwrap();
    next_event(&mut events, |e| matches!(e, LinkEvent::Up { sysid: 1, .. })).await;
    link.shutdown().await;
}
