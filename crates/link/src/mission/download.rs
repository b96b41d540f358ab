//! One download of one list: we ask, with a window of requests in flight,
//! and put the items back in order. ArduPilot may answer with MISSION_ITEM.

// MISSION_ITEM is deprecated in the dialect, but ArduPilot still sends it.
#![allow(deprecated)]

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{MISSION_ITEM_INT_DATA, MavMessage, MavMissionType};
use mxd_core::time::MonoTime;

use super::{
    Endpoints, MissionAckError, MissionConfig, MissionError, MissionKind, MissionStage, Step,
    accepted_ack, request_item, request_list,
};

type DownloadStep = Step<Result<Vec<MISSION_ITEM_INT_DATA>, MissionError>>;

#[derive(Debug)]
pub struct Download {
    kind: MissionKind,
    peers: Endpoints,
    config: MissionConfig,
    count: Option<u16>,
    items: Vec<MISSION_ITEM_INT_DATA>,
    /// Items that arrived ahead of the next one expected, by seq.
    ahead: std::collections::BTreeMap<u16, MISSION_ITEM_INT_DATA>,
    /// Every seq below this has been requested since the last timeout.
    requested: u16,
    timeouts_in_a_row: u8,
    deadline: MonoTime,
}

impl Download {
    /// `config.download_window` requests in flight at once (at least one).
    pub fn new(kind: MissionKind, peers: Endpoints, config: MissionConfig) -> Download {
        Download {
            kind,
            peers,
            config,
            count: None,
            items: Vec::new(),
            ahead: std::collections::BTreeMap::new(),
            requested: 0,
            timeouts_in_a_row: 0,
            deadline: MonoTime::ZERO,
        }
    }

    fn window(&self) -> u16 {
        self.config.download_window.max(1)
    }

    /// Requests for the seqs not yet asked for within the window.
    fn fill_window(&mut self, from: u16) -> Vec<MavMessage> {
        let count = self.count.unwrap_or(0);
        let have = self.items.len() as u16;
        let end = have.saturating_add(self.window()).min(count);
        let start = from.max(have);
        let asks = (start..end)
            .filter(|seq| !self.ahead.contains_key(seq))
            .map(|seq| request_item(&self.peers, self.kind, seq))
            .collect();
        self.requested = self.requested.max(end);
        asks
    }

    fn take(&mut self, item: MISSION_ITEM_INT_DATA, now: MonoTime) -> DownloadStep {
        let count = self.count.unwrap_or(0);
        let have = self.items.len() as u16;
        if item.seq < have || item.seq >= count {
            return Step::Wait;
        }
        self.ahead.insert(item.seq, item);
        if !self.ahead.contains_key(&have) {
            return Step::Wait;
        }
        while let Some(next) = self.ahead.remove(&(self.items.len() as u16)) {
            self.items.push(next);
        }
        self.next_or_finish(now)
    }

    pub fn start(&mut self, now: MonoTime) -> MavMessage {
        self.deadline = now + self.config.first_reply_timeout;
        request_list(&self.peers, self.kind)
    }

    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    fn next_or_finish(&mut self, now: MonoTime) -> DownloadStep {
        let count = self.count.unwrap_or(0);
        let have = self.items.len() as u16;
        if have >= count {
            return Step::SendAndFinish(
                accepted_ack(&self.peers, self.kind),
                Ok(std::mem::take(&mut self.items)),
            );
        }
        self.timeouts_in_a_row = 0;
        self.deadline = now + self.config.item_timeout;
        let mut asks = self.fill_window(self.requested);
        match asks.len() {
            0 => Step::Wait,
            1 => Step::Send(asks.remove(0)),
            _ => Step::SendAll(asks),
        }
    }

    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now: MonoTime,
    ) -> Step<Result<Vec<MISSION_ITEM_INT_DATA>, MissionError>> {
        let kind = self.kind.wire();
        let peers = self.peers;
        let ours = |mission_type: MavMissionType, ts: u8, tc: u8| {
            mission_type == kind && peers.is_reply(header, ts, tc)
        };
        match msg {
            MavMessage::MISSION_COUNT(c)
                if ours(c.mission_type, c.target_system, c.target_component) =>
            {
                if self.count.is_none() {
                    self.count = Some(c.count);
                    return self.next_or_finish(now);
                }
                Step::Wait
            }
            MavMessage::MISSION_ITEM_INT(item)
                if ours(item.mission_type, item.target_system, item.target_component) =>
            {
                if self.count.is_some() {
                    return self.take(item.clone(), now);
                }
                Step::Wait
            }
            MavMessage::MISSION_ITEM(item)
                if ours(item.mission_type, item.target_system, item.target_component) =>
            {
                if self.count.is_some() {
                    return self.take(
                        MISSION_ITEM_INT_DATA {
                            param1: item.param1,
                            param2: item.param2,
                            param3: item.param3,
                            param4: item.param4,
                            x: (f64::from(item.x) * 1e7).round() as i32,
                            y: (f64::from(item.y) * 1e7).round() as i32,
                            z: item.z,
                            seq: item.seq,
                            command: item.command,
                            target_system: item.target_system,
                            target_component: item.target_component,
                            frame: item.frame,
                            current: item.current,
                            autocontinue: item.autocontinue,
                            mission_type: item.mission_type,
                        },
                        now,
                    );
                }
                Step::Wait
            }
            MavMessage::MISSION_ACK(a)
                if ours(a.mission_type, a.target_system, a.target_component) =>
            {
                match MissionAckError::from_wire(a.mavtype) {
                    Some(code) => Step::Finish(Err(MissionError::Nack {
                        kind: self.kind,
                        code,
                    })),
                    None => Step::Wait,
                }
            }
            _ => Step::Wait,
        }
    }

    pub fn on_timeout(
        &mut self,
        now: MonoTime,
    ) -> Step<Result<Vec<MISSION_ITEM_INT_DATA>, MissionError>> {
        self.timeouts_in_a_row = self.timeouts_in_a_row.saturating_add(1);
        let stage = if self.count.is_some() {
            MissionStage::Items
        } else {
            MissionStage::List
        };
        if self.timeouts_in_a_row > self.config.retries {
            return Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage,
            }));
        }
        if self.count.is_some() {
            // Ask again for every outstanding item of the window.
            self.deadline = now + self.config.item_timeout;
            self.requested = 0;
            let mut asks = self.fill_window(0);
            if asks.len() == 1 {
                Step::Send(asks.remove(0))
            } else {
                Step::SendAll(asks)
            }
        } else {
            self.deadline = now + self.config.first_reply_timeout;
            Step::Send(request_list(&self.peers, self.kind))
        }
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::MISSION_COUNT_DATA;
    use mxd_core::telemetry::AutopilotKind;

    use super::*;
    use crate::mission::fixtures::{compare_plans, h, peers, plan};
    use crate::mission::{decode_mission, encode_mission};

    #[test]
    fn download_keeps_a_window_of_requests_in_flight_and_reorders() {
        let wire = encode_mission(&plan(), AutopilotKind::ArduPilot, None).unwrap();
        let n = wire.len() as u16;
        assert!(n > 5, "the plan is long enough to show the window");
        let cfg = MissionConfig {
            download_window: 3,
            ..MissionConfig::default()
        };
        let mut dl = Download::new(MissionKind::Mission, peers(), cfg);
        dl.start(MonoTime::ZERO);
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: n,
            ..Default::default()
        });
        let seqs = |step: &DownloadStep| -> Vec<u16> {
            let one = |m: &MavMessage| match m {
                MavMessage::MISSION_REQUEST_INT(r) => r.seq,
                other => panic!("{other:?}"),
            };
            match step {
                Step::Send(m) => vec![one(m)],
                Step::SendAll(ms) => ms.iter().map(one).collect(),
                Step::Wait => vec![],
                other => panic!("{other:?}"),
            }
        };
        let item = |seq: u16| {
            let mut it = wire[usize::from(seq)].clone();
            it.seq = seq;
            MavMessage::MISSION_ITEM_INT(it)
        };
        let step = dl.on_message(&h(), &count, MonoTime::ZERO);
        assert_eq!(seqs(&step), vec![0, 1, 2], "three asked at once");
        // 1 arrives before 0: kept, nothing new asked until 0 is in.
        assert_eq!(
            seqs(&dl.on_message(&h(), &item(1), MonoTime::ZERO)),
            Vec::<u16>::new()
        );
        assert_eq!(
            seqs(&dl.on_message(&h(), &item(0), MonoTime::ZERO)),
            vec![3, 4]
        );
        // 2 is lost: the timeout asks again for all of the window not in.
        let at = dl.deadline();
        assert_eq!(seqs(&dl.on_timeout(at)), vec![2, 3, 4]);
        let mut step = dl.on_message(&h(), &item(2), at);
        for seq in 3..n {
            step = dl.on_message(&h(), &item(seq), at);
        }
        let Step::SendAndFinish(MavMessage::MISSION_ACK(_), Ok(items)) = step else {
            panic!("{step:?}")
        };
        assert_eq!(
            items.iter().map(|i| i.seq).collect::<Vec<_>>(),
            (0..n).collect::<Vec<_>>()
        );
        assert_eq!(
            compare_plans(
                &plan(),
                &decode_mission(&items, AutopilotKind::ArduPilot).unwrap()
            ),
            Ok(())
        );
    }

    #[test]
    fn download_one_at_a_time_requests_each_item_and_acks() {
        let wire = encode_mission(&plan(), AutopilotKind::ArduPilot, None).unwrap();
        let cfg = MissionConfig {
            download_window: 1,
            ..MissionConfig::default()
        };
        let mut dl = Download::new(MissionKind::Mission, peers(), cfg);
        assert!(matches!(
            dl.start(MonoTime::ZERO),
            MavMessage::MISSION_REQUEST_LIST(_)
        ));
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: wire.len() as u16,
            ..Default::default()
        });
        let mut step = dl.on_message(&h(), &count, MonoTime::ZERO);
        for (i, it) in wire.iter().enumerate() {
            assert!(
                matches!(&step, Step::Send(MavMessage::MISSION_REQUEST_INT(r)) if usize::from(r.seq) == i),
                "{step:?}"
            );
            let mut it = it.clone();
            it.seq = i as u16;
            if i == 2 {
                // A lost item: the timeout re-asks for the same seq.
                assert!(
                    matches!(dl.on_timeout(dl.deadline()), Step::Send(MavMessage::MISSION_REQUEST_INT(r)) if r.seq == 2)
                );
            }
            step = dl.on_message(&h(), &MavMessage::MISSION_ITEM_INT(it), MonoTime::ZERO);
        }
        let Step::SendAndFinish(MavMessage::MISSION_ACK(_), Ok(items)) = step else {
            panic!("{step:?}")
        };
        assert_eq!(
            compare_plans(
                &plan(),
                &decode_mission(&items, AutopilotKind::ArduPilot).unwrap()
            ),
            Ok(())
        );
    }
}
