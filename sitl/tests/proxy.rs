//! The lossy proxy over real loopback sockets: frames pass whole, loss and
//! the outage switch drop them and are counted, a client that reconnects
//! gets a fresh upstream connection, UDP replies go back to the client.

use std::time::Duration;

use mxd_sitl::proxy::{Proxy, ProxyConfig, ProxyEndpoint};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};

fn frame(tag: u8) -> Vec<u8> {
    // MAVLink v2, 4-byte payload, unsigned: 10 header + 4 + 2 CRC.
    let mut f = vec![0xFD, 4, 0, 0, tag, 1, 1, 0, 0, 0];
    f.extend([tag; 6]);
    f
}

fn tcp(addr: &str) -> ProxyEndpoint {
    ProxyEndpoint::Tcp(addr.parse().unwrap())
}

async fn read_exactly(s: &mut TcpStream, n: usize) -> Vec<u8> {
    let mut buf = vec![0u8; n];
    tokio::time::timeout(Duration::from_secs(5), s.read_exact(&mut buf))
        .await
        .expect("bytes within 5 s")
        .unwrap();
    buf
}

#[tokio::test]
async fn tcp_frames_pass_whole_and_the_outage_drops_them_both_ways() {
    let vehicle = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let proxy = Proxy::spawn(ProxyConfig {
        listen: tcp("127.0.0.1:0"),
        upstream: ProxyEndpoint::Tcp(vehicle.local_addr().unwrap()),
        loss_to_vehicle: 0.0,
        loss_from_vehicle: 0.0,
        seed: 3,
    })
    .await
    .unwrap();
    let mut client = TcpStream::connect(proxy.local_addr()).await.unwrap();
    let (mut up, _) = vehicle.accept().await.unwrap();

    // A frame split over two writes arrives whole.
    let f = frame(1);
    client.write_all(&f[..5]).await.unwrap();
    client.write_all(&f[5..]).await.unwrap();
    assert_eq!(read_exactly(&mut up, f.len()).await, f);
    up.write_all(&frame(2)).await.unwrap();
    assert_eq!(read_exactly(&mut client, 16).await, frame(2));

    proxy.set_outage(true);
    client.write_all(&frame(3)).await.unwrap();
    up.write_all(&frame(4)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    proxy.set_outage(false);
    client.write_all(&frame(5)).await.unwrap();
    assert_eq!(
        read_exactly(&mut up, 16).await,
        frame(5),
        "frame 3 was dropped"
    );
    up.write_all(&frame(6)).await.unwrap();
    assert_eq!(
        read_exactly(&mut client, 16).await,
        frame(6),
        "frame 4 was dropped"
    );
    let s = proxy.stats();
    assert_eq!(
        (s.to_vehicle.frames, s.to_vehicle.dropped_in_outage),
        (3, 1)
    );
    assert_eq!(
        (s.from_vehicle.frames, s.from_vehicle.dropped_in_outage),
        (3, 1)
    );
    assert_eq!(s.connections, 1);
    proxy.shutdown().await;
}

#[tokio::test]
async fn tcp_loss_is_per_direction_and_a_reconnecting_client_gets_a_fresh_upstream() {
    let vehicle = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let proxy = Proxy::spawn(ProxyConfig {
        listen: tcp("127.0.0.1:0"),
        upstream: ProxyEndpoint::Tcp(vehicle.local_addr().unwrap()),
        loss_to_vehicle: 1.0,
        loss_from_vehicle: 0.0,
        seed: 3,
    })
    .await
    .unwrap();
    let mut client = TcpStream::connect(proxy.local_addr()).await.unwrap();
    let (mut up, _) = vehicle.accept().await.unwrap();
    client.write_all(&frame(1)).await.unwrap();
    up.write_all(&frame(2)).await.unwrap();
    assert_eq!(read_exactly(&mut client, 16).await, frame(2));
    drop(client);
    // The upstream side of the old pair closes.
    let mut buf = [0u8; 16];
    let n = tokio::time::timeout(Duration::from_secs(5), up.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(n, 0, "to-vehicle loss 1.0: nothing arrived, then EOF");

    proxy.set_loss(0.0, 0.0).unwrap();
    assert!(proxy.set_loss(1.5, 0.0).is_err());
    let mut client = TcpStream::connect(proxy.local_addr()).await.unwrap();
    let (mut up, _) = vehicle.accept().await.unwrap();
    client.write_all(&frame(7)).await.unwrap();
    assert_eq!(read_exactly(&mut up, 16).await, frame(7));
    let s = proxy.stats();
    assert_eq!(s.connections, 2);
    assert_eq!(s.to_vehicle.dropped, 1);
}

#[tokio::test]
async fn udp_replies_go_back_to_the_client_frame_by_frame() {
    let vehicle = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let proxy = Proxy::spawn(ProxyConfig {
        listen: ProxyEndpoint::Udp("127.0.0.1:0".parse().unwrap()),
        upstream: ProxyEndpoint::Udp(vehicle.local_addr().unwrap()),
        loss_to_vehicle: 0.0,
        loss_from_vehicle: 0.0,
        seed: 1,
    })
    .await
    .unwrap();
    let client = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut two = frame(1);
    two.extend(frame(2));
    client.send_to(&two, proxy.local_addr()).await.unwrap();
    let mut buf = [0u8; 512];
    let (n, from) = tokio::time::timeout(Duration::from_secs(5), vehicle.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&buf[..n], &two[..]);
    vehicle.send_to(&frame(9), from).await.unwrap();
    let n = tokio::time::timeout(Duration::from_secs(5), client.recv(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&buf[..n], &frame(9)[..]);
    assert!(
        Proxy::spawn(ProxyConfig {
            listen: ProxyEndpoint::Udp("127.0.0.1:0".parse().unwrap()),
            upstream: tcp("127.0.0.1:9"),
            loss_to_vehicle: 0.0,
            loss_from_vehicle: 0.0,
            seed: 1,
        })
        .await
        .is_err(),
        "mixed transports are refused"
    );
}
