//! The scan controller's rules: detections become target candidates, and
//! the operator's decisions about them become middle-waypoint hints and
//! target-follow.
//!
//! A detector on the companion reports what it sees (a track id, a class, a
//! confidence, and where: a position, or a bearing and range from the
//! vehicle). Most of it is noise or already known: a detection below the
//! confidence floor, or within the de-duplication radius of a map object of
//! the same class pulled before the flight, proposes nothing. What remains
//! is one candidate per target (tracks of the same class that land within
//! the radius merge), ranked by how close it lies to the route the vehicle
//! flew, and proposed to the operator once. The operator's signed decisions
//! come back as [`Decision`]s: *confirm* hands the executor a middle
//! waypoint over the target; *follow* (only in FLY_MISSION) starts
//! target-follow, and every fresh sighting then moves the follow target;
//! *release*, the target lost (no sighting for `lost_after`) or the follow
//! running out of time (`follow_timeout`) end it, and the executor resumes
//! the route. Confirmed targets become map objects for the post-flight
//! diff. Like the executor, this is a pure function of (state, input, now):
//! the actor feeds it and routes its outputs.

pub mod feed;

use std::collections::BTreeMap;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::executor::{FlightState, TargetFollowEvent};
use crate::position::{AltFrame, LatLon, Location};
use crate::time::MonoTime;

/// A target candidate's number, stable for the flight; also the hint id of
/// its middle waypoint. The operator sees it with the flight's number
/// ([`candidate_id_text`]), so a decision about a candidate of another
/// flight (a scan controller started since) names no candidate of this one.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct CandidateId(pub u64);

/// Where a detection is.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum DetectionPosition {
    At {
        lat_deg: f64,
        lon_deg: f64,
    },
    /// From the vehicle's position when it was seen.
    BearingRange {
        bearing_deg: f64,
        range_m: f64,
    },
}

/// One report of the detector.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub track_id: u64,
    pub class: String,
    /// 0 to 1.
    pub confidence: f64,
    pub position: DetectionPosition,
    pub seen_at: MonoTime,
}

/// A map object pulled before the flight: what is already known.
#[derive(Clone, Debug, PartialEq)]
pub struct KnownObject {
    pub id: String,
    pub class: String,
    pub position: LatLon,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CandidateStatus {
    Proposed,
    Confirmed,
    Rejected,
    Following,
}

/// A target as the operator sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct Candidate {
    pub id: CandidateId,
    /// The flight (scan controller) that proposed it.
    pub flight: u64,
    pub class: String,
    /// The highest confidence any sighting had.
    pub confidence: f64,
    /// The latest sighting.
    pub position: LatLon,
    pub first_seen: MonoTime,
    pub last_seen: MonoTime,
    /// Distance to the nearest point of the flown track: the ranking.
    pub distance_to_track_m: f64,
    pub status: CandidateStatus,
    /// Every detector track merged into this candidate.
    pub tracks: Vec<u64>,
}

/// A verified operator decision about a candidate.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Decision {
    Confirm(CandidateId),
    Reject(CandidateId),
    Follow(CandidateId),
    Release,
}

/// What the scan controller is told.
#[derive(Clone, Debug, PartialEq)]
pub enum ScanInput {
    Detection(Detection),
    /// The vehicle's position (from telemetry).
    Vehicle {
        position: LatLon,
        alt_rel_m: f64,
    },
    /// The map objects pulled for this mission.
    KnownObjects(Vec<KnownObject>),
    /// The executor entered a state.
    FlightState(FlightState),
    Decision(Decision),
    Tick,
}

/// What the scan controller asks for.
#[derive(Clone, Debug, PartialEq)]
pub enum ScanOutput {
    /// Tell the operator about a new target.
    Proposed(Candidate),
    /// The operator's decision could not be carried out, and why.
    DecisionRefused { decision: Decision, reason: String },
    /// Hand the executor a middle waypoint over a confirmed target.
    Hint { hint_id: u64, target: Location },
    /// A target-follow change for the executor.
    Follow(TargetFollowEvent),
    /// While following: fly here.
    FollowTarget(Location),
    /// A target the operator confirmed (for the post-flight MapObjects diff).
    Confirmed(Candidate),
}

/// Every limit the scan controller applies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanConfig {
    /// Detections below this confidence are ignored.
    pub min_confidence: f64,
    /// Sightings of one class closer than this are one target, and a
    /// target this close to a known map object of its class is known.
    pub dedup_radius_m: f64,
    /// Candidates kept at once; the ones furthest from the track go first.
    pub max_candidates: usize,
    /// A followed target not seen for this long is lost.
    #[serde(with = "humantime_serde")]
    pub lost_after: Duration,
    /// A follow ends after this long whatever happens.
    #[serde(with = "humantime_serde")]
    pub follow_timeout: Duration,
    /// The follow target moves at most this often...
    #[serde(with = "humantime_serde")]
    pub follow_update_interval: Duration,
    /// ...and only when the target moved at least this far.
    pub follow_update_min_m: f64,
    /// Flown-track samples kept for the ranking (one per 10 m flown).
    pub track_samples: usize,
}

impl Default for ScanConfig {
    fn default() -> ScanConfig {
        ScanConfig {
            min_confidence: 0.5,
            dedup_radius_m: 10.0,
            max_candidates: 64,
            lost_after: Duration::from_secs(10),
            follow_timeout: Duration::from_secs(120),
            follow_update_interval: Duration::from_secs(1),
            follow_update_min_m: 2.0,
            track_samples: 500,
        }
    }
}

/// The flown track is sampled every this many metres.
const TRACK_SPACING_M: f64 = 10.0;

#[derive(Clone, Debug)]
struct FollowState {
    candidate: CandidateId,
    started: MonoTime,
    last_target: Option<(LatLon, MonoTime)>,
}

/// See the module documentation.
#[derive(Clone, Debug, Default)]
pub struct ScanController {
    cfg: ScanConfig,
    flight: u64,
    candidates: BTreeMap<CandidateId, Candidate>,
    next_id: u64,
    known: Vec<KnownObject>,
    track: Vec<LatLon>,
    vehicle: Option<(LatLon, f64)>,
    state: Option<FlightState>,
    follow: Option<FollowState>,
}

/// `FLIGHT-N`: a candidate as the operator names it.
pub fn candidate_id_text(flight: u64, id: CandidateId) -> String {
    format!("{flight}-{}", id.0)
}

/// The flight and number of a [`candidate_id_text`].
pub fn parse_candidate_id(text: &str) -> Result<(u64, CandidateId), String> {
    let bad = || format!("candidate_id {text:?} is not FLIGHT-N");
    let (flight, n) = text.split_once('-').ok_or_else(bad)?;
    Ok((
        flight.parse().map_err(|_| bad())?,
        CandidateId(n.parse().map_err(|_| bad())?),
    ))
}

impl ScanController {
    /// A controller for flight 0 (tests, benches).
    pub fn new(cfg: ScanConfig) -> ScanController {
        Self::for_flight(cfg, 0)
    }

    /// A controller whose candidates belong to `flight` (the shell picks a
    /// number no earlier controller of this vehicle had).
    pub fn for_flight(cfg: ScanConfig, flight: u64) -> ScanController {
        ScanController {
            cfg,
            flight,
            next_id: 1,
            ..ScanController::default()
        }
    }

    pub fn flight(&self) -> u64 {
        self.flight
    }

    /// An operator's decision naming its candidate as [`candidate_id_text`]
    /// (`None` for release): one of another flight is refused, whatever
    /// this flight's candidate of the same number is.
    pub fn decide(
        &mut self,
        now: MonoTime,
        flight: Option<u64>,
        decision: Decision,
    ) -> Vec<ScanOutput> {
        match flight {
            Some(f) if f != self.flight => vec![ScanOutput::DecisionRefused {
                decision,
                reason: format!(
                    "the candidate is from flight {f}, not this one ({}); nothing was decided",
                    self.flight
                ),
            }],
            _ => self.step(now, ScanInput::Decision(decision)),
        }
    }

    pub fn step(&mut self, now: MonoTime, input: ScanInput) -> Vec<ScanOutput> {
        let mut out = Vec::new();
        match input {
            ScanInput::Detection(d) => self.on_detection(now, d, &mut out),
            ScanInput::Vehicle {
                position,
                alt_rel_m,
            } => self.on_vehicle(position, alt_rel_m),
            ScanInput::KnownObjects(objects) => self.known = objects,
            ScanInput::FlightState(state) => self.on_state(state),
            ScanInput::Decision(d) => self.on_decision(now, d, &mut out),
            ScanInput::Tick => {}
        }
        self.check_follow(now, &mut out);
        out
    }

    /// Candidates, nearest to the flown track first.
    pub fn ranked(&self) -> Vec<&Candidate> {
        let mut all: Vec<&Candidate> = self.candidates.values().collect();
        all.sort_by(|a, b| a.distance_to_track_m.total_cmp(&b.distance_to_track_m));
        all
    }

    pub fn candidate(&self, id: CandidateId) -> Option<&Candidate> {
        self.candidates.get(&id)
    }

    /// The candidate being followed, if any.
    pub fn following(&self) -> Option<CandidateId> {
        self.follow.as_ref().map(|f| f.candidate)
    }

    fn on_vehicle(&mut self, position: LatLon, alt_rel_m: f64) {
        self.vehicle = Some((position, alt_rel_m));
        if self
            .track
            .last()
            .is_none_or(|last| last.distance_m(&position) >= TRACK_SPACING_M)
        {
            self.track.push(position);
            if self.track.len() > self.cfg.track_samples.max(1) {
                self.track.remove(0);
            }
        }
    }

    fn distance_to_track_m(&self, p: LatLon) -> f64 {
        self.track
            .iter()
            .chain(self.vehicle.as_ref().map(|(v, _)| v))
            .map(|t| t.distance_m(&p))
            .fold(f64::INFINITY, f64::min)
    }

    fn resolve(&self, position: DetectionPosition) -> Option<LatLon> {
        match position {
            DetectionPosition::At { lat_deg, lon_deg } => {
                let ok = lat_deg.is_finite()
                    && lon_deg.is_finite()
                    && (-90.0..=90.0).contains(&lat_deg)
                    && (-180.0..=180.0).contains(&lon_deg);
                ok.then(|| LatLon::new(lat_deg, lon_deg))
            }
            DetectionPosition::BearingRange {
                bearing_deg,
                range_m,
            } => {
                let (vehicle, _) = self.vehicle?;
                (bearing_deg.is_finite() && range_m.is_finite() && range_m >= 0.0)
                    .then(|| vehicle.destination(bearing_deg, range_m))
            }
        }
    }

    fn on_detection(&mut self, now: MonoTime, d: Detection, out: &mut Vec<ScanOutput>) {
        // NaN is no confidence at all.
        if d.confidence.is_nan() || d.confidence < self.cfg.min_confidence {
            return;
        }
        let Some(at) = self.resolve(d.position) else {
            return;
        };
        let radius = self.cfg.dedup_radius_m;
        if self
            .known
            .iter()
            .any(|k| k.class == d.class && k.position.distance_m(&at) <= radius)
        {
            return;
        }
        let existing = self
            .candidates
            .values()
            .find(|c| c.tracks.contains(&d.track_id))
            .or_else(|| {
                self.candidates
                    .values()
                    .find(|c| c.class == d.class && c.position.distance_m(&at) <= radius)
            })
            .map(|c| c.id);
        let distance = self.distance_to_track_m(at);
        match existing {
            Some(id) => {
                let following = self.follow.as_ref().is_some_and(|f| f.candidate == id);
                if let Some(c) = self.candidates.get_mut(&id) {
                    c.position = at;
                    c.last_seen = c.last_seen.max(d.seen_at.min(now));
                    c.confidence = c.confidence.max(d.confidence);
                    c.distance_to_track_m = distance;
                    if !c.tracks.contains(&d.track_id) {
                        c.tracks.push(d.track_id);
                    }
                }
                if following {
                    self.move_follow_target(now, at, out);
                }
            }
            None => {
                let id = CandidateId(self.next_id);
                self.next_id += 1;
                let candidate = Candidate {
                    id,
                    flight: self.flight,
                    class: d.class,
                    confidence: d.confidence,
                    position: at,
                    first_seen: d.seen_at.min(now),
                    last_seen: d.seen_at.min(now),
                    distance_to_track_m: distance,
                    status: CandidateStatus::Proposed,
                    tracks: vec![d.track_id],
                };
                out.push(ScanOutput::Proposed(candidate.clone()));
                self.candidates.insert(id, candidate);
                self.forget_furthest();
            }
        }
    }

    /// Keeps at most `max_candidates`, dropping proposed ones furthest from
    /// the track (never a confirmed or followed one).
    fn forget_furthest(&mut self) {
        while self.candidates.len() > self.cfg.max_candidates.max(1) {
            let furthest = self
                .candidates
                .values()
                .filter(|c| {
                    matches!(
                        c.status,
                        CandidateStatus::Proposed | CandidateStatus::Rejected
                    )
                })
                .max_by(|a, b| a.distance_to_track_m.total_cmp(&b.distance_to_track_m))
                .map(|c| c.id);
            match furthest {
                Some(id) => {
                    self.candidates.remove(&id);
                }
                None => break,
            }
        }
    }

    fn target_location(&self, at: LatLon) -> Location {
        let alt = self.vehicle.map_or(0.0, |(_, alt)| alt);
        Location::new(at.lat_deg, at.lon_deg, alt, AltFrame::Relative)
    }

    fn on_decision(&mut self, now: MonoTime, decision: Decision, out: &mut Vec<ScanOutput>) {
        let refuse = |reason: String, out: &mut Vec<ScanOutput>| {
            out.push(ScanOutput::DecisionRefused { decision, reason });
        };
        let candidate_of = |id: CandidateId| self.candidates.get(&id).cloned();
        match decision {
            Decision::Confirm(id) => {
                let Some(c) = candidate_of(id) else {
                    return refuse(
                        format!("no candidate {}", candidate_id_text(self.flight, id)),
                        out,
                    );
                };
                if c.status == CandidateStatus::Rejected {
                    return refuse(
                        format!(
                            "candidate {} was rejected",
                            candidate_id_text(self.flight, id)
                        ),
                        out,
                    );
                }
                let target = self.target_location(c.position);
                if let Some(c) = self.candidates.get_mut(&id) {
                    c.status = CandidateStatus::Confirmed;
                    out.push(ScanOutput::Confirmed(c.clone()));
                }
                out.push(ScanOutput::Hint {
                    hint_id: id.0,
                    target,
                });
            }
            Decision::Reject(id) => match self.candidates.get_mut(&id) {
                Some(c) if c.status == CandidateStatus::Following => refuse(
                    format!(
                        "candidate {} is being followed; release it first",
                        candidate_id_text(self.flight, id)
                    ),
                    out,
                ),
                Some(c) => c.status = CandidateStatus::Rejected,
                None => refuse(
                    format!("no candidate {}", candidate_id_text(self.flight, id)),
                    out,
                ),
            },
            Decision::Follow(id) => {
                if self.state != Some(FlightState::FlyMission) {
                    let state = self.state.map_or("no state yet", FlightState::as_str);
                    return refuse(
                        format!("target-follow is only allowed in FLY_MISSION, not in {state}"),
                        out,
                    );
                }
                if self.follow.is_some() {
                    return refuse("already following a target; release it first".into(), out);
                }
                let Some(c) = candidate_of(id) else {
                    return refuse(
                        format!("no candidate {}", candidate_id_text(self.flight, id)),
                        out,
                    );
                };
                if now.saturating_since(c.last_seen) > self.cfg.lost_after {
                    return refuse(
                        format!(
                            "candidate {} has not been seen for over {:?}",
                            candidate_id_text(self.flight, id),
                            self.cfg.lost_after
                        ),
                        out,
                    );
                }
                if let Some(c) = self.candidates.get_mut(&id) {
                    c.status = CandidateStatus::Following;
                }
                self.follow = Some(FollowState {
                    candidate: id,
                    started: now,
                    last_target: None,
                });
                out.push(ScanOutput::Follow(TargetFollowEvent::Started));
                self.move_follow_target(now, c.position, out);
            }
            Decision::Release => {
                if self.follow.is_none() {
                    return refuse("not following any target".into(), out);
                }
                self.end_follow(TargetFollowEvent::Released, out);
            }
        }
    }

    fn move_follow_target(&mut self, now: MonoTime, at: LatLon, out: &mut Vec<ScanOutput>) {
        let target = self.target_location(at);
        let cfg = &self.cfg;
        let Some(follow) = self.follow.as_mut() else {
            return;
        };
        let due = follow.last_target.is_none_or(|(last, when)| {
            now.saturating_since(when) >= cfg.follow_update_interval
                && last.distance_m(&at) >= cfg.follow_update_min_m
        });
        if due {
            follow.last_target = Some((at, now));
            out.push(ScanOutput::FollowTarget(target));
        }
    }

    fn end_follow(&mut self, why: TargetFollowEvent, out: &mut Vec<ScanOutput>) {
        if let Some(f) = self.follow.take()
            && let Some(c) = self.candidates.get_mut(&f.candidate)
            && c.status == CandidateStatus::Following
        {
            c.status = CandidateStatus::Proposed;
        }
        out.push(ScanOutput::Follow(why));
    }

    fn on_state(&mut self, state: FlightState) {
        self.state = Some(state);
        // The executor ends a follow itself when it leaves FLY_MISSION (a
        // failsafe, the landing): just forget it here.
        if state != FlightState::FlyMission
            && let Some(f) = self.follow.take()
            && let Some(c) = self.candidates.get_mut(&f.candidate)
        {
            c.status = CandidateStatus::Proposed;
        }
    }

    fn check_follow(&mut self, now: MonoTime, out: &mut Vec<ScanOutput>) {
        let Some(f) = &self.follow else { return };
        let last_seen = self
            .candidates
            .get(&f.candidate)
            .map_or(f.started, |c| c.last_seen);
        if now.saturating_since(f.started) >= self.cfg.follow_timeout {
            self.end_follow(TargetFollowEvent::TimedOut, out);
        } else if now.saturating_since(last_seen) > self.cfg.lost_after {
            self.end_follow(TargetFollowEvent::Lost, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOME: LatLon = LatLon::new(-35.363261, 149.165230);

    fn at(north_m: f64, east_m: f64) -> LatLon {
        HOME.destination(0.0, north_m).destination(90.0, east_m)
    }

    fn detection(track_id: u64, p: LatLon, confidence: f64, ms: u64) -> ScanInput {
        ScanInput::Detection(Detection {
            track_id,
            class: "person".into(),
            confidence,
            position: DetectionPosition::At {
                lat_deg: p.lat_deg,
                lon_deg: p.lon_deg,
            },
            seen_at: MonoTime::from_ms(ms),
        })
    }

    fn flying() -> ScanController {
        let mut s = ScanController::new(ScanConfig::default());
        s.step(
            MonoTime::ZERO,
            ScanInput::Vehicle {
                position: HOME,
                alt_rel_m: 30.0,
            },
        );
        s.step(
            MonoTime::ZERO,
            ScanInput::FlightState(FlightState::FlyMission),
        );
        s
    }

    fn proposed(out: &[ScanOutput]) -> Vec<CandidateId> {
        out.iter()
            .filter_map(|o| match o {
                ScanOutput::Proposed(c) => Some(c.id),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn noise_and_known_objects_propose_nothing_and_one_target_is_proposed_once() {
        let mut s = flying();
        s.step(
            MonoTime::ZERO,
            ScanInput::KnownObjects(vec![KnownObject {
                id: "mapped".into(),
                class: "person".into(),
                position: at(100.0, 0.0),
            }]),
        );
        let t = MonoTime::from_ms(100);
        assert!(
            s.step(t, detection(1, at(50.0, 0.0), 0.2, 100)).is_empty(),
            "low confidence"
        );
        assert!(
            s.step(t, detection(2, at(103.0, 0.0), 0.9, 100)).is_empty(),
            "already mapped"
        );
        let out = s.step(t, detection(3, at(50.0, 0.0), 0.9, 100));
        assert_eq!(proposed(&out).len(), 1);
        // The same track again, and another track of the same class 4 m away: no new proposal.
        assert!(proposed(&s.step(t, detection(3, at(51.0, 0.0), 0.8, 200))).is_empty());
        assert!(proposed(&s.step(t, detection(9, at(54.0, 0.0), 0.8, 300))).is_empty());
        assert_eq!(s.ranked().len(), 1);
        assert_eq!(s.ranked()[0].tracks, vec![3, 9]);
    }

    #[test]
    fn candidates_rank_by_distance_to_the_flown_track() {
        let mut s = flying();
        for n in 1..=10 {
            s.step(
                MonoTime::from_ms(n * 1000),
                ScanInput::Vehicle {
                    position: at(n as f64 * 20.0, 0.0),
                    alt_rel_m: 30.0,
                },
            );
        }
        let t = MonoTime::from_secs(11);
        s.step(t, detection(1, at(100.0, 300.0), 0.9, 11_000));
        s.step(t, detection(2, at(60.0, 20.0), 0.9, 11_000));
        let ranked: Vec<u64> = s.ranked().iter().map(|c| c.tracks[0]).collect();
        assert_eq!(ranked, vec![2, 1]);
        assert!(s.ranked()[0].distance_to_track_m < 25.0);
    }

    #[test]
    fn a_bearing_and_range_is_taken_from_the_vehicle() {
        let mut s = flying();
        let out = s.step(
            MonoTime::from_ms(10),
            ScanInput::Detection(Detection {
                track_id: 4,
                class: "car".into(),
                confidence: 0.9,
                position: DetectionPosition::BearingRange {
                    bearing_deg: 90.0,
                    range_m: 200.0,
                },
                seen_at: MonoTime::from_ms(10),
            }),
        );
        let ScanOutput::Proposed(c) = &out[0] else {
            panic!("{out:?}")
        };
        assert!((c.position.distance_m(&at(0.0, 200.0))) < 1.0, "{c:?}");
    }

    #[test]
    fn confirm_hands_the_executor_a_middle_waypoint_and_records_the_target() {
        let mut s = flying();
        let out = s.step(MonoTime::from_ms(10), detection(1, at(50.0, 10.0), 0.9, 10));
        let id = proposed(&out)[0];
        let out = s.step(
            MonoTime::from_ms(20),
            ScanInput::Decision(Decision::Confirm(id)),
        );
        assert!(
            out.iter()
                .any(|o| matches!(o, ScanOutput::Confirmed(c) if c.id == id))
        );
        let hint = out.iter().find_map(|o| match o {
            ScanOutput::Hint { hint_id, target } => Some((*hint_id, *target)),
            _ => None,
        });
        let (hint_id, target) = hint.expect("a hint");
        assert_eq!(hint_id, id.0);
        assert!(target.lat_lon().distance_m(&at(50.0, 10.0)) < 0.1);
        assert_eq!((target.alt_m, target.frame), (30.0, AltFrame::Relative));
        let refused = s.step(
            MonoTime::from_ms(30),
            ScanInput::Decision(Decision::Confirm(CandidateId(99))),
        );
        assert!(matches!(
            refused.as_slice(),
            [ScanOutput::DecisionRefused { .. }]
        ));
    }

    #[test]
    fn follow_is_refused_outside_fly_mission() {
        let mut s = ScanController::new(ScanConfig::default());
        s.step(
            MonoTime::ZERO,
            ScanInput::Vehicle {
                position: HOME,
                alt_rel_m: 0.0,
            },
        );
        s.step(MonoTime::ZERO, ScanInput::FlightState(FlightState::BitOk));
        let id = proposed(&s.step(MonoTime::from_ms(10), detection(1, at(50.0, 0.0), 0.9, 10)))[0];
        let out = s.step(
            MonoTime::from_ms(20),
            ScanInput::Decision(Decision::Follow(id)),
        );
        assert!(
            matches!(out.as_slice(), [ScanOutput::DecisionRefused { reason, .. }] if reason.contains("FLY_MISSION")),
            "{out:?}"
        );
        assert_eq!(s.following(), None);
    }

    #[test]
    fn follow_moves_with_the_target_then_ends_on_release_loss_or_timeout() {
        let mut s = flying();
        let id = proposed(&s.step(MonoTime::from_ms(10), detection(1, at(50.0, 0.0), 0.9, 10)))[0];
        let out = s.step(
            MonoTime::from_ms(20),
            ScanInput::Decision(Decision::Follow(id)),
        );
        assert_eq!(out[0], ScanOutput::Follow(TargetFollowEvent::Started));
        assert!(matches!(out[1], ScanOutput::FollowTarget(_)));
        // Too soon and too small a move: no new target; later and further: one.
        assert!(
            s.step(
                MonoTime::from_ms(500),
                detection(1, at(51.0, 0.0), 0.9, 500)
            )
            .is_empty()
        );
        let out = s.step(
            MonoTime::from_ms(1_500),
            detection(1, at(60.0, 0.0), 0.9, 1_500),
        );
        assert!(
            matches!(out.as_slice(), [ScanOutput::FollowTarget(l)] if l.lat_lon().distance_m(&at(60.0, 0.0)) < 0.1)
        );
        // Lost: no sighting for lost_after.
        let out = s.step(MonoTime::from_ms(11_600), ScanInput::Tick);
        assert_eq!(out, vec![ScanOutput::Follow(TargetFollowEvent::Lost)]);
        assert_eq!(s.following(), None);

        // Released by the operator.
        let out = s.step(
            MonoTime::from_ms(12_000),
            detection(1, at(60.0, 0.0), 0.9, 12_000),
        );
        assert!(out.is_empty());
        s.step(
            MonoTime::from_ms(12_100),
            ScanInput::Decision(Decision::Follow(id)),
        );
        let out = s.step(
            MonoTime::from_ms(12_200),
            ScanInput::Decision(Decision::Release),
        );
        assert_eq!(out, vec![ScanOutput::Follow(TargetFollowEvent::Released)]);

        // Timed out while still in sight.
        s.step(
            MonoTime::from_ms(13_000),
            ScanInput::Decision(Decision::Follow(id)),
        );
        let mut ended = Vec::new();
        for n in 1..=125 {
            let t = 13_000 + n * 1_000;
            ended.extend(s.step(MonoTime::from_ms(t), detection(1, at(60.0, 0.0), 0.9, t)));
        }
        assert!(
            ended.contains(&ScanOutput::Follow(TargetFollowEvent::TimedOut)),
            "{ended:?}"
        );
    }

    #[test]
    fn leaving_fly_mission_forgets_the_follow() {
        let mut s = flying();
        let id = proposed(&s.step(MonoTime::from_ms(10), detection(1, at(50.0, 0.0), 0.9, 10)))[0];
        s.step(
            MonoTime::from_ms(20),
            ScanInput::Decision(Decision::Follow(id)),
        );
        s.step(
            MonoTime::from_ms(30),
            ScanInput::FlightState(FlightState::Land),
        );
        assert_eq!(s.following(), None);
        assert_eq!(
            s.candidate(id).map(|c| c.status),
            Some(CandidateStatus::Proposed)
        );
    }

    /// A confirm for candidate 1 of an earlier flight does not confirm
    /// this flight's candidate 1.
    #[test]
    fn a_decision_about_another_flights_candidate_is_refused() {
        let mut s = ScanController::for_flight(ScanConfig::default(), 7);
        s.step(
            MonoTime::from_ms(0),
            ScanInput::Vehicle {
                position: LatLon::new(-35.36, 149.16),
                alt_rel_m: 30.0,
            },
        );
        let out = s.step(
            MonoTime::from_ms(10),
            ScanInput::Detection(Detection {
                track_id: 1,
                class: "vehicle".into(),
                confidence: 0.9,
                position: DetectionPosition::At {
                    lat_deg: -35.3601,
                    lon_deg: 149.1601,
                },
                seen_at: MonoTime::from_ms(10),
            }),
        );
        let [ScanOutput::Proposed(c)] = out.as_slice() else {
            panic!("{out:?}")
        };
        assert_eq!(candidate_id_text(c.flight, c.id), "7-1");
        let (flight, id) = parse_candidate_id("6-1").unwrap();
        let out = s.decide(MonoTime::from_ms(20), Some(flight), Decision::Confirm(id));
        assert!(
            matches!(&out[..], [ScanOutput::DecisionRefused { reason, .. }] if reason.contains("flight 6")),
            "{out:?}"
        );
        assert_eq!(s.candidate(id).unwrap().status, CandidateStatus::Proposed);
        let (flight, id) = parse_candidate_id("7-1").unwrap();
        let out = s.decide(MonoTime::from_ms(20), Some(flight), Decision::Confirm(id));
        assert!(
            matches!(
                &out[..],
                [ScanOutput::Confirmed(_), ScanOutput::Hint { .. }]
            ),
            "{out:?}"
        );
        assert!(parse_candidate_id("1").is_err());
    }
}
