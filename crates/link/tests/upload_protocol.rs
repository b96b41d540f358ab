//! The mission upload state machine against scripted and modelled vehicles, in virtual time.
//!
//! Index:
//! - scripted: INVALID_SEQUENCE mid-transfer is not a rejection; no resends of
//!   our own while the vehicle asks; a lost final ACK confirmed by count and
//!   last item; a probe while the vehicle still receives (DENIED) waits for its
//!   re-ask; a different stored count fails the attempt; replies to another
//!   client are ignored; a stale ACCEPTED before our last item is ignored;
//!   every wait is bounded.
//! - modelled: a small model of ArduPilot's `MissionItemProtocol` (requests
//!   one seq at a time, re-asks every 1 s, cancels after 8 s without progress,
//!   INVALID_SEQUENCE for an item it did not ask for, ERROR once no longer
//!   receiving, DENIED to MISSION_REQUEST_LIST while receiving, final ACK sent
//!   once) behind a seeded lossy link: an upload that reports success always
//!   left our list on the vehicle, and with the link's whole-upload retries
//!   every seed succeeds at 20 % loss each way.

#![allow(deprecated)]

use std::collections::VecDeque;
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::*;
use mxd_core::mission::plan::PlanItem;
use mxd_core::position::{AltFrame, Location};
use mxd_core::telemetry::AutopilotKind;
use mxd_core::time::MonoTime;
use mxd_link::MissionAckError;
use mxd_link::mission::{
    Endpoints, MissionConfig, MissionError, MissionKind, MissionStage, Step, Upload,
    UploadConfirmation, encode_mission,
};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

type UpStep = Step<Result<(), MissionError>>;

const VEHICLE: (u8, u8) = (1, 1);
const US: (u8, u8) = (1, 191);

fn peers() -> Endpoints {
    Endpoints::new(VEHICLE, US)
}

fn vehicle() -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    }
}

fn wire(n: usize) -> Vec<MISSION_ITEM_INT_DATA> {
    let items: Vec<PlanItem> = (0..n)
        .map(|i| PlanItem::Waypoint {
            waypoint_id: None,
            location: Location::new(
                -35.36 + i as f64 * 1e-4,
                149.16 + i as f64 * 2e-4,
                30.0,
                AltFrame::Relative,
            ),
            hold: Duration::ZERO,
            acceptance_radius_m: 2.0,
        })
        .collect();
    let home = Location::new(-35.363261, 149.16523, 584.0, AltFrame::Amsl);
    encode_mission(&items, AutopilotKind::ArduPilot, Some(home)).unwrap()
}

fn upload(n: usize) -> Upload {
    Upload::new(
        MissionKind::Mission,
        wire(n),
        peers(),
        MissionConfig::default(),
    )
    .unwrap()
}

fn req(seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq,
        target_system: US.0,
        target_component: US.1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

fn ack(r: MavMissionResult) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        mavtype: r,
        target_system: US.0,
        target_component: US.1,
        ..Default::default()
    })
}

fn count(n: u16) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: n,
        target_system: US.0,
        target_component: US.1,
        ..Default::default()
    })
}

fn sent_item(step: &UpStep) -> u16 {
    match step {
        Step::Send(MavMessage::MISSION_ITEM_INT(i)) => i.seq,
        other => panic!("expected an item, got {other:?}"),
    }
}

fn ms(t: u64) -> MonoTime {
    MonoTime::from_ms(t)
}

/// Requests 0..n-1 and answers them; returns the upload after the last item went out.
fn through_last_item(n: usize) -> Upload {
    let mut up = upload(n);
    up.start(ms(0));
    for seq in 0..=n as u16 {
        assert_eq!(
            sent_item(&up.on_message(&vehicle(), &req(seq), ms(10))),
            seq
        );
    }
    up
}

// --- scripted ----------------------------------------------------------------

#[test]
fn invalid_sequence_mid_transfer_is_not_a_rejection() {
    let mut up = upload(3);
    up.start(ms(0));
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(0), ms(5))), 0);
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(1), ms(10))), 1);
    let nack = ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
    assert_eq!(up.on_message(&vehicle(), &nack, ms(11)), Step::Wait);
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(1), ms(1010))), 1);
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(2), ms(1015))), 2);
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(3), ms(1020))), 3);
    let done = ack(MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(
        up.on_message(&vehicle(), &done, ms(1025)),
        Step::Finish(Ok(()))
    );
    assert_eq!(up.confirmation(), Some(UploadConfirmation::Ack));
}

#[test]
fn while_the_vehicle_asks_nothing_is_resent_and_long_silence_ends_the_attempt() {
    let cfg = MissionConfig::default();
    let mut up = upload(5);
    up.start(ms(0));
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(0), ms(5))), 0);
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(1), ms(10))), 1);
    // The vehicle re-asks on its own timer; our only timer is the bound.
    assert_eq!(up.deadline(), ms(10) + cfg.request_silence);
    assert_eq!(
        up.on_timeout(up.deadline()),
        Step::Finish(Err(MissionError::TimedOut {
            kind: MissionKind::Mission,
            stage: MissionStage::Items
        }))
    );
}

#[test]
fn lost_final_ack_is_confirmed_by_count_and_last_item() {
    let cfg = MissionConfig::default();
    let mut up = through_last_item(4);
    assert_eq!(up.deadline(), ms(10) + cfg.ack_grace);
    let t = up.deadline();
    assert!(matches!(
        up.on_timeout(t),
        Step::Send(MavMessage::MISSION_REQUEST_LIST(_))
    ));
    let step = up.on_message(&vehicle(), &count(5), t + Duration::from_millis(6));
    let Step::Send(MavMessage::MISSION_REQUEST_INT(r)) = step else {
        panic!("{step:?}")
    };
    assert_eq!(r.seq, 4);
    let mut last = wire(4)[4].clone();
    last.seq = 4;
    last.target_system = US.0;
    last.target_component = US.1;
    let step = up.on_message(
        &vehicle(),
        &MavMessage::MISSION_ITEM_INT(last),
        t + Duration::from_millis(12),
    );
    assert!(
        matches!(
            step,
            Step::SendAndFinish(MavMessage::MISSION_ACK(_), Ok(()))
        ),
        "{step:?}"
    );
    assert_eq!(up.confirmation(), Some(UploadConfirmation::Readback));
}

/// Sequence numbers are the sender's: a spoofed read-back item at seq 65535
/// is not our last item, and `seq + 1` must not overflow on it.
#[test]
fn a_read_back_item_at_seq_65535_is_not_ours_and_does_not_overflow() {
    let mut up = through_last_item(4);
    let t = up.deadline();
    up.on_timeout(t);
    up.on_message(&vehicle(), &count(5), t + Duration::from_millis(6));
    let mut spoofed = wire(4)[4].clone();
    spoofed.seq = u16::MAX;
    spoofed.target_system = US.0;
    spoofed.target_component = US.1;
    let step = up.on_message(
        &vehicle(),
        &MavMessage::MISSION_ITEM_INT(spoofed),
        t + Duration::from_millis(12),
    );
    assert_eq!(step, Step::Wait);
    assert_eq!(up.confirmation(), None);
}

#[test]
fn a_probe_while_the_vehicle_still_receives_waits_for_its_re_ask() {
    let mut up = through_last_item(2);
    let t = up.deadline();
    assert!(matches!(
        up.on_timeout(t),
        Step::Send(MavMessage::MISSION_REQUEST_LIST(_))
    ));
    // ArduPilot: "someone is uploading".
    let denied = ack(MavMissionResult::MAV_MISSION_DENIED);
    assert_eq!(
        up.on_message(&vehicle(), &denied, t + Duration::from_millis(5)),
        Step::Wait
    );
    // Its own re-ask for the last item, answered, then the ACK arrives.
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(2), ms(1010))), 2);
    let done = ack(MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(
        up.on_message(&vehicle(), &done, ms(1015)),
        Step::Finish(Ok(()))
    );
}

#[test]
fn a_different_stored_count_or_last_item_fails_the_attempt() {
    let mut up = through_last_item(3);
    up.on_timeout(up.deadline());
    assert_eq!(
        up.on_message(&vehicle(), &count(2), ms(600)),
        Step::Finish(Err(MissionError::TimedOut {
            kind: MissionKind::Mission,
            stage: MissionStage::Unconfirmed
        }))
    );

    let mut up = through_last_item(3);
    up.on_timeout(up.deadline());
    up.on_message(&vehicle(), &count(4), ms(600));
    let mut old = wire(3)[1].clone();
    old.seq = 3;
    let step = up.on_message(&vehicle(), &MavMessage::MISSION_ITEM_INT(old), ms(610));
    assert!(
        matches!(
            step,
            Step::SendAndFinish(
                _,
                Err(MissionError::TimedOut {
                    stage: MissionStage::Unconfirmed,
                    ..
                })
            )
        ),
        "an older mission of the same length: {step:?}"
    );
}

#[test]
fn error_after_the_last_item_is_a_refusal_unless_it_was_asked_for_twice() {
    let error = ack(MavMissionResult::MAV_MISSION_ERROR);
    let mut up = through_last_item(2);
    assert_eq!(
        up.on_message(&vehicle(), &error, ms(20)),
        Step::Finish(Err(MissionError::Nack {
            kind: MissionKind::Mission,
            code: MissionAckError::Error
        })),
        "ArduPilot refusing the completed list"
    );
    let mut up = through_last_item(2);
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(2), ms(1010))), 2);
    assert!(
        matches!(
            up.on_message(&vehicle(), &error, ms(1020)),
            Step::Send(MavMessage::MISSION_REQUEST_LIST(_))
        ),
        "a second copy may have reached a vehicle that had finished: ask it"
    );
}

#[test]
fn replies_to_another_client_are_ignored() {
    let mut up = upload(2);
    up.start(ms(0));
    let to_gcs = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq: 0,
        target_system: 255,
        target_component: 190,
        ..Default::default()
    });
    assert_eq!(up.on_message(&vehicle(), &to_gcs, ms(5)), Step::Wait);
    let denied_gcs = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        mavtype: MavMissionResult::MAV_MISSION_DENIED,
        target_system: 255,
        target_component: 190,
        ..Default::default()
    });
    assert_eq!(up.on_message(&vehicle(), &denied_gcs, ms(6)), Step::Wait);
    let other_component = MavHeader {
        component_id: 2,
        ..vehicle()
    };
    assert_eq!(up.on_message(&other_component, &req(0), ms(7)), Step::Wait);
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(0), ms(8))), 0);
}

#[test]
fn a_stale_accept_before_our_last_item_is_ignored() {
    let mut up = upload(3);
    up.start(ms(0));
    let done = ack(MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(up.on_message(&vehicle(), &done, ms(1)), Step::Wait);
    assert_eq!(sent_item(&up.on_message(&vehicle(), &req(0), ms(5))), 0);
    assert_eq!(up.on_message(&vehicle(), &done, ms(6)), Step::Wait);
}

#[test]
fn typed_refusals_end_the_upload_whatever_the_phase() {
    let mut up = upload(3);
    up.start(ms(0));
    up.on_message(&vehicle(), &req(0), ms(5));
    let no_space = ack(MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
    assert_eq!(
        up.on_message(&vehicle(), &no_space, ms(6)),
        Step::Finish(Err(MissionError::Nack {
            kind: MissionKind::Mission,
            code: MissionAckError::InvalidParam { param: 5 }
        }))
    );
    let mut up = upload(3);
    up.start(ms(0));
    let cancelled = ack(MavMissionResult::MAV_MISSION_OPERATION_CANCELLED);
    up.on_message(&vehicle(), &req(0), ms(5));
    assert!(matches!(
        up.on_message(&vehicle(), &cancelled, ms(8005)),
        Step::Finish(Err(MissionError::Nack {
            code: MissionAckError::OperationCancelled,
            ..
        }))
    ));
}

#[test]
fn an_unanswered_probe_is_retried_a_bounded_number_of_times() {
    let cfg = MissionConfig::default();
    let mut up = through_last_item(1);
    let mut probes = 0;
    loop {
        match up.on_timeout(up.deadline()) {
            Step::Send(MavMessage::MISSION_REQUEST_LIST(_)) => probes += 1,
            Step::Finish(r) => {
                assert_eq!(
                    r,
                    Err(MissionError::TimedOut {
                        kind: MissionKind::Mission,
                        stage: MissionStage::Ack
                    })
                );
                break;
            }
            other => panic!("{other:?}"),
        }
        assert!(probes <= usize::from(cfg.retries));
    }
    assert_eq!(probes, usize::from(cfg.retries));
}

// --- modelled ----------------------------------------------------------------

/// What matters of ArduPilot's `MissionItemProtocol` for one client.
struct ArduPilotModel {
    stored: Vec<MISSION_ITEM_INT_DATA>,
    receiving: bool,
    request_i: u16,
    count: u16,
    last_request_ms: u64,
    last_receive_ms: u64,
}

impl ArduPilotModel {
    fn new(old_mission: Vec<MISSION_ITEM_INT_DATA>) -> ArduPilotModel {
        ArduPilotModel {
            stored: old_mission,
            receiving: false,
            request_i: 0,
            count: 0,
            last_request_ms: 0,
            last_receive_ms: 0,
        }
    }

    fn ack(&self, r: MavMissionResult) -> MavMessage {
        ack(r)
    }

    fn request(&mut self, now: u64) -> MavMessage {
        self.last_request_ms = now;
        req(self.request_i)
    }

    fn handle(&mut self, msg: &MavMessage, now: u64) -> Option<MavMessage> {
        match msg {
            MavMessage::MISSION_COUNT(c) => {
                self.stored.truncate(usize::from(c.count));
                if c.count == 0 {
                    return Some(self.ack(MavMissionResult::MAV_MISSION_ACCEPTED));
                }
                self.receiving = true;
                self.count = c.count;
                self.request_i = 0;
                self.last_receive_ms = now;
                Some(self.request(now))
            }
            MavMessage::MISSION_ITEM_INT(it) => {
                if !self.receiving {
                    return Some(self.ack(MavMissionResult::MAV_MISSION_ERROR));
                }
                if it.seq != self.request_i {
                    return Some(self.ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE));
                }
                let i = usize::from(it.seq);
                if i < self.stored.len() {
                    self.stored[i] = it.clone();
                } else {
                    self.stored.push(it.clone());
                }
                self.last_receive_ms = now;
                self.request_i += 1;
                if self.request_i == self.count {
                    self.receiving = false;
                    return Some(self.ack(MavMissionResult::MAV_MISSION_ACCEPTED));
                }
                Some(self.request(now))
            }
            MavMessage::MISSION_REQUEST_LIST(_) => Some(if self.receiving {
                self.ack(MavMissionResult::MAV_MISSION_DENIED)
            } else {
                count(self.stored.len() as u16)
            }),
            MavMessage::MISSION_REQUEST_INT(r) => {
                if self.receiving {
                    return Some(self.ack(MavMissionResult::MAV_MISSION_DENIED));
                }
                Some(match self.stored.get(usize::from(r.seq)) {
                    Some(it) => {
                        let mut it = it.clone();
                        it.target_system = US.0;
                        it.target_component = US.1;
                        MavMessage::MISSION_ITEM_INT(it)
                    }
                    None => self.ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE),
                })
            }
            _ => None,
        }
    }

    /// `MissionItemProtocol::update`: cancel after 8 s without an item, re-ask every 1 s.
    fn tick(&mut self, now: u64) -> Option<MavMessage> {
        if !self.receiving {
            return None;
        }
        if now - self.last_receive_ms > 8000 {
            self.receiving = false;
            return Some(self.ack(MavMissionResult::MAV_MISSION_OPERATION_CANCELLED));
        }
        if now - self.last_request_ms > 1000 {
            return Some(self.request(now));
        }
        None
    }
}

struct Outcome {
    result: Result<(), MissionError>,
    elapsed_ms: u64,
    frames_to_vehicle: usize,
}

/// One upload attempt over a link that drops each frame with probability `loss`, 5 ms each way.
fn run_attempt(
    model: &mut ArduPilotModel,
    items: &[MISSION_ITEM_INT_DATA],
    loss: f64,
    rng: &mut SmallRng,
    start_ms: u64,
) -> Outcome {
    const LATENCY_MS: u64 = 5;
    let mut up = Upload::new(
        MissionKind::Mission,
        items.to_vec(),
        peers(),
        MissionConfig::default(),
    )
    .unwrap();
    let mut to_vehicle: VecDeque<(u64, MavMessage)> = VecDeque::new();
    let mut to_us: VecDeque<(u64, MavMessage)> = VecDeque::new();
    let mut now = start_ms;
    let mut frames_to_vehicle = 0;
    let send =
        |q: &mut VecDeque<(u64, MavMessage)>, m: MavMessage, now: u64, rng: &mut SmallRng| {
            if !rng.random_bool(loss) {
                q.push_back((now + LATENCY_MS, m));
            }
        };
    let first = up.start(MonoTime::from_ms(now));
    frames_to_vehicle += 1;
    send(&mut to_vehicle, first, now, rng);
    let mut next_tick = now + 10;
    loop {
        assert!(now < start_ms + 120_000, "an upload attempt ran 120 s");
        let next = [
            to_vehicle.front().map(|e| e.0),
            to_us.front().map(|e| e.0),
            Some(up.deadline().as_ms()),
            Some(next_tick),
        ]
        .into_iter()
        .flatten()
        .min()
        .unwrap();
        now = now.max(next);
        let step = if let Some((t, _)) = to_us.front()
            && *t <= now
        {
            let (_, m) = to_us.pop_front().unwrap();
            up.on_message(&vehicle(), &m, MonoTime::from_ms(now))
        } else if let Some((t, _)) = to_vehicle.front()
            && *t <= now
        {
            let (_, m) = to_vehicle.pop_front().unwrap();
            if let Some(reply) = model.handle(&m, now) {
                send(&mut to_us, reply, now, rng);
            }
            continue;
        } else if now >= next_tick {
            next_tick = now + 10;
            if let Some(m) = model.tick(now) {
                send(&mut to_us, m, now, rng);
            }
            continue;
        } else {
            up.on_timeout(MonoTime::from_ms(now))
        };
        match step {
            Step::Wait => {}
            Step::Send(m) => {
                frames_to_vehicle += 1;
                send(&mut to_vehicle, m, now, rng);
            }
            Step::SendAll(ms) => {
                for m in ms {
                    frames_to_vehicle += 1;
                    send(&mut to_vehicle, m, now, rng);
                }
            }
            Step::SendAndFinish(m, r) => {
                frames_to_vehicle += 1;
                send(&mut to_vehicle, m, now, rng);
                return Outcome {
                    result: r,
                    elapsed_ms: now - start_ms,
                    frames_to_vehicle,
                };
            }
            Step::Finish(r) => {
                return Outcome {
                    result: r,
                    elapsed_ms: now - start_ms,
                    frames_to_vehicle,
                };
            }
        }
    }
}

fn holds(model: &ArduPilotModel, items: &[MISSION_ITEM_INT_DATA]) -> bool {
    model.stored.len() == items.len()
        && model
            .stored
            .iter()
            .zip(items)
            .all(|(a, b)| (a.command, a.x, a.y) == (b.command, b.x, b.y))
}

#[test]
fn an_upload_that_reports_success_always_left_our_list_on_the_vehicle() {
    let items = wire(30);
    // The vehicle holds an older mission of the same length, so a count alone proves nothing.
    let old = wire(30).into_iter().rev().collect::<Vec<_>>();
    let mut nacks = 0;
    let mut ok = 0;
    for seed in 0..300u64 {
        let mut rng = SmallRng::seed_from_u64(seed);
        let mut model = ArduPilotModel::new(old.clone());
        let out = run_attempt(&mut model, &items, 0.2, &mut rng, 0);
        match &out.result {
            Ok(()) => {
                ok += 1;
                assert!(
                    holds(&model, &items),
                    "seed {seed}: success reported, list not stored"
                );
            }
            Err(MissionError::Nack { code, .. }) => {
                assert_eq!(
                    *code,
                    MissionAckError::OperationCancelled,
                    "seed {seed}: only the vehicle giving up may end an attempt with a NACK"
                );
                nacks += 1;
            }
            Err(_) => {}
        }
    }
    assert!(
        ok >= 270,
        "{ok} of 300 single attempts succeeded at 20 % loss ({nacks} cancelled)"
    );
}

#[test]
fn with_whole_upload_retries_every_seed_succeeds_at_twenty_percent_loss() {
    let items = wire(50);
    let mut worst_ms = 0;
    let mut total_ms = 0;
    for seed in 0..200u64 {
        let mut rng = SmallRng::seed_from_u64(1000 + seed);
        let mut model = ArduPilotModel::new(Vec::new());
        let mut t = 0;
        let mut result = Err(MissionError::LinkClosed);
        for _attempt in 0..MissionConfig::default().upload_attempts {
            let out = run_attempt(&mut model, &items, 0.2, &mut rng, t);
            t += out.elapsed_ms;
            if std::env::var("UPLOAD_DEBUG").is_ok() {
                eprintln!("seed {seed}: {:?} after {} ms", out.result, out.elapsed_ms);
            }
            result = out.result;
            if result.is_ok() {
                break;
            }
        }
        assert_eq!(result, Ok(()), "seed {seed}");
        assert!(holds(&model, &items), "seed {seed}");
        worst_ms = worst_ms.max(t);
        total_ms += t;
    }
    let mean_ms = total_ms / 200;
    // Each lost request or answer (36 % of round trips at 20 % each way)
    // costs the vehicle's 1 s re-ask: about 0.56 s an item on average.
    let per_item_ms = mean_ms / items.len() as u64;
    assert!(
        (300..800).contains(&per_item_ms),
        "mean {mean_ms} ms ({per_item_ms} ms an item), worst {worst_ms} ms"
    );
}

#[test]
fn without_loss_the_client_sends_exactly_one_frame_per_request() {
    let items = wire(20);
    let mut rng = SmallRng::seed_from_u64(7);
    let mut model = ArduPilotModel::new(Vec::new());
    let out = run_attempt(&mut model, &items, 0.0, &mut rng, 0);
    assert_eq!(out.result, Ok(()));
    assert_eq!(
        out.frames_to_vehicle,
        1 + items.len(),
        "COUNT and one item per request"
    );
    assert_eq!(out.elapsed_ms, 10 * (1 + items.len() as u64));
}
