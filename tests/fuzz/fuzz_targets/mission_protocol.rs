//! The mission / fence / rally protocol machines of `mxd-link` (upload,
//! download, clear) fed whatever the vehicle might send.
//!
//! Input: byte 0 picks the machine and the list, byte 1 the upload's size;
//! the rest is a frame stream (a tlog of a real upload works): every frame
//! goes to the machine, and bytes between frames (a tlog's timestamps, or
//! garbage) fire the machine's timeout. At the end the vehicle goes silent:
//! every machine must then finish within its retry budget (no transfer
//! waits forever), and a finished machine must not be driven again.
#![no_main]
// ArduPilot still takes the deprecated *_INT frames; the items match what it is sent.
#![allow(deprecated)]

use std::time::Duration;

use libfuzzer_sys::fuzz_target;
use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame};
use mxd_core::time::MonoTime;
use mxd_link::frame::FrameParser;
use mxd_link::identity::Endpoints;
use mxd_link::mission::{Clear, Download, MissionConfig, MissionKind, Step, Upload};

enum Machine {
    Upload(Upload),
    Download(Download),
    Clear(Clear),
}

fn finished<T>(step: &Step<T>) -> bool {
    matches!(step, Step::Finish(_) | Step::SendAndFinish(..))
}

impl Machine {
    fn start(&mut self, now: MonoTime) {
        match self {
            Machine::Upload(m) => drop(m.start(now)),
            Machine::Download(m) => drop(m.start(now)),
            Machine::Clear(m) => drop(m.start(now)),
        }
    }
    fn deadline(&self) -> MonoTime {
        match self {
            Machine::Upload(m) => m.deadline(),
            Machine::Download(m) => m.deadline(),
            Machine::Clear(m) => m.deadline(),
        }
    }
    fn timeout(&mut self, now: MonoTime) -> bool {
        match self {
            Machine::Upload(m) => finished(&m.on_timeout(now)),
            Machine::Download(m) => finished(&m.on_timeout(now)),
            Machine::Clear(m) => finished(&m.on_timeout(now)),
        }
    }
    fn message(
        &mut self,
        header: &mavlink::MavHeader,
        msg: &mavlink::dialects::ardupilotmega::MavMessage,
        now: MonoTime,
    ) -> bool {
        match self {
            Machine::Upload(m) => finished(&m.on_message(header, msg, now)),
            Machine::Download(m) => {
                let step = m.on_message(header, msg, now);
                if let Step::Finish(Ok(items)) | Step::SendAndFinish(_, Ok(items)) = &step {
                    assert!(items.len() <= usize::from(u16::MAX));
                }
                finished(&step)
            }
            Machine::Clear(m) => finished(&m.on_message(header, msg, now)),
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let (Some(&pick), Some(&size)) = (data.first(), data.get(1)) else {
        return;
    };
    let rest = &data[2..];
    let kind = match (pick >> 2) % 3 {
        0 => MissionKind::Mission,
        1 => MissionKind::Fence,
        _ => MissionKind::Rally,
    };
    // The vehicle is system 1 component 1, mxd 1/191, as in the recorded tlogs.
    let peers = Endpoints::new((1, 1), (1, 191));
    let config = MissionConfig {
        download_window: u16::from(pick >> 4),
        ..MissionConfig::default()
    };
    let mut machine = match pick % 3 {
        0 => {
            let items = (0..u16::from(size % 64))
                .map(|i| MISSION_ITEM_INT_DATA {
                    command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                    frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    x: 473_977_000 + i32::from(i),
                    y: 85_455_000,
                    z: 20.0,
                    autocontinue: 1,
                    ..MISSION_ITEM_INT_DATA::default()
                })
                .collect();
            Machine::Upload(Upload::new(kind, items, peers, config).unwrap())
        }
        1 => Machine::Download(Download::new(kind, peers, config)),
        _ => Machine::Clear(Clear::new(kind, peers, config)),
    };
    let mut now = MonoTime::from_ms(1_000);
    machine.start(now);
    let mut parser = FrameParser::new();
    parser.push(rest);
    let mut garbage = parser.counters().garbage_bytes;
    let mut done = false;
    while !done {
        let Some(frame) = parser.next_frame() else {
            break;
        };
        let result = frame.result;
        let skipped = parser.counters().garbage_bytes;
        if skipped != garbage {
            garbage = skipped;
            now = machine.deadline().max(now);
            if machine.timeout(now) {
                done = true;
                break;
            }
        }
        now = now + Duration::from_millis(10);
        if let Ok((header, msg)) = result {
            done = machine.message(&header, &msg, now);
        }
    }
    // The vehicle goes silent: the retry budget must end every machine.
    let mut silent = 0;
    while !done {
        silent += 1;
        assert!(
            silent <= 64,
            "still waiting after {silent} timeouts of silence"
        );
        let deadline = machine.deadline();
        assert!(deadline >= now || silent == 1, "a deadline in the past");
        now = deadline.max(now) + Duration::from_millis(1);
        done = machine.timeout(now);
    }
});
