//! EKF_STATUS_REPORT: what a companion watches to know when an ArduPilot copter
//! will accept arming in GUIDED, and how GPS loss shows up in it.
#![allow(deprecated)]

mod util;

use mavlink::dialects::ardupilotmega::*;
use mxd_sitl::{Profile, Scenario, SimConfig};
use util::Rig;

const EKF_ID: f32 = 193.0;

fn reports(out: &[MavMessage]) -> Vec<EKF_STATUS_REPORT_DATA> {
    out.iter()
        .filter_map(|m| match m {
            MavMessage::EKF_STATUS_REPORT(r) => Some(r.clone()),
            _ => None,
        })
        .collect()
}

fn last_report(out: &[MavMessage]) -> EKF_STATUS_REPORT_DATA {
    reports(out)
        .pop()
        .expect("no EKF_STATUS_REPORT in this interval")
}

fn ahrs_healthy(out: &[MavMessage]) -> bool {
    out.iter()
        .rev()
        .find_map(|m| match m {
            MavMessage::SYS_STATUS(s) => Some(
                s.onboard_control_sensors_health
                    .contains(MavSysStatusSensor::MAV_SYS_STATUS_AHRS),
            ),
            _ => None,
        })
        .expect("no SYS_STATUS in this interval")
}

fn request_ekf_stream(rig: &mut Rig) -> Option<MavResult> {
    let out = rig.command(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [EKF_ID, 1_000_000.0, 0., 0., 0., 0., 0.],
    );
    Rig::ack_of(&out, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
}

#[test]
fn copter_sends_ekf_status_only_when_asked() {
    let mut rig = Rig::new(SimConfig::new(Profile::ArduCopter));
    let out = rig.run(3.0);
    assert!(
        reports(&out).is_empty(),
        "copter streamed EKF status unasked"
    );
    let out = rig.command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [EKF_ID, 0., 0., 0., 0., 0., 0.],
    );
    assert_eq!(
        Rig::ack_of(&out, MavCmd::MAV_CMD_REQUEST_MESSAGE),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(
        last_report(&out).flags,
        EkfStatusFlags::EKF_UNINITIALIZED,
        "before alignment"
    );
    assert_eq!(
        request_ekf_stream(&mut rig),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let n = reports(&rig.run(10.0)).len();
    assert!((9..=11).contains(&n), "{n} reports in 10 s at 1 Hz");
}

#[test]
fn copter_flags_progress_with_sim_time_and_gate_guided_arming() {
    use EkfStatusFlags as F;
    let mut rig = Rig::new(SimConfig::new(Profile::ArduCopter));
    assert_eq!(
        request_ekf_stream(&mut rig),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    rig.command(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [1.0, 1_000_000.0, 0., 0., 0., 0., 0.],
    );
    let out = rig.run(3.0);
    let r = last_report(&out);
    assert!(
        r.flags.contains(F::EKF_UNINITIALIZED),
        "{:?} at 3 s",
        r.flags
    );
    let out = rig.run(17.0);
    assert!(
        !ahrs_healthy(&out),
        "AHRS healthy at 20 s (real ArduCopter: from 22.8 s)"
    );

    // 30 s, after pre-arm: aligned, constant-position mode, no absolute position yet.
    let out = rig.run(10.0);
    let r = last_report(&out);
    assert!(
        r.flags.contains(F::EKF_CONST_POS_MODE),
        "{:?} at 30 s",
        r.flags
    );
    assert!(r.flags.contains(F::EKF_ATTITUDE));
    assert!(!r.flags.contains(F::EKF_POS_HORIZ_ABS));
    assert!(!r.flags.contains(F::EKF_UNINITIALIZED));
    assert!(ahrs_healthy(&out));
    assert_eq!(rig.set_mode(4), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(
        rig.arm(),
        Some(MavResult::MAV_RESULT_FAILED),
        "GUIDED arming accepted without POS_HORIZ_ABS"
    );

    // 43 s: the EKF uses GPS.
    let out = rig.run(14.0);
    let r = last_report(&out);
    let want = F::EKF_ATTITUDE
        | F::EKF_VELOCITY_HORIZ
        | F::EKF_VELOCITY_VERT
        | F::EKF_POS_HORIZ_REL
        | F::EKF_POS_HORIZ_ABS
        | F::EKF_POS_VERT_ABS
        | F::EKF_PRED_POS_HORIZ_REL
        | F::EKF_PRED_POS_HORIZ_ABS;
    assert_eq!(r.flags, want, "at 44 s");
    for v in [
        r.velocity_variance,
        r.pos_horiz_variance,
        r.pos_vert_variance,
        r.compass_variance,
    ] {
        assert!((0.0..0.5).contains(&v), "variance {v} when healthy");
    }
    assert_eq!(rig.arm(), Some(MavResult::MAV_RESULT_ACCEPTED));
}

#[test]
fn gps_loss_clears_absolute_position_then_recovers() {
    use EkfStatusFlags as F;
    let mut cfg = SimConfig::fast(Profile::ArduCopter);
    cfg.scenario =
        Scenario::from_toml("[[gps_loss]]\nstart = \"10s\"\nduration = \"30s\"\n").unwrap();
    let mut rig = Rig::new(cfg);
    assert_eq!(
        request_ekf_stream(&mut rig),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    rig.command(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [1.0, 1_000_000.0, 0., 0., 0., 0., 0.],
    );
    let r = last_report(&rig.run(9.5));
    assert!(
        r.flags.contains(F::EKF_POS_HORIZ_ABS),
        "{:?} before loss",
        r.flags
    );

    // EKF3 keeps its GPS position for posRetryTimeNoVel (7 s), then drops it.
    let r = last_report(&rig.run(6.0));
    assert!(
        r.flags.contains(F::EKF_POS_HORIZ_ABS),
        "{:?} 5 s into loss",
        r.flags
    );
    assert!(r.pos_horiz_variance > 0.3, "variance does not grow");
    let out = rig.run(4.0);
    let r = last_report(&out);
    assert!(
        !r.flags.contains(F::EKF_POS_HORIZ_ABS),
        "{:?} 9 s into loss",
        r.flags
    );
    assert!(!r.flags.contains(F::EKF_PRED_POS_HORIZ_ABS));
    assert!(ahrs_healthy(&out), "GPS loss is not an AHRS fault");

    // After tiltDriftTimeMax (15 s) without aiding: constant-position mode.
    let r = last_report(&rig.run(8.0));
    assert!(
        r.flags.contains(F::EKF_CONST_POS_MODE),
        "{:?} 17 s into loss",
        r.flags
    );

    let r = last_report(&rig.run(13.0));
    assert!(
        r.flags.contains(F::EKF_POS_HORIZ_ABS),
        "{:?} after loss",
        r.flags
    );
    assert!(!r.flags.contains(F::EKF_CONST_POS_MODE));
}

#[test]
fn plane_streams_ekf_status_by_default() {
    let mut rig = Rig::fast(Profile::ArduPlane);
    let out = rig.run(10.0);
    let n = reports(&out).len();
    assert!((9..=11).contains(&n), "{n} reports in 10 s");
    assert!(
        last_report(&out)
            .flags
            .contains(EkfStatusFlags::EKF_POS_HORIZ_ABS)
    );
}

#[test]
fn px4_has_no_ekf_status_report() {
    let mut rig = Rig::fast(Profile::Px4Quad);
    assert_eq!(
        request_ekf_stream(&mut rig),
        Some(MavResult::MAV_RESULT_FAILED)
    );
    assert_eq!(
        rig.command_ack(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [EKF_ID, 0., 0., 0., 0., 0., 0.]
        ),
        Some(MavResult::MAV_RESULT_DENIED)
    );
    assert!(reports(&rig.run(10.0)).is_empty());
}
