//! The network shell over real loopback UDP and TCP with accelerated sim time.
#![allow(deprecated)]

use std::time::Duration;

use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavHeader, MavlinkReader};
use mxd_sitl::{Endpoint, Profile, SimConfig};
use tokio::io::AsyncReadExt;
use tokio::net::UdpSocket;

fn encode(msg: &MavMessage) -> Vec<u8> {
    let mut buf = Vec::new();
    let h = MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 0,
    };
    mavlink::write_v2_msg(&mut buf, h, msg).unwrap();
    buf
}

fn decode(buf: &[u8]) -> Vec<(MavHeader, MavMessage)> {
    let mut r = MavlinkReader::new(buf);
    let mut out = Vec::new();
    while let Ok(m) = r.read_any_message::<MavMessage>() {
        out.push(m);
    }
    out
}

#[tokio::test]
async fn udp_out_streams_at_requested_rate_in_sim_time() {
    let client = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    cfg.speedup = 20.0;
    let handle = mxd_sitl::spawn(cfg, Endpoint::UdpOut(client.local_addr().unwrap()))
        .await
        .unwrap();
    let mut buf = vec![0u8; 4096];
    // First datagram tells us the vehicle's address and identity.
    let (n, vehicle) = tokio::time::timeout(Duration::from_secs(5), client.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    let (h, _) = decode(&buf[..n]).into_iter().next().unwrap();
    assert_eq!((h.system_id, h.component_id), (1, 1));
    let req = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 33.0,
        param2: 100_000.0,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    client.send_to(&encode(&req), vehicle).await.unwrap();
    let mut first_t: Option<u32> = None;
    let mut last_t = 0;
    let mut count = 0;
    let mut acked = false;
    while count < 100 {
        let (n, _) = tokio::time::timeout(Duration::from_secs(5), client.recv_from(&mut buf))
            .await
            .unwrap()
            .unwrap();
        for (_, m) in decode(&buf[..n]) {
            match m {
                MavMessage::COMMAND_ACK(a) => acked |= a.result == MavResult::MAV_RESULT_ACCEPTED,
                MavMessage::GLOBAL_POSITION_INT(p) => {
                    first_t.get_or_insert(p.time_boot_ms);
                    last_t = p.time_boot_ms;
                    count += 1;
                }
                _ => {}
            }
        }
    }
    assert!(acked);
    // 99 intervals of 100 ms of sim time.
    let span_ms = last_t - first_t.unwrap();
    assert!((9_800..=10_100).contains(&span_ms), "{span_ms}");
    let s = handle.stop().await.unwrap();
    assert!(s.sim_time_s > 9.5, "{s:?} first {first_t:?} last {last_t}");
    assert!(
        s.wall_time_s < s.sim_time_s / 5.0,
        "speedup not applied: {s:?}"
    );
}

#[tokio::test]
async fn tcp_listen_boots_only_when_a_client_connects() {
    let mut cfg = SimConfig::fast(Profile::ArduPlane);
    cfg.speedup = 50.0;
    let handle = mxd_sitl::spawn(cfg, Endpoint::TcpListen("127.0.0.1:0".parse().unwrap()))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        handle.snapshot().time_s,
        0.0,
        "no boot before a client connects"
    );
    let mut stream = tokio::net::TcpStream::connect(handle.local_addr())
        .await
        .unwrap();
    let mut buf = vec![0u8; 8192];
    let mut got_hb = false;
    while !got_hb {
        let n = tokio::time::timeout(Duration::from_secs(5), stream.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        got_hb = decode(&buf[..n]).iter().any(|(_, m)| {
            matches!(m, MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_FIXED_WING && h.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA)
        });
    }
    let s = handle.stop().await.unwrap();
    assert!(s.sim_time_s > 0.0);
}
