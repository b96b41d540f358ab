//! Plays a target scenario (`crate::sitl_scenario`) against the running
//! daemon and judges what happened.
//!
//! The detector reads the simulated vehicle's own position and clock (its
//! state watch), so targets come into range where the vehicle really flies
//! and move in sim time; each sighting goes to the daemon's detection feed
//! as a real UDP datagram stamped with the wall clock the daemon checks
//! freshness against. The operator answers each candidate as the scenario
//! says, through the signed operator link. The judgement uses only what an
//! observer outside the daemon can see: the vehicle's track and mode, the
//! events and command results the ground station got, and what the ground
//! server stored after the flight.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mxd_core::mission::Mission;
use mxd_ground::GroundHandle;
use mxd_ground::model::{ObjectStatus, ObjectsInArea};
use mxd_operator::events::TargetCandidate;
use mxd_operator::{Action, OutboundEvent};
use mxd_sitl::detector::Detector;
use mxd_sitl::geo::to_local_m;
use mxd_sitl::{FlightMode, GeoPoint, Snapshot};
use tokio::net::UdpSocket;
use tokio::sync::watch;

use crate::sitl_scenario::{DecisionAction, DecisionScript, TargetScenario};
use crate::station::{Station, accepted};

/// How close (horizontally) the vehicle must come to count as over a point.
pub const REACH_M: f64 = 10.0;
/// How close it must get to a followed target.
pub const FOLLOW_NEAR_M: f64 = 15.0;
/// Sightings kept for matching candidates to tracks and for the judgement.
const SENT_MAX: usize = 100_000;

/// What a run needs from its surroundings.
#[derive(Debug)]
pub struct Play<'a> {
    pub scenario: &'a TargetScenario,
    pub mission: &'a Mission,
    pub home: GeoPoint,
    pub vehicle: watch::Receiver<Snapshot>,
    pub feed: SocketAddr,
    pub station: &'a Station,
    pub ground: &'a GroundHandle,
    pub speedup: f64,
    pub deadline: Instant,
    /// Whether the scripted operator sends the scenario's decisions; when
    /// not (the browser console's run) someone else decides and nothing is
    /// judged but what was shown.
    pub decide: bool,
}

/// What the run saw, and what it found wrong.
#[derive(Debug, Default)]
pub struct Verdict {
    pub lines: Vec<String>,
    pub failures: Vec<String>,
}

impl Verdict {
    fn say(&mut self, line: String) {
        self.lines.push(line);
    }
    fn fail(&mut self, line: String) {
        self.failures.push(line);
    }
}

#[derive(Clone, Copy, Debug)]
struct Sample {
    t_s: f64,
    north_m: f64,
    east_m: f64,
    mode: FlightMode,
}

#[derive(Clone, Copy, Debug)]
struct Sent {
    track_id: u64,
    lat_deg: f64,
    lon_deg: f64,
}

#[derive(Debug, Default)]
struct Observed {
    samples: Vec<Sample>,
    sent: Vec<Sent>,
    datagrams: u64,
}

#[derive(Clone, Debug)]
struct Shown {
    candidate: TargetCandidate,
    track_id: Option<u64>,
    t_s: f64,
}

#[derive(Clone, Debug)]
struct Decided {
    track_id: u64,
    action: &'static str,
    t_s: f64,
    accepted: bool,
    reason: String,
    /// Where the daemon last had the target when the decision was sent.
    at: Option<(f64, f64)>,
}

/// Plays the scenario from FLY_MISSION to DONE; returns the verdict.
pub async fn play(p: Play<'_>) -> Result<Verdict> {
    let t0 = p.vehicle.borrow().time_s;
    let detector = Detector::new(p.home, p.scenario.detector, p.scenario.targets.clone());
    let observed = Arc::new(Mutex::new(Observed::default()));
    let (stop_tx, stop_rx) = watch::channel(false);
    let task = tokio::spawn(detect(
        detector.clone(),
        p.vehicle.clone(),
        t0,
        p.feed,
        p.speedup,
        Arc::clone(&observed),
        stop_rx,
    ));
    let played = operate(&p, t0, &observed).await;
    let _ = stop_tx.send(true);
    let _ = task.await;
    let (shown, decided) = played?;
    if !p.decide {
        return Ok(Verdict {
            lines: shown
                .iter()
                .map(|s| {
                    format!(
                        "candidate {} ({}) shown at t+{:.1} s; decided at the console",
                        s.candidate.candidate_id, s.candidate.class, s.t_s
                    )
                })
                .collect(),
            failures: Vec::new(),
        });
    }
    let objects = ground_objects(&p).await?;
    let observed = observed.lock().map_err(|_| anyhow::anyhow!("observer"))?;
    Ok(judge(&p, &detector, &observed, &shown, &decided, objects))
}

/// The detector: every tick, the vehicle's position and sim time, the
/// sightings there, one datagram to the feed.
async fn detect(
    detector: Detector,
    vehicle: watch::Receiver<Snapshot>,
    t0: f64,
    feed: SocketAddr,
    speedup: f64,
    observed: Arc<Mutex<Observed>>,
    mut stop: watch::Receiver<bool>,
) -> Result<()> {
    let socket = UdpSocket::bind("127.0.0.1:0").await?;
    let period = Duration::from_secs_f64(
        (1.0 / detector.spec().rate_hz / speedup.max(0.01)).clamp(0.02, 2.0),
    );
    let mut tick = tokio::time::interval(period);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.changed() => return Ok(()),
        }
        let snap = vehicle.borrow().clone();
        let t_s = snap.time_s - t0;
        let t = Duration::from_secs_f64(t_s.max(0.0));
        let seen = detector.sightings(t, (snap.lat_deg, snap.lon_deg));
        let now_ms = mxd_actors::clock::unix_now_ms();
        let lines: Vec<String> = seen.iter().map(|s| s.feed_line(now_ms)).collect();
        if !lines.is_empty() {
            socket.send_to(lines.join("\n").as_bytes(), feed).await?;
        }
        let (north_m, east_m) = to_local_m(&snap.home, snap.lat_deg, snap.lon_deg);
        let mut o = observed.lock().map_err(|_| anyhow::anyhow!("observer"))?;
        o.samples.push(Sample {
            t_s,
            north_m,
            east_m,
            mode: snap.mode,
        });
        if !lines.is_empty() {
            o.datagrams += 1;
        }
        for s in seen {
            if o.sent.len() < SENT_MAX {
                o.sent.push(Sent {
                    track_id: s.track_id,
                    lat_deg: s.lat_deg,
                    lon_deg: s.lon_deg,
                });
            }
        }
    }
}

/// The operator: answers each new candidate as the scenario says, releases
/// a follow when it is due, and returns at DONE.
async fn operate(
    p: &Play<'_>,
    t0: f64,
    observed: &Mutex<Observed>,
) -> Result<(Vec<Shown>, Vec<Decided>)> {
    let mut shown: Vec<Shown> = Vec::new();
    let mut decided: Vec<Decided> = Vec::new();
    let mut read = 0;
    let mut release_due: Option<(u64, f64)> = None;
    let now_s = || p.vehicle.borrow().time_s - t0;
    loop {
        let (fresh, done) = {
            let log = p
                .station
                .log
                .lock()
                .map_err(|_| anyhow::anyhow!("station log"))?;
            let fresh: Vec<TargetCandidate> = log.events[read..]
                .iter()
                .filter_map(|r| match &r.event {
                    OutboundEvent::TargetCandidate(c) => Some(c.clone()),
                    _ => None,
                })
                .collect();
            read = log.events.len();
            let done = log.states().iter().any(|s| s == "DONE");
            (fresh, done)
        };
        for c in fresh {
            if c.status != "candidate"
                || shown
                    .iter()
                    .any(|s| s.candidate.candidate_id == c.candidate_id)
            {
                continue;
            }
            let track_id = track_of(&p.home, observed, c.lat_deg, c.lon_deg)?;
            let t_s = now_s();
            println!(
                "mxd sitl: t+{t_s:.1} s candidate {} shown: {} at {:.6}, {:.6} (track {})",
                c.candidate_id,
                c.class,
                c.lat_deg,
                c.lon_deg,
                track_id.map_or("unknown".to_string(), |t| t.to_string())
            );
            shown.push(Shown {
                candidate: c.clone(),
                track_id,
                t_s,
            });
            let Some(decision) = track_id
                .filter(|_| p.decide)
                .and_then(|t| p.scenario.decisions.iter().find(|d| d.track_id == t))
            else {
                continue;
            };
            if decided.iter().any(|d| d.track_id == decision.track_id) {
                continue;
            }
            let id = c.candidate_id.clone();
            let action = match decision.action {
                DecisionAction::Confirm => Action::ConfirmTarget { candidate_id: id },
                DecisionAction::Follow => Action::Follow { candidate_id: id },
                DecisionAction::Reject => Action::RejectTarget { candidate_id: id },
            };
            let at = last_sighting(observed, decision.track_id)?;
            let t_s = now_s();
            let r = p
                .station
                .command(action, "sitl scenario")
                .await
                .with_context(|| {
                    format!(
                        "sending {} for track {}",
                        decision.action.as_str(),
                        decision.track_id
                    )
                })?;
            let ok = accepted(&r);
            println!(
                "mxd sitl: t+{t_s:.1} s {} candidate {} (track {}): {}{}",
                decision.action.as_str(),
                c.candidate_id,
                decision.track_id,
                if ok { "accepted" } else { "refused" },
                if r.reason.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", r.reason)
                }
            );
            if ok
                && decision.action == DecisionAction::Follow
                && let Some(after) = decision.release_after
            {
                release_due = Some((decision.track_id, t_s + after.as_secs_f64()));
            }
            decided.push(Decided {
                track_id: decision.track_id,
                action: decision.action.as_str(),
                t_s,
                accepted: ok,
                reason: r.reason.clone(),
                at,
            });
        }
        if let Some((track_id, due)) = release_due
            && now_s() >= due
        {
            release_due = None;
            let t_s = now_s();
            let r = p.station.command(Action::Release, "sitl scenario").await?;
            let ok = accepted(&r);
            println!(
                "mxd sitl: t+{t_s:.1} s release: {}{}",
                if ok { "accepted" } else { "refused" },
                if r.reason.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", r.reason)
                }
            );
            decided.push(Decided {
                track_id,
                action: "release",
                t_s,
                accepted: ok,
                reason: r.reason,
                at: None,
            });
        }
        if done {
            return Ok((shown, decided));
        }
        if Instant::now() >= p.deadline {
            let states = p
                .station
                .log
                .lock()
                .map(|l| l.states().join(" → "))
                .unwrap_or_default();
            bail!("no DONE before the time-out; states {states}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The track whose sighting put a candidate where it is (the candidate's
/// position is one of the positions the detector sent).
fn track_of(
    home: &GeoPoint,
    observed: &Mutex<Observed>,
    lat_deg: f64,
    lon_deg: f64,
) -> Result<Option<u64>> {
    let o = observed.lock().map_err(|_| anyhow::anyhow!("observer"))?;
    let c = to_local_m(home, lat_deg, lon_deg);
    Ok(o.sent
        .iter()
        .map(|s| (s.track_id, dist(c, to_local_m(home, s.lat_deg, s.lon_deg))))
        .filter(|(_, d)| *d < 1.0)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(t, _)| t))
}

fn last_sighting(observed: &Mutex<Observed>, track_id: u64) -> Result<Option<(f64, f64)>> {
    let o = observed.lock().map_err(|_| anyhow::anyhow!("observer"))?;
    Ok(o.sent
        .iter()
        .rev()
        .find(|s| s.track_id == track_id)
        .map(|s| (s.lat_deg, s.lon_deg)))
}

/// What the ground server holds for the mission's area once its diff has
/// arrived (waiting a little for the push after DONE).
async fn ground_objects(p: &Play<'_>) -> Result<ObjectsInArea> {
    let waited = Instant::now();
    while waited.elapsed() < Duration::from_secs(10) {
        if p.ground.key_records()?.iter().any(|r| r.applications > 0) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let (lat, lon) = (p.home.lat_deg, p.home.lon_deg);
    let url = format!(
        "{}/map-objects?bbox={},{},{},{}",
        p.ground.base_url(),
        lat - 0.05,
        lon - 0.05,
        lat + 0.05,
        lon + 0.05
    );
    let text = reqwest::get(&url)
        .await
        .with_context(|| format!("GET {url}"))?
        .error_for_status()
        .with_context(|| format!("GET {url}"))?
        .text()
        .await?;
    serde_json::from_str(&text).with_context(|| format!("GET {url}: {text}"))
}

fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

/// The horizontal distance from `p` to the leg the vehicle flew between two
/// samples.
fn dist_to_leg(p: (f64, f64), a: &Sample, b: &Sample) -> f64 {
    let (ax, ay, bx, by) = (a.north_m, a.east_m, b.north_m, b.east_m);
    let (dx, dy) = (bx - ax, by - ay);
    let len2 = dx * dx + dy * dy;
    let k = if len2 > 0.0 {
        (((p.0 - ax) * dx + (p.1 - ay) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist(p, (ax + k * dx, ay + k * dy))
}

/// When, after `from_s`, the vehicle first came within `radius` of `p`,
/// or how close it came at best.
fn reached(samples: &[Sample], from_s: f64, p: (f64, f64), radius: f64) -> Result<f64, f64> {
    let mut best = f64::INFINITY;
    for w in samples.windows(2) {
        if w[1].t_s < from_s {
            continue;
        }
        let d = dist_to_leg(p, &w[0], &w[1]);
        if d <= radius {
            return Ok(w[1].t_s);
        }
        best = best.min(d);
    }
    Err(best)
}

fn judge(
    p: &Play<'_>,
    detector: &Detector,
    o: &Observed,
    shown: &[Shown],
    decided: &[Decided],
    ground: ObjectsInArea,
) -> Verdict {
    let mut v = Verdict::default();
    let j = Judge {
        p,
        detector,
        o,
        shown,
        decided,
        last_wp: p
            .mission
            .waypoints
            .last()
            .map(|w| to_local_m(&p.home, w.location.lat_deg, w.location.lon_deg)),
    };
    v.say(format!(
        "detector: {} sightings in {} datagrams to {}, {} candidates shown",
        o.sent.len(),
        o.datagrams,
        p.feed,
        shown.len()
    ));
    let mut targets = Decisions::default();
    for d in &p.scenario.decisions {
        j.decision(&mut v, d, &mut targets);
    }
    for s in shown.iter().filter(|s| {
        s.track_id
            .is_none_or(|t| !p.scenario.decisions.iter().any(|d| d.track_id == t))
    }) {
        v.say(format!(
            "candidate {} ({}) shown, no decision scripted",
            s.candidate.candidate_id, s.candidate.class
        ));
    }
    j.diff(&mut v, &targets);
    j.ground_holds(&mut v, &ground, &targets);
    v
}

/// Where the operator's accepted decisions put targets, in metres from home.
#[derive(Default)]
struct Decisions {
    confirmed: Vec<(u64, (f64, f64))>,
    rejected: Vec<(u64, (f64, f64))>,
}

/// What the judgement reads.
struct Judge<'a> {
    p: &'a Play<'a>,
    detector: &'a Detector,
    o: &'a Observed,
    shown: &'a [Shown],
    decided: &'a [Decided],
    /// The route's last waypoint, in metres from home.
    last_wp: Option<(f64, f64)>,
}

impl Judge<'_> {
    fn local(&self, lat: f64, lon: f64) -> (f64, f64) {
        to_local_m(&self.p.home, lat, lon)
    }

    /// After a detour (`what`, ended at `from_s`) the vehicle must fly the
    /// rest of the route to its last waypoint.
    fn route_after(&self, v: &mut Verdict, from_s: f64, what: &str) {
        let Some(wp) = self.last_wp else { return };
        match reached(&self.o.samples, from_s, wp, REACH_M) {
            Ok(t) => v.say(format!(
                "after {what} the vehicle flew the rest of the route: last waypoint reached at t+{t:.1} s"
            )),
            Err(best) => v.fail(format!(
                "after {what} the vehicle never reached the route's last waypoint (closest {best:.0} m)"
            )),
        }
    }

    /// One scripted decision: its target shown once, the decision sent and
    /// accepted, and the vehicle doing what it asks.
    fn decision(&self, v: &mut Verdict, d: &DecisionScript, targets: &mut Decisions) {
        let (p, o) = (self.p, self.o);
        let class = p
            .scenario
            .targets
            .iter()
            .find(|t| t.track_id == d.track_id)
            .map_or("?", |t| t.class.as_str());
        let shows: Vec<&Shown> = self
            .shown
            .iter()
            .filter(|s| s.track_id == Some(d.track_id))
            .collect();
        let Some(show) = shows.first() else {
            let sent = o.sent.iter().filter(|s| s.track_id == d.track_id).count();
            v.fail(format!(
                "target {} ({class}) was never shown as a candidate ({sent} sightings sent)",
                d.track_id
            ));
            return;
        };
        if shows.len() > 1 {
            v.fail(format!(
                "target {} was proposed {} times, not once",
                d.track_id,
                shows.len()
            ));
        }
        v.say(format!(
            "target {} ({class}) shown as candidate {} at t+{:.1} s",
            d.track_id, show.candidate.candidate_id, show.t_s
        ));
        let Some(dec) = self
            .decided
            .iter()
            .find(|x| x.track_id == d.track_id && x.action == d.action.as_str())
        else {
            v.fail(format!(
                "no {} was sent for target {}",
                d.action.as_str(),
                d.track_id
            ));
            return;
        };
        if !dec.accepted {
            v.fail(format!(
                "{} of target {} refused: {}",
                dec.action, d.track_id, dec.reason
            ));
            return;
        }
        v.say(format!(
            "{} of target {} accepted at t+{:.1} s",
            dec.action, d.track_id, dec.t_s
        ));
        let at = dec.at.map(|(lat, lon)| self.local(lat, lon));
        match d.action {
            DecisionAction::Reject => {
                if let Some(at) = at {
                    targets.rejected.push((d.track_id, at));
                }
            }
            DecisionAction::Confirm => {
                let Some(at) = at else { return };
                targets.confirmed.push((d.track_id, at));
                match reached(&o.samples, dec.t_s, at, REACH_M) {
                    Ok(t) => {
                        v.say(format!(
                            "middle waypoint over target {} reached at t+{t:.1} s",
                            d.track_id
                        ));
                        self.route_after(v, t, "the middle waypoint");
                    }
                    Err(best) => v.fail(format!(
                        "the vehicle never came within {REACH_M} m of the middle waypoint over target {} (closest {best:.0} m)",
                        d.track_id
                    )),
                }
            }
            DecisionAction::Follow => {
                judge_follow(
                    v,
                    p,
                    self.detector,
                    o,
                    d.track_id,
                    dec,
                    self.decided,
                    &|v, from_s, what| self.route_after(v, from_s, what),
                );
            }
        }
    }

    /// The post-flight diff: delivered once, holding exactly the confirmed
    /// targets.
    fn diff(&self, v: &mut Verdict, targets: &Decisions) {
        match self.p.ground.key_records() {
            Err(e) => v.fail(format!("reading the ground server's records: {e}")),
            Ok(records) => match records.as_slice() {
                [r] if r.applications == 1 => {
                    let created = r.receipt.as_ref().map_or(0, |x| x.created);
                    v.say(format!(
                        "post-flight diff {} received by the ground server: applied once ({} request(s)), {created} object(s) created",
                        r.idempotency_key, r.requests
                    ));
                    if created as usize != targets.confirmed.len() {
                        v.fail(format!(
                            "the diff created {created} object(s), but {} target(s) were confirmed",
                            targets.confirmed.len()
                        ));
                    }
                }
                [] => v.fail("the ground server never received the post-flight diff".into()),
                many => v.fail(format!(
                    "the ground server has {} diffs for one flight: {many:?}",
                    many.len()
                )),
            },
        }
    }

    /// The ground server holds every confirmed target as a confirmed map
    /// object, and no rejected one.
    fn ground_holds(&self, v: &mut Verdict, ground: &ObjectsInArea, targets: &Decisions) {
        let near = |at: (f64, f64)| {
            ground.objects.iter().find(|m| {
                dist(self.local(m.position.lat, m.position.lon), at)
                    <= self.p.scenario.scan.dedup_radius_m
            })
        };
        for (track, at) in &targets.confirmed {
            match near(*at) {
                Some(m) if m.status == ObjectStatus::Confirmed => v.say(format!(
                    "ground server holds target {track} as map object {} ({}, confirmed)",
                    m.id, m.class
                )),
                Some(m) => v.fail(format!(
                    "ground server holds target {track} as {:?}, not confirmed",
                    m.status
                )),
                None => v.fail(format!(
                    "the ground server has no map object at confirmed target {track}"
                )),
            }
        }
        for (track, at) in &targets.rejected {
            if let Some(m) = near(*at) {
                v.fail(format!(
                    "rejected target {track} reached the ground server as {}",
                    m.id
                ));
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn judge_follow(
    v: &mut Verdict,
    p: &Play<'_>,
    detector: &Detector,
    o: &Observed,
    track_id: u64,
    accepted_follow: &Decided,
    decided: &[Decided],
    route_after: &dyn Fn(&mut Verdict, f64, &str),
) {
    let samples = &o.samples;
    let from = accepted_follow.t_s;
    let Some(start) = samples
        .iter()
        .find(|s| s.t_s >= from && s.mode == FlightMode::Guided)
    else {
        v.fail(format!(
            "the follow of target {track_id} was accepted but the vehicle never left AUTO for GUIDED"
        ));
        return;
    };
    v.say(format!(
        "follow started at t+{:.1} s: the vehicle flies toward target {track_id} (GUIDED)",
        start.t_s
    ));
    let release = decided
        .iter()
        .find(|d| d.track_id == track_id && d.action == "release");
    let gone = p
        .scenario
        .targets
        .iter()
        .find(|t| t.track_id == track_id)
        .and_then(|t| t.gone_after)
        .map(|g| g.as_secs_f64());
    let (ended_s, why) = match (release, gone) {
        (Some(r), _) if r.accepted => (r.t_s, "released by the operator".to_string()),
        (Some(r), _) => {
            v.fail(format!("release refused: {}", r.reason));
            return;
        }
        (None, Some(g)) => (g, format!("target lost: gone at t+{g:.1} s")),
        (None, None) => {
            v.fail("the follow had no end scripted".into());
            return;
        }
    };
    let closest = samples
        .iter()
        .filter(|s| s.t_s >= start.t_s && s.t_s <= ended_s)
        .filter_map(|s| {
            let at = detector.position(track_id, Duration::from_secs_f64(s.t_s.max(0.0)))?;
            Some(dist(at, (s.north_m, s.east_m)))
        })
        .fold(f64::INFINITY, f64::min);
    if closest <= FOLLOW_NEAR_M {
        v.say(format!(
            "during the follow the vehicle came within {closest:.1} m of the moving target"
        ));
    } else {
        v.fail(format!(
            "during the follow the vehicle came no closer than {closest:.0} m to the target (wanted {FOLLOW_NEAR_M} m)"
        ));
    }
    let resumed = samples
        .iter()
        .find(|s| s.t_s >= ended_s && s.mode != FlightMode::Guided);
    match resumed {
        Some(s) if s.mode == FlightMode::Auto => {
            v.say(format!(
                "follow ended at t+{ended_s:.1} s ({why}); the route resumed in AUTO at t+{:.1} s",
                s.t_s
            ));
            route_after(v, s.t_s, "the follow");
        }
        Some(s) => v.fail(format!(
            "after the follow ended ({why}) the vehicle went to {:?}, not back to AUTO",
            s.mode
        )),
        None => v.fail(format!(
            "after the follow ended ({why}) the vehicle stayed in GUIDED"
        )),
    }
}
