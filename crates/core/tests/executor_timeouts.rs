//! An upload's deadline follows its item count and the link the link
//! measured, and an attempt the executor gives up on is cancelled by id,
//! so the link stops it and its late success changes nothing.

mod executor_common;

use std::time::Duration;

use executor_common::*;
use mxd_core::executor::{
    Command, Event, FlightState, LinkQuality, Output, Variant, upload_timeout,
};
use mxd_core::intent::Intent;
use mxd_core::telemetry::{FlightMode, LandedState};

/// A multirotor at altitude with its mission upload just sent, the link
/// having measured `quality` before.
fn uploading(quality: Option<LinkQuality>) -> (Rig, Duration) {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_bit_ok();
    if let Some(q) = quality {
        r.at(0, Event::LinkQuality(q));
    }
    r.at(100, operator(mxd_core::executor::OperatorAction::Launch));
    r.tel(100, |t| t.mode = Some(FlightMode::Guided));
    r.tel(100, |t| t.armed = true);
    r.accept(50, |i| matches!(i, Intent::Takeoff { .. }));
    let cmds = r.tel(100, |t| {
        t.landed = LandedState::InAir;
        t.position = Some(position(HOME, 29.5));
    });
    assert_eq!(uploads(&cmds).len(), 1, "{cmds:#?}");
    let cfg = r.ex.config();
    let items = r.ex.plan().items.len();
    let timeout = upload_timeout(cfg.upload_timeout, &cfg.upload, items, quality);
    (r, timeout)
}

/// `ms` of ticks with the ground station's heartbeat in each.
fn ticks(r: &mut Rig, ms: u64) -> Vec<Output> {
    let mut all = r.ticks(0);
    for _ in 0..ms / 100 {
        all.extend(r.at(50, Event::OperatorHeartbeat));
        all.extend(r.at(50, Event::Tick));
    }
    all
}

#[test]
fn an_uploads_deadline_follows_the_measured_link_and_a_timed_out_attempt_is_cancelled() {
    let clean = LinkQuality {
        rtt: Duration::from_millis(30),
        loss: 0.0,
    };
    let lossy = LinkQuality {
        rtt: Duration::from_millis(30),
        loss: 0.2,
    };
    let (_, on_clean) = uploading(Some(clean));
    let (mut r, on_lossy) = uploading(Some(lossy));
    assert!(
        on_lossy > on_clean + Duration::from_secs(5),
        "{on_clean:?} {on_lossy:?}"
    );
    let first = r.upload_id();
    let ms = u64::try_from(on_lossy.as_millis()).unwrap();
    let before = ticks(&mut r, ms - 200);
    assert!(
        !before
            .iter()
            .any(|c| matches!(c, Output::Command(Command::Cancel { .. }))),
        "still within the scaled deadline"
    );
    let at = ticks(&mut r, 400);
    assert!(
        at.contains(&Output::Command(Command::Cancel { id: first })),
        "{at:#?}"
    );
    // The retry is a fresh attempt; the cancelled one's success is late.
    ticks(&mut r, 5_000);
    let second = r.upload_id();
    assert_ne!(first, second);
    let late = r.ex.metrics().late_outcomes;
    r.at(
        10,
        Event::MissionUploadFinished {
            id: first,
            outcome: mxd_core::executor::UploadOutcome::Verified,
        },
    );
    assert_eq!(r.ex.metrics().late_outcomes, late + 1);
    assert_eq!(r.state(), FlightState::TakeOff);
}

#[test]
fn a_failsafe_during_a_patch_upload_cancels_the_upload() {
    let mut r = Rig::new(config(Variant::Multirotor));
    r.reach_fly_mission();
    r.at(0, Event::OperatorHeartbeat);
    r.fly_to(100, 250.0, 0.0);
    let cmds = r.at(
        100,
        Event::MiddleWaypointHint {
            hint_id: 1,
            target: loc(300.0, 150.0, 35.0),
        },
    );
    assert_eq!(uploads(&cmds).len(), 1);
    let upload = r.upload_id();
    // Out of the inclusion fence: RTL in the same step, the patch stopped.
    let cmds = r.fly_to(100, 1_200.0, 0.0);
    assert!(
        actions(&cmds).contains(&Intent::ReturnToLaunch),
        "{cmds:#?}"
    );
    assert!(
        cmds.contains(&Output::Command(Command::Cancel { id: upload })),
        "{cmds:#?}"
    );
}
