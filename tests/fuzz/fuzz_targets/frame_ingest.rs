//! MAVLink frame ingest: the bytes an autopilot link delivers, through the
//! framer, the signature check, the heartbeat monitor and the telemetry
//! folder, as the receive loop runs them; and the same bytes as a tlog read
//! back for the flight report and the safety judge.
//!
//! Input: a tlog or a raw byte stream. The first byte's low bit signs every
//! unsigned MAVLink 2 frame with mxd's own signer first, so the accepted
//! path is reached too: a frame mxd signed must pass the check once, parse
//! back to the same message, and fail as a replay the second time.
#![no_main]

use std::cell::RefCell;
use std::time::Duration;

use libfuzzer_sys::fuzz_target;
use mavlink::Message;
use mavlink::dialects::ardupilotmega::MavMessage;
use mxd_core::time::MonoTime;
use mxd_link::frame::FrameParser;
use mxd_link::identity::LinkMonitor;
use mxd_link::signing::{Refusal, Signer, SigningKey, TimestampFile};
use mxd_link::telemetry::TelemetryFolder;

const KEY: [u8; 32] = [7; 32];

thread_local! {
    /// mxd's sending side: timestamps only grow, so it lives for the process
    /// (its reservation is written once a minute of timestamps).
    static SENDER: RefCell<Signer> = RefCell::new(
        Signer::with_key(
            SigningKey::from_bytes(KEY),
            TimestampFile::new(scratch().join("sender.timestamps")),
        )
        .unwrap(),
    );
}

fn scratch() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("mxd-fuzz-frame-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fuzz_target!(|data: &[u8]| {
    if let Ok(records) = mxd_link::tlog::parse_tlog(data) {
        let _ = mxd_link::flight_log::flight_log(&records);
        let _ = mxd_link::wire_record::wire_record(&records, 1);
    }
    let sign = data.first().is_some_and(|b| b & 1 == 1);
    let mut checker = Signer::with_key(
        SigningKey::from_bytes(KEY),
        TimestampFile::new("/nonexistent/mxd-fuzz.timestamps".into()),
    )
    .unwrap();
    let mut monitor = LinkMonitor::new(Duration::from_secs(3), 1);
    let mut folder = TelemetryFolder::new();
    let mut parser = FrameParser::new();
    let mut now = MonoTime::ZERO;
    // Datagrams: the input cut after every 0x55 byte, as UDP delivers frames
    // in pieces the sender chose.
    for datagram in data.split_inclusive(|b| *b == 0x55) {
        parser.push(datagram);
        let mut frames = Vec::new();
        while let Some(frame) = parser.next_frame() {
            frames.push((frame.raw.to_vec(), frame.result));
        }
        parser.end_of_datagram();
        for (raw, result) in frames {
            now = now + Duration::from_millis(20);
            let raw = if sign && raw[0] == 0xFD && raw[2] & 1 == 0 && result.is_ok() {
                let signed = SENDER.with(|s| s.borrow_mut().sign(&raw, 0)).unwrap();
                assert_eq!(checker.check(&raw), Err(Refusal::Unsigned));
                assert_eq!(
                    checker.check(&signed),
                    Ok(()),
                    "mxd's own signature refused"
                );
                assert_eq!(checker.check(&signed), Err(Refusal::Replayed));
                let mut again = FrameParser::new();
                again.push(&signed);
                let parsed = again.next_frame().expect("a signed frame frames");
                let (_, before) = result.as_ref().unwrap();
                let (_, after) = parsed.result.expect("a signed frame decodes");
                assert_eq!(before.message_id(), after.message_id());
                signed
            } else {
                let _ = checker.check(&raw);
                raw
            };
            let Ok((header, msg)) = result else { continue };
            let _ = raw;
            if let MavMessage::HEARTBEAT(hb) = &msg {
                let _ = monitor.on_heartbeat(&header, hb, now);
                folder.set_vehicle(monitor.vehicle());
            }
            let _ = folder.on_message(&header, &msg);
            let _ = monitor.tick(now);
        }
    }
    let _ = parser.counters();
});
