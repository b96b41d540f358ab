//! One upload of one list, driven by the vehicle. ArduPilot asks with
//! MISSION_REQUEST only and PX4 with MISSION_REQUEST_INT, so both are
//! answered with MISSION_ITEM_INT.

// MISSION_REQUEST is deprecated in the dialect, but ArduPilot still sends it.
#![allow(deprecated)]

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{
    MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MavMessage, MavMissionResult, MavMissionType,
};
use mxd_core::time::MonoTime;

use super::{
    Endpoints, MissionAckError, MissionConfig, MissionError, MissionKind, MissionStage, Step,
    accepted_ack, request_item, request_list,
};

/// Where an upload stands.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum UploadPhase {
    /// MISSION_COUNT sent, no request yet.
    Count,
    /// The vehicle asks for items and we answer; it re-asks on its own timer.
    Items,
    /// The last item went out; waiting for the final MISSION_ACK.
    Finishing,
    /// The vehicle went quiet after the last item: MISSION_REQUEST_LIST sent
    /// to learn whether it finished (it answers MISSION_COUNT) or is still
    /// receiving (ArduPilot answers DENIED, PX4 nothing).
    ConfirmCount,
    /// It reported our count; asking for the last item to be sure it is ours.
    ConfirmLastItem,
}

/// How an upload learned that the vehicle has the list.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum UploadConfirmation {
    /// The final MISSION_ACK ACCEPTED.
    Ack,
    /// The final ACK was lost: the vehicle reported our count and our last item.
    Readback,
}

/// One upload of one list, driven by the vehicle.
///
/// The vehicle asks for every item (MISSION_REQUEST or _INT) and re-asks on
/// its own timer (ArduPilot every second, PX4 faster), so this side answers
/// each request with the item asked for and sends nothing on its own while
/// items flow: a resend the vehicle did not ask for only earns a MISSION_ACK
/// INVALID_SEQUENCE from ArduPilot, which is why that code is not treated as
/// a rejection mid-transfer. ArduPilot never repeats a lost final ACK, so
/// when the vehicle stays quiet after the last item the upload asks it what
/// it stored (count, then the last item) instead of starting over.
#[derive(Debug)]
pub struct Upload {
    kind: MissionKind,
    items: Vec<MISSION_ITEM_INT_DATA>,
    peers: Endpoints,
    config: MissionConfig,
    phase: UploadPhase,
    /// Consecutive COUNT resends or probes without an answer that moved things on.
    tries: u8,
    /// Requests answered; bounded so a confused vehicle cannot keep us forever.
    answered: usize,
    /// How often the last item has gone out (the vehicle asked that often).
    last_item_answers: u8,
    /// A MISSION_REQUEST_LIST went out and its answer has not come back.
    probe_outstanding: bool,
    deadline: MonoTime,
    confirmation: Option<UploadConfirmation>,
}

impl Upload {
    pub fn new(
        kind: MissionKind,
        mut items: Vec<MISSION_ITEM_INT_DATA>,
        peers: Endpoints,
        config: MissionConfig,
    ) -> Result<Upload, MissionError> {
        if u16::try_from(items.len()).is_err() {
            return Err(MissionError::TooManyItems {
                kind,
                count: items.len(),
            });
        }
        for (seq, item) in items.iter_mut().enumerate() {
            item.seq = seq as u16;
            item.mission_type = kind.wire();
            item.target_system = peers.vehicle_system;
            item.target_component = peers.vehicle_component;
        }
        Ok(Upload {
            kind,
            items,
            peers,
            config,
            phase: UploadPhase::Count,
            tries: 0,
            answered: 0,
            last_item_answers: 0,
            probe_outstanding: false,
            deadline: MonoTime::ZERO,
            confirmation: None,
        })
    }

    fn count(&self) -> u16 {
        self.items.len() as u16
    }

    fn count_message(&self) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.count(),
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mission_type: self.kind.wire(),
            opaque_id: 0,
        })
    }

    fn last_item_request(&self) -> MavMessage {
        request_item(&self.peers, self.kind, self.count().saturating_sub(1))
    }

    pub fn start(&mut self, now: MonoTime) -> MavMessage {
        self.phase = UploadPhase::Count;
        self.deadline = now + self.config.first_reply_timeout;
        self.count_message()
    }

    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    /// How the vehicle confirmed the list, once the upload has succeeded.
    pub fn confirmation(&self) -> Option<UploadConfirmation> {
        self.confirmation
    }

    fn done(&mut self, how: UploadConfirmation) -> Result<(), MissionError> {
        self.confirmation = Some(how);
        Ok(())
    }

    fn probe(&mut self, now: MonoTime) -> Step<Result<(), MissionError>> {
        self.tries = self.tries.saturating_add(1);
        if self.tries > self.config.retries {
            return Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage: MissionStage::Ack,
            }));
        }
        self.phase = UploadPhase::ConfirmCount;
        self.probe_outstanding = true;
        self.deadline = now + self.config.first_reply_timeout;
        Step::Send(request_list(&self.peers, self.kind))
    }

    fn on_request(&mut self, seq: u16, now: MonoTime) -> Step<Result<(), MissionError>> {
        let Some(item) = self.items.get(usize::from(seq)) else {
            // Beyond our count: the vehicle's confusion; its ACK or our bound ends it.
            return Step::Wait;
        };
        let item = item.clone();
        self.answered += 1;
        if self.answered > self.request_budget() {
            return Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage: MissionStage::Items,
            }));
        }
        self.tries = 0;
        if seq.checked_add(1) == Some(self.count()) {
            self.last_item_answers = self.last_item_answers.saturating_add(1);
            self.phase = UploadPhase::Finishing;
            self.deadline = now + self.config.ack_grace;
        } else {
            self.phase = UploadPhase::Items;
            self.deadline = now + self.config.request_silence;
        }
        Step::Send(MavMessage::MISSION_ITEM_INT(item))
    }

    /// Generous: every item asked for four times, plus the retry budget.
    fn request_budget(&self) -> usize {
        4 * self.items.len() + 4 * usize::from(self.config.retries) + 8
    }

    fn on_ack(
        &mut self,
        result: MavMissionResult,
        now: MonoTime,
    ) -> Step<Result<(), MissionError>> {
        let code = match MissionAckError::from_wire(result) {
            None if self.last_item_answers > 0 || self.items.is_empty() => {
                return Step::Finish(self.done(UploadConfirmation::Ack));
            }
            // An acceptance before the vehicle had our last item belongs to an
            // earlier exchange.
            None => return Step::Wait,
            Some(code) => code,
        };
        match (code, self.phase) {
            // ArduPilot's answer to an item it did not ask for (a duplicate, or
            // one from an earlier attempt); it goes on asking, so this never
            // ends the upload. A vehicle that means it runs into our bounds.
            (MissionAckError::InvalidSequence, _) => Step::Wait,
            // ArduPilot answers MISSION_REQUEST_LIST with DENIED while it is
            // still receiving: it has not got the last item and will ask again
            // (possibly before this answer arrives).
            (MissionAckError::Denied, phase) if self.probe_outstanding => {
                self.probe_outstanding = false;
                if phase == UploadPhase::ConfirmCount {
                    self.phase = UploadPhase::Finishing;
                    self.deadline = now + self.config.ack_grace;
                }
                Step::Wait
            }
            // ERROR after the last item is ArduPilot refusing the list (its
            // `complete()` or storing failed), unless the vehicle asked for
            // the last item twice: then it may be the answer to the second
            // copy once it had finished (no longer receiving), with the
            // ACCEPTED for the first lost. The probe tells which.
            (MissionAckError::Error, UploadPhase::Finishing) if self.last_item_answers > 1 => {
                self.probe(now)
            }
            (MissionAckError::Error, UploadPhase::ConfirmCount | UploadPhase::ConfirmLastItem)
                if self.last_item_answers > 1 =>
            {
                Step::Wait
            }
            (code, _) => Step::Finish(Err(MissionError::Nack {
                kind: self.kind,
                code,
            })),
        }
    }

    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now: MonoTime,
    ) -> Step<Result<(), MissionError>> {
        let ours = |mission_type: MavMissionType, ts: u8, tc: u8| {
            mission_type == self.kind.wire() && self.peers.is_reply(header, ts, tc)
        };
        match msg {
            MavMessage::MISSION_REQUEST_INT(r)
                if ours(r.mission_type, r.target_system, r.target_component) =>
            {
                self.on_request(r.seq, now)
            }
            MavMessage::MISSION_REQUEST(r)
                if ours(r.mission_type, r.target_system, r.target_component) =>
            {
                self.on_request(r.seq, now)
            }
            MavMessage::MISSION_ACK(a)
                if ours(a.mission_type, a.target_system, a.target_component) =>
            {
                self.on_ack(a.mavtype, now)
            }
            MavMessage::MISSION_COUNT(c)
                if self.phase == UploadPhase::ConfirmCount
                    && ours(c.mission_type, c.target_system, c.target_component) =>
            {
                self.probe_outstanding = false;
                if c.count != self.count() {
                    return Step::Finish(Err(MissionError::TimedOut {
                        kind: self.kind,
                        stage: MissionStage::Unconfirmed,
                    }));
                }
                if self.items.len() <= 1 {
                    // Nothing to read back that the vehicle keeps as sent
                    // (ArduPilot reports its own home at seq 0).
                    return Step::Finish(self.done(UploadConfirmation::Readback));
                }
                self.phase = UploadPhase::ConfirmLastItem;
                self.deadline = now + self.config.first_reply_timeout;
                Step::Send(self.last_item_request())
            }
            MavMessage::MISSION_ITEM_INT(it)
                if self.phase == UploadPhase::ConfirmLastItem
                    && it.seq.checked_add(1) == Some(self.count())
                    && ours(it.mission_type, it.target_system, it.target_component) =>
            {
                let sent = &self.items[self.items.len() - 1];
                let same = it.command == sent.command && it.x == sent.x && it.y == sent.y;
                let result = if same {
                    self.done(UploadConfirmation::Readback)
                } else {
                    Err(MissionError::TimedOut {
                        kind: self.kind,
                        stage: MissionStage::Unconfirmed,
                    })
                };
                Step::SendAndFinish(accepted_ack(&self.peers, self.kind), result)
            }
            _ => Step::Wait,
        }
    }

    pub fn on_timeout(&mut self, now: MonoTime) -> Step<Result<(), MissionError>> {
        match self.phase {
            UploadPhase::Count => {
                self.tries = self.tries.saturating_add(1);
                if self.tries > self.config.retries {
                    return Step::Finish(Err(MissionError::TimedOut {
                        kind: self.kind,
                        stage: MissionStage::Count,
                    }));
                }
                self.deadline = now + self.config.first_reply_timeout;
                Step::Send(self.count_message())
            }
            // A vehicle asking out of order may have finished after an earlier seq.
            UploadPhase::Items if self.last_item_answers > 0 => self.probe(now),
            // The vehicle re-asks on its own; this long a silence means it
            // gave up (its OPERATION_CANCELLED lost) or the link is gone.
            UploadPhase::Items => Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage: MissionStage::Items,
            })),
            UploadPhase::Finishing | UploadPhase::ConfirmCount => self.probe(now),
            UploadPhase::ConfirmLastItem => {
                self.tries = self.tries.saturating_add(1);
                if self.tries > self.config.retries {
                    return Step::Finish(Err(MissionError::TimedOut {
                        kind: self.kind,
                        stage: MissionStage::Ack,
                    }));
                }
                self.deadline = now + self.config.first_reply_timeout;
                Step::Send(self.last_item_request())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::{
        MISSION_ACK_DATA, MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA,
    };
    use mxd_core::telemetry::AutopilotKind;

    use super::*;
    use crate::mission::encode_mission;
    use crate::mission::fixtures::{h, peers, plan};

    fn req(seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
            seq,
            target_system: 1,
            target_component: 191,
            ..Default::default()
        })
    }

    fn req_int(seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 1,
            target_component: 191,
            ..Default::default()
        })
    }

    fn ack(r: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            mavtype: r,
            ..Default::default()
        })
    }

    fn sent_seq(step: &Step<Result<(), MissionError>>) -> u16 {
        match step {
            Step::Send(MavMessage::MISSION_ITEM_INT(i)) => i.seq,
            other => panic!("expected an item, got {other:?}"),
        }
    }

    #[test]
    fn upload_answers_any_requested_seq_in_any_order_and_twice() {
        let wire = encode_mission(&plan(), AutopilotKind::Px4, None).unwrap();
        let mut up = Upload::new(
            MissionKind::Mission,
            wire,
            peers(),
            MissionConfig::default(),
        )
        .unwrap();
        let count = up.start(MonoTime::ZERO);
        assert!(matches!(count, MavMessage::MISSION_COUNT(c) if c.count == 7));
        let t = MonoTime::from_ms(10);
        assert_eq!(sent_seq(&up.on_message(&h(), &req(0), t)), 0);
        assert_eq!(sent_seq(&up.on_message(&h(), &req_int(2), t)), 2);
        assert_eq!(sent_seq(&up.on_message(&h(), &req_int(1), t)), 1);
        assert_eq!(sent_seq(&up.on_message(&h(), &req_int(1), t)), 1);
        assert_eq!(up.on_message(&h(), &req_int(99), t), Step::Wait);
        assert_eq!(sent_seq(&up.on_message(&h(), &req(6), t)), 6);
        assert_eq!(
            up.on_message(&h(), &ack(MavMissionResult::MAV_MISSION_ACCEPTED), t),
            Step::Finish(Ok(()))
        );
    }

    #[test]
    fn upload_nack_is_typed() {
        let codes = [
            (MavMissionResult::MAV_MISSION_ERROR, MissionAckError::Error),
            (
                MavMissionResult::MAV_MISSION_NO_SPACE,
                MissionAckError::NoSpace,
            ),
            (
                MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
                MissionAckError::InvalidParam { param: 5 },
            ),
            (
                MavMissionResult::MAV_MISSION_DENIED,
                MissionAckError::Denied,
            ),
            (
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                MissionAckError::OperationCancelled,
            ),
        ];
        for (wire, code) in codes {
            let mut up = Upload::new(
                MissionKind::Mission,
                vec![],
                peers(),
                MissionConfig::default(),
            )
            .unwrap();
            up.start(MonoTime::ZERO);
            assert_eq!(
                up.on_message(&h(), &ack(wire), MonoTime::ZERO),
                Step::Finish(Err(MissionError::Nack {
                    kind: MissionKind::Mission,
                    code
                }))
            );
        }
        let mut up = Upload::new(
            MissionKind::Mission,
            vec![],
            peers(),
            MissionConfig::default(),
        )
        .unwrap();
        up.start(MonoTime::ZERO);
        let invalid_sequence = ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
        assert_eq!(
            up.on_message(&h(), &invalid_sequence, MonoTime::ZERO),
            Step::Wait,
            "INVALID_SEQUENCE never ends an upload"
        );
    }

    #[test]
    fn silent_vehicle_gets_count_resent_then_times_out() {
        let cfg = MissionConfig::default();
        let mut up = Upload::new(MissionKind::Fence, vec![], peers(), cfg).unwrap();
        up.start(MonoTime::ZERO);
        assert_eq!(up.deadline(), MonoTime::from_ms(1500));
        for _ in 0..cfg.retries {
            let at = up.deadline();
            assert!(matches!(
                up.on_timeout(at),
                Step::Send(MavMessage::MISSION_COUNT(_))
            ));
        }
        assert_eq!(
            up.on_timeout(up.deadline()),
            Step::Finish(Err(MissionError::TimedOut {
                kind: MissionKind::Fence,
                stage: MissionStage::Count
            }))
        );
    }
}
