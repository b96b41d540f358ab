//! How many MAVLink frames per second the link's framer decodes.
//!
//! The buffer mixes the telemetry a vehicle really sends (heartbeats,
//! positions, attitude, SYS_STATUS, STATUSTEXT, mission items) with some
//! garbage bytes and corrupted frames, so resynchronisation and CRC
//! rejection are part of the figure. Reported as the median of 5 runs.

use std::time::Instant;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;
use mxd_link::frame::{FrameParser, encode_frame};

fn buffer(frames: usize) -> (Vec<u8>, usize) {
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let samples = [
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 3,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            ..Default::default()
        }),
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 123_456,
            lat: -353_632_621,
            lon: 1_491_652_374,
            alt: 604_000,
            relative_alt: 20_000,
            vx: 120,
            vy: -40,
            vz: 5,
            hdg: 9000,
        }),
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 1,
            roll: 0.01,
            pitch: -0.02,
            yaw: 1.5,
            ..Default::default()
        }),
        MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            voltage_battery: 12_600,
            battery_remaining: 87,
            ..Default::default()
        }),
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            text: "PreArm: Need 3D Fix".into(),
            ..Default::default()
        }),
        MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            x: -353_632_621,
            y: 1_491_652_374,
            z: 40.0,
            seq: 3,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            ..Default::default()
        }),
    ];
    let mut out = Vec::new();
    let mut good = 0;
    for i in 0..frames {
        let mut f = encode_frame(h, &samples[i % samples.len()]);
        if i % 50 == 7 {
            let n = f.len();
            f[n - 1] ^= 0xA5;
        } else {
            good += 1;
        }
        out.extend_from_slice(&f);
        if i % 100 == 3 {
            out.extend_from_slice(&[0x00, 0x13, 0x37, 0xFD, 0x01]);
        }
    }
    (out, good)
}

fn main() {
    const N: usize = 200_000;
    let (bytes, good) = buffer(N);
    let mut rates = Vec::new();
    for _ in 0..5 {
        let mut parser = FrameParser::new();
        let t0 = Instant::now();
        for chunk in bytes.chunks(4096) {
            parser.push(chunk);
            while let Some(f) = parser.next_frame() {
                std::hint::black_box(&f.result);
            }
        }
        let secs = t0.elapsed().as_secs_f64();
        let c = parser.counters();
        assert_eq!(c.frames_ok as usize, good, "{c:?}");
        rates.push(N as f64 / secs);
    }
    rates.sort_by(f64::total_cmp);
    let median = rates[2];
    println!(
        "mavlink decode: {:.2} M frames/s (N={N}, {} bytes, {} corrupted, median of 5)",
        median / 1e6,
        bytes.len(),
        N - good
    );
}
