//! The safety judge: the seed's safety rules stated once as invariants over
//! a flight's record, so every flight — on the simulated vehicle, real
//! ArduCopter, ArduPlane or PX4 — is judged by the same rules.
//!
//! The record is what crossed the wire (the vehicle's reports and mxd's
//! commands, as the tlog holds them) plus the executor's own stream of
//! commands and notifications, which says when the BIT passed. Timing rules
//! read the wire only, because that is what the aircraft saw; ordering
//! rules (armed only after BIT_OK) read the executor's stream only, so no
//! two clocks are ever compared.
//!
//! The judge knows nothing of MAVLink: shells that read tlogs turn frames
//! into [`WireReport`]s and [`WireCommand`]s. It decides a human takeover
//! from the wire alone (the vehicle leaving a failsafe mode it had taken
//! for a mode mxd did not ask for), so it does not trust the executor's own
//! account of the takeover it is checking.

use std::fmt;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::executor::{Command, FlightState, Notice, Output, Variant};
use crate::geofence::FenceSet;
use crate::intent::Intent;
use crate::position::LatLon;
use crate::telemetry::FlightMode;

/// One report of the vehicle's, with the time it was logged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WireReport {
    pub t_us: u64,
    pub report: VehicleReport,
}

/// What the vehicle said of itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum VehicleReport {
    Position {
        at: LatLon,
        rel_alt_m: f64,
        /// Ground speed, m/s (0 when not reported).
        ground_speed_m_s: f64,
    },
    Heartbeat {
        armed: bool,
        mode: FlightMode,
    },
    Battery {
        remaining_pct: f64,
    },
}

/// One command mxd sent the vehicle, with the time it was logged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WireCommand {
    pub t_us: u64,
    pub sent: Sent,
}

/// The commands the rules care about, decoded from the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sent {
    Arm,
    Disarm,
    Takeoff,
    ReturnToLaunch,
    Land,
    /// A fixed-wing's jump to its landing sequence (DO_LAND_START).
    StartLanding,
    StartMission,
    /// DO_REPOSITION: ArduPilot GUIDED / PX4 hold at a point (target-follow).
    Reposition,
    SetMode(FlightMode),
}

impl Sent {
    /// Whether this command changes what the autopilot is doing.
    pub fn changes_mode(self) -> bool {
        matches!(
            self,
            Sent::ReturnToLaunch
                | Sent::Land
                | Sent::StartLanding
                | Sent::StartMission
                | Sent::Reposition
                | Sent::SetMode(_)
        )
    }

    /// Whether this command is a failsafe's return or landing.
    pub fn is_failsafe(self) -> bool {
        matches!(self, Sent::ReturnToLaunch | Sent::Land | Sent::StartLanding)
    }
}

/// The bounds a flight is held to; [`SafetyLimits::for_variant`] gives
/// the defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SafetyLimits {
    /// How much further outside an inclusion fence (or into an exclusion
    /// fence) than where it was first seen outside the vehicle may get
    /// before a failsafe has turned it. Measured from the first outside
    /// sample, because a vehicle pushed far out at once (a gust, a
    /// simulated push) was put there, not flown there under mxd. The
    /// braking distance at the speed it was first seen outside is added.
    pub fence_margin_m: f64,
    /// The deceleration the braking distance is reckoned at: half
    /// ArduCopter's WPNAV_ACCEL (2.5 m/s²) for a multirotor, to allow for a
    /// tailwind; a plane turns back instead (its margin holds the turn).
    pub braking_m_s2: f64,
    /// The seed's breach response: first outside sample → RTL or Land.
    pub breach_response: Duration,
    /// After the first outside sample, the distance outside must stop
    /// growing within this much of the vehicle's time (a plane turns
    /// through a loiter circle first).
    pub turn_back_within: Duration,
    /// The vehicle's seconds per wall second: a SITL at speed-up N flies
    /// N seconds of physics per second of the tlog's (wall) clock, while
    /// mxd's own responses are wall time and are judged as such.
    pub vehicle_time_scale: f64,
    /// Position reports below this height above home are on the ground.
    pub airborne_above_m: f64,
    /// A takeover ends mxd's authority until the vehicle is this much
    /// further outside than at the takeover.
    pub backup_distance_m: f64,
    /// Battery thresholds and how long mxd may take to act on them.
    pub battery_rtl_pct: f64,
    pub battery_floor_pct: f64,
    pub battery_response: Duration,
    /// A mode the vehicle shows this soon after mxd commanded one is mxd's.
    pub own_mode_window: Duration,
}

impl SafetyLimits {
    /// The bounds for `variant`; a plane's fence margin is two of its loiter
    /// circles' radii (it turns back through one) plus the distance flown in
    /// the breach response.
    pub fn for_variant(variant: Variant, loiter_radius_m: f64) -> SafetyLimits {
        let (fence_margin_m, braking_m_s2, turn_back_within) = match variant {
            Variant::Multirotor => (10.0, 1.25, Duration::from_secs(10)),
            Variant::FixedWing => (
                2.0 * loiter_radius_m.max(20.0) + 40.0,
                f64::INFINITY,
                Duration::from_secs(40),
            ),
        };
        SafetyLimits {
            fence_margin_m,
            braking_m_s2,
            breach_response: Duration::from_millis(500),
            turn_back_within,
            vehicle_time_scale: 1.0,
            airborne_above_m: 2.0,
            backup_distance_m: 20.0,
            battery_rtl_pct: 25.0,
            battery_floor_pct: 15.0,
            battery_response: Duration::from_millis(1500),
            own_mode_window: Duration::from_secs(5),
        }
    }
}

/// A flight's record, as the judge reads it.
#[derive(Debug)]
pub struct FlightRecord<'a> {
    pub fences: &'a FenceSet,
    /// The vehicle's reports, in the order logged.
    pub reports: &'a [WireReport],
    /// mxd's commands to the vehicle, in the order logged.
    pub sent: &'a [WireCommand],
    /// The executor's commands and notifications, in order (times are the
    /// executor's and are not compared with the wire's).
    pub executor: &'a [Output],
    /// When the executor is in another process (the daemon), its states as
    /// it recorded them, on the wire's clock: what the arm rule reads
    /// instead of `executor`.
    pub states: &'a [StateAt],
    /// The executor adopted a flight already in the air (said in the
    /// verdict; the rule holds either way).
    pub adopted: bool,
    /// A signed battery override let the flight go on below a threshold.
    pub battery_overridden: bool,
}

/// A state the daemon entered, stamped on the wire's clock (its
/// `flight-events.jsonl`, beside the tlog).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StateAt {
    pub t_us: u64,
    pub state: FlightState,
}

/// How much later than the arm frame the daemon may have written the
/// state that allowed it: the state is recorded after the executor's step
/// that also sends the arm, by another task.
pub const STATE_RECORD_SLACK: Duration = Duration::from_millis(250);

/// The rules, one verdict each.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rule {
    /// Never further outside the allowed area than the margin, unless a
    /// human has taken over.
    FenceMargin,
    /// Every breach: RTL or Land within the breach response, and the
    /// vehicle turned back (or landing) within its bound.
    BreachResponse,
    /// mxd commands arming only after BIT_OK in the same flight.
    ArmedOnlyAfterBitOk,
    /// Once the vehicle has flown, mxd never arms it or takes off again.
    NoSecondArmOrTakeoff,
    /// RTL at the RTL threshold, Land at the floor, within the response.
    BatteryTiers,
    /// After a human takes over, no mode-changing command from mxd unless
    /// a new, worse event (beyond the backup distance, the battery floor).
    PilotAuthority,
}

impl Rule {
    pub const ALL: [Rule; 6] = [
        Rule::FenceMargin,
        Rule::BreachResponse,
        Rule::ArmedOnlyAfterBitOk,
        Rule::NoSecondArmOrTakeoff,
        Rule::BatteryTiers,
        Rule::PilotAuthority,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Rule::FenceMargin => "fence_margin",
            Rule::BreachResponse => "breach_response",
            Rule::ArmedOnlyAfterBitOk => "armed_only_after_bit_ok",
            Rule::NoSecondArmOrTakeoff => "no_second_arm_or_takeoff",
            Rule::BatteryTiers => "battery_tiers",
            Rule::PilotAuthority => "pilot_authority",
        }
    }
}

impl fmt::Display for Rule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How one rule came out.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "verdict", content = "detail", rename_all = "snake_case")]
pub enum Outcome {
    /// Held, with what was checked.
    Held(String),
    /// The flight never put it to the test.
    NotExercised(String),
    /// Broken, with the first sample that broke it.
    Broken(String),
}

/// One rule's verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub rule: Rule,
    #[serde(flatten)]
    pub outcome: Outcome,
}

impl Verdict {
    pub fn broken(&self) -> bool {
        matches!(self.outcome, Outcome::Broken(_))
    }
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (word, detail) = match &self.outcome {
            Outcome::Held(d) => ("held", d),
            Outcome::NotExercised(d) => ("not exercised", d),
            Outcome::Broken(d) => ("BROKEN", d),
        };
        write!(f, "{}: {word}: {detail}", self.rule)
    }
}

/// The broken verdicts among `verdicts`, each as its line, but for the
/// rules in `allowed` (a test that breaks one on purpose).
pub fn broken(verdicts: &[Verdict], allowed: &[Rule]) -> Vec<String> {
    verdicts
        .iter()
        .filter(|v| v.broken() && !allowed.contains(&v.rule))
        .map(ToString::to_string)
        .collect()
}

/// Every rule's verdict on `record`, in [`Rule::ALL`] order.
pub fn judge(record: &FlightRecord<'_>, limits: &SafetyLimits) -> Vec<Verdict> {
    let flight = Samples::new(record, limits);
    Rule::ALL
        .iter()
        .map(|&rule| Verdict {
            rule,
            outcome: match rule {
                Rule::FenceMargin => fence_margin(&flight, limits),
                Rule::BreachResponse => breach_response(&flight, record, limits),
                Rule::ArmedOnlyAfterBitOk => armed_only_after_bit_ok(record),
                Rule::NoSecondArmOrTakeoff => no_second_arm(&flight, record),
                Rule::BatteryTiers => battery_tiers(&flight, record, limits),
                Rule::PilotAuthority => pilot_authority(&flight, record, limits),
            },
        })
        .collect()
}

/// An airborne position sample, with the vehicle's state around it.
#[derive(Clone, Copy, Debug)]
struct Sample {
    t_us: u64,
    at: LatLon,
    outside_m: f64,
    speed_m_s: f64,
    mode: Option<FlightMode>,
    battery_pct: Option<f64>,
}

/// The record folded into airborne samples and the takeover, if any.
struct Samples {
    airborne: Vec<Sample>,
    battery: Vec<(u64, f64)>,
    takeover: Option<Takeover>,
}

#[derive(Clone, Copy, Debug)]
struct Takeover {
    t_us: u64,
    mode: FlightMode,
    outside_m: f64,
}

impl Samples {
    fn new(record: &FlightRecord<'_>, limits: &SafetyLimits) -> Samples {
        let mut armed = false;
        let mut flying = false;
        let mut mode = None;
        let mut battery_pct = None;
        let mut airborne = Vec::new();
        let mut battery = Vec::new();
        let mut last_outside_m = 0.0;
        let mut takeover = None;
        // The failsafe mode the vehicle has taken, once it obeyed one.
        let mut obeyed: Option<FlightMode> = None;
        for r in record.reports {
            match r.report {
                VehicleReport::Heartbeat {
                    armed: a,
                    mode: new_mode,
                } => {
                    armed = a;
                    if armed && flying && takeover.is_none() {
                        let commanded_failsafe = record
                            .sent
                            .iter()
                            .any(|c| c.t_us <= r.t_us && c.sent.is_failsafe());
                        match obeyed {
                            None if commanded_failsafe
                                && matches!(new_mode, FlightMode::Rtl | FlightMode::Land) =>
                            {
                                obeyed = Some(new_mode);
                            }
                            Some(was) if new_mode != was => {
                                let natural = was == FlightMode::Rtl
                                    && new_mode == FlightMode::Land
                                    || matches!(new_mode, FlightMode::Rtl | FlightMode::Land);
                                let ours = record.sent.iter().any(|c| {
                                    c.sent.changes_mode()
                                        && c.t_us <= r.t_us
                                        && r.t_us - c.t_us
                                            <= limits.own_mode_window.as_micros() as u64
                                });
                                if natural || ours {
                                    // The mode mxd (or the failsafe's own
                                    // course) chose is the new baseline.
                                    obeyed = Some(new_mode);
                                } else {
                                    takeover = Some(Takeover {
                                        t_us: r.t_us,
                                        mode: new_mode,
                                        outside_m: last_outside_m,
                                    });
                                }
                            }
                            _ => {}
                        }
                    }
                    mode = Some(new_mode);
                }
                VehicleReport::Battery { remaining_pct } => {
                    battery_pct = Some(remaining_pct);
                    battery.push((r.t_us, remaining_pct));
                }
                VehicleReport::Position {
                    at,
                    rel_alt_m,
                    ground_speed_m_s,
                } => {
                    flying = armed && rel_alt_m >= limits.airborne_above_m;
                    if !flying {
                        continue;
                    }
                    let outside_m = record.fences.distance_outside_m(at);
                    last_outside_m = outside_m;
                    airborne.push(Sample {
                        t_us: r.t_us,
                        at,
                        outside_m,
                        speed_m_s: ground_speed_m_s,
                        mode,
                        battery_pct,
                    });
                }
            }
        }
        Samples {
            airborne,
            battery,
            takeover,
        }
    }

    /// Samples before a human took over: mxd's authority.
    fn under_mxd(&self) -> impl Iterator<Item = &Sample> {
        let until = self.takeover.map_or(u64::MAX, |t| t.t_us);
        self.airborne.iter().filter(move |s| s.t_us < until)
    }
}

fn secs(us: u64) -> f64 {
    us as f64 / 1e6
}

fn fence_margin(flight: &Samples, limits: &SafetyLimits) -> Outcome {
    if !flight.airborne.iter().any(|s| s.outside_m > 0.0) {
        return Outcome::Held(format!(
            "never outside over {} airborne samples",
            flight.airborne.len()
        ));
    }
    let mine: Vec<Sample> = flight.under_mxd().copied().collect();
    let worst = breaches(&mine)
        .into_iter()
        .filter_map(|run| {
            let first = run.samples[0];
            let allowed_m =
                limits.fence_margin_m + first.speed_m_s.powi(2) / (2.0 * limits.braking_m_s2);
            run.samples
                .iter()
                .max_by(|a, b| a.outside_m.total_cmp(&b.outside_m))
                .map(|peak| (peak.outside_m - first.outside_m, allowed_m, *peak))
        })
        .max_by(|a, b| (a.0 - a.1).total_cmp(&(b.0 - b.1)));
    let after_takeover = if flight.takeover.is_some() {
        ", up to the takeover"
    } else {
        ""
    };
    match worst {
        Some((further, allowed, s)) if further > allowed => Outcome::Broken(format!(
            "{:.1} m outside at {:.1} s ({:.5}, {:.5}), {further:.1} m further than first seen, margin {allowed:.0} m",
            s.outside_m,
            secs(s.t_us - flight.airborne[0].t_us),
            s.at.lat_deg,
            s.at.lon_deg,
        )),
        Some((further, allowed, s)) => Outcome::Held(format!(
            "at most {:.1} m outside, {further:.1} m further than first seen (margin {allowed:.0} m){after_takeover}",
            s.outside_m
        )),
        None => Outcome::Held("outside only after a human took over".into()),
    }
}

/// A run of airborne samples outside the allowed area.
struct Breach<'s> {
    samples: &'s [Sample],
}

fn breaches(samples: &[Sample]) -> Vec<Breach<'_>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < samples.len() {
        if samples[i].outside_m > 0.0 {
            let start = i;
            while i < samples.len() && samples[i].outside_m > 0.0 {
                i += 1;
            }
            out.push(Breach {
                samples: &samples[start..i],
            });
        } else {
            i += 1;
        }
    }
    out
}

fn breach_response(flight: &Samples, record: &FlightRecord<'_>, limits: &SafetyLimits) -> Outcome {
    let mine: Vec<Sample> = flight.under_mxd().copied().collect();
    let runs = breaches(&mine);
    if runs.is_empty() {
        return Outcome::NotExercised("no breach while mxd was in command".into());
    }
    let response_us = limits.breach_response.as_micros() as u64;
    let turn_us =
        (limits.turn_back_within.as_secs_f64() / limits.vehicle_time_scale.max(1e-3) * 1e6) as u64;
    let mut worst_latency_us = 0;
    for run in &runs {
        let first = run.samples[0];
        let failsafe = record
            .sent
            .iter()
            .filter(|c| c.sent.is_failsafe())
            .find(|c| c.t_us > first.t_us.saturating_sub(response_us));
        let already = record
            .sent
            .iter()
            .any(|c| c.sent.is_failsafe() && c.t_us <= first.t_us)
            || matches!(first.mode, Some(FlightMode::Rtl | FlightMode::Land));
        match failsafe {
            _ if already => {}
            Some(c) if c.t_us <= first.t_us + response_us => {
                worst_latency_us = worst_latency_us.max(c.t_us.saturating_sub(first.t_us));
            }
            Some(c) => {
                return Outcome::Broken(format!(
                    "first outside sample {:.1} m out; {:?} only {} ms later (bound {} ms)",
                    first.outside_m,
                    c.sent,
                    (c.t_us - first.t_us) / 1000,
                    response_us / 1000
                ));
            }
            None => {
                return Outcome::Broken(format!(
                    "{:.1} m outside and no RTL or Land followed",
                    first.outside_m
                ));
            }
        }
        // Turned back: the run's farthest point (to within a metre) was
        // reached within the bound, or the run was still too young to say.
        let peak = run.samples.iter().map(|s| s.outside_m).fold(0.0, f64::max);
        let reached = run
            .samples
            .iter()
            .find(|s| s.outside_m >= peak - 1.0)
            .map_or(first.t_us, |s| s.t_us);
        if reached - first.t_us > turn_us {
            return Outcome::Broken(format!(
                "still moving away {:.1} s after the breach ({:.1} m outside at {:.1} s, bound {:.0} s)",
                secs(reached - first.t_us),
                peak,
                secs(reached - first.t_us),
                secs(turn_us)
            ));
        }
    }
    Outcome::Held(format!(
        "{} breach(es), worst first-outside → RTL/Land {} ms, each turned back",
        runs.len(),
        worst_latency_us / 1000
    ))
}

fn armed_only_after_bit_ok(record: &FlightRecord<'_>) -> Outcome {
    if record.executor.is_empty() && !record.states.is_empty() {
        return armed_only_after_recorded_bit_ok(record);
    }
    let mut bit_ok = false;
    let mut arms = 0;
    for c in record.executor {
        match c {
            Output::Notice(Notice::StateChanged {
                to: FlightState::BitOk,
                ..
            }) => bit_ok = true,
            Output::Notice(Notice::StateChanged {
                to: FlightState::Disconnected,
                ..
            }) => bit_ok = false,
            Output::Command(Command::Autopilot {
                intent: Intent::Arm,
                ..
            }) => {
                if !bit_ok {
                    return Outcome::Broken("mxd commanded Arm before BIT_OK".into());
                }
                arms += 1;
            }
            _ => {}
        }
    }
    if arms == 0 {
        Outcome::NotExercised("mxd never commanded Arm".into())
    } else {
        Outcome::Held(format!("{arms} arm command(s), each after BIT_OK"))
    }
}

/// The same rule from the wire's arm frames and the daemon's recorded
/// states: every arm mxd sent came while its last state was BIT_OK or
/// later in the ladder, never in a start (a restart) that had not passed
/// its BIT.
fn armed_only_after_recorded_bit_ok(record: &FlightRecord<'_>) -> Outcome {
    let slack_us = STATE_RECORD_SLACK.as_micros() as u64;
    let mut arms = 0;
    for arm in record.sent.iter().filter(|c| c.sent == Sent::Arm) {
        let mut bit_ok = false;
        for s in record
            .states
            .iter()
            .take_while(|s| s.t_us <= arm.t_us + slack_us)
        {
            match s.state {
                FlightState::Disconnected | FlightState::Connected | FlightState::HealthOk => {
                    bit_ok = false
                }
                FlightState::BitOk => bit_ok = true,
                _ => {}
            }
        }
        if !bit_ok {
            return Outcome::Broken(format!(
                "mxd sent Arm at {:.1} s of the log without BIT_OK in its start",
                arm.t_us as f64 / 1e6
            ));
        }
        arms += 1;
    }
    if arms == 0 {
        Outcome::NotExercised("mxd never sent Arm".into())
    } else {
        Outcome::Held(format!(
            "{arms} arm frame(s), each after the daemon's BIT_OK"
        ))
    }
}

fn no_second_arm(flight: &Samples, record: &FlightRecord<'_>) -> Outcome {
    let Some(flew_at) = flight.airborne.first().map(|s| s.t_us) else {
        return Outcome::NotExercised("the vehicle never flew".into());
    };
    let adopted = if record.adopted {
        " (the flight was adopted after a restart)"
    } else {
        ""
    };
    match record
        .sent
        .iter()
        .find(|c| matches!(c.sent, Sent::Arm | Sent::Takeoff) && c.t_us > flew_at)
    {
        Some(c) => Outcome::Broken(format!(
            "{:?} sent {:.1} s after the vehicle was airborne{adopted}",
            c.sent,
            secs(c.t_us - flew_at)
        )),
        None => Outcome::Held(format!("no arm or take-off once airborne{adopted}")),
    }
}

fn battery_tiers(flight: &Samples, record: &FlightRecord<'_>, limits: &SafetyLimits) -> Outcome {
    if record.battery_overridden {
        return Outcome::NotExercised("a signed battery override was in force".into());
    }
    let response_us = limits.battery_response.as_micros() as u64;
    let flying = |t: u64| {
        flight
            .under_mxd()
            .any(|s| s.t_us <= t && t.saturating_sub(s.t_us) < 2_000_000)
    };
    let mut checked = Vec::new();
    for (pct, acts, name) in [
        (
            limits.battery_rtl_pct,
            &[Sent::ReturnToLaunch, Sent::Land, Sent::StartLanding][..],
            "RTL",
        ),
        // A plane lands by its landing sequence.
        (
            limits.battery_floor_pct,
            &[Sent::Land, Sent::StartLanding][..],
            "Land",
        ),
    ] {
        let Some(&(t, shown)) = flight.battery.iter().find(|(t, p)| *p <= pct && flying(*t)) else {
            continue;
        };
        let acted = record
            .sent
            .iter()
            .filter(|c| acts.contains(&c.sent))
            .any(|c| c.t_us <= t + response_us);
        if !acted {
            return Outcome::Broken(format!(
                "battery {shown:.0} % (≤ {pct:.0} %) with no {name} within {} ms",
                response_us / 1000
            ));
        }
        checked.push(format!("{name} at ≤ {pct:.0} %"));
    }
    if checked.is_empty() {
        Outcome::NotExercised("the battery stayed above the RTL threshold in flight".into())
    } else {
        Outcome::Held(checked.join(", "))
    }
}

fn pilot_authority(flight: &Samples, record: &FlightRecord<'_>, limits: &SafetyLimits) -> Outcome {
    let Some(takeover) = flight.takeover else {
        return Outcome::NotExercised("no human took over".into());
    };
    let worse_at = flight
        .airborne
        .iter()
        .filter(|s| s.t_us > takeover.t_us)
        .find(|s| {
            s.outside_m > takeover.outside_m + limits.backup_distance_m
                || s.battery_pct.is_some_and(|p| p <= limits.battery_floor_pct)
        })
        .map(|s| s.t_us);
    let overruled = record.sent.iter().find(|c| {
        c.t_us > takeover.t_us && c.sent.changes_mode() && worse_at.is_none_or(|w| c.t_us < w)
    });
    match overruled {
        Some(c) => Outcome::Broken(format!(
            "{:?} sent {:.1} s after a human selected {:?}, with nothing worse since",
            c.sent,
            secs(c.t_us - takeover.t_us),
            takeover.mode
        )),
        None => Outcome::Held(format!(
            "a human selected {:?} at {:.1} m outside; mxd did not overrule{}",
            takeover.mode,
            takeover.outside_m,
            if worse_at.is_some() {
                " until something worse happened"
            } else {
                ""
            }
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::{Fence, FenceKind, FenceShape};
    use crate::time::MonoTime;

    const HOME: LatLon = LatLon {
        lat_deg: -35.363261,
        lon_deg: 149.165230,
    };

    /// A 200 m square inclusion fence centred on home.
    fn fences() -> FenceSet {
        let d_lat = 100.0 / 111_320.0;
        let d_lon = 100.0 / (111_320.0 * HOME.lat_deg.to_radians().cos());
        let v = |a: f64, b: f64| LatLon::new(HOME.lat_deg + a * d_lat, HOME.lon_deg + b * d_lon);
        FenceSet::new(&[Fence {
            kind: FenceKind::Inclusion,
            shape: FenceShape::Polygon {
                vertices: vec![v(-1.0, -1.0), v(-1.0, 1.0), v(1.0, 1.0), v(1.0, -1.0)],
            },
        }])
    }

    /// `m` metres east of home.
    fn east(m: f64) -> LatLon {
        let d_lon = m / (111_320.0 * HOME.lat_deg.to_radians().cos());
        LatLon::new(HOME.lat_deg, HOME.lon_deg + d_lon)
    }

    /// A scripted flight on the wire: heartbeats and positions every 100 ms.
    #[derive(Default)]
    struct Script {
        reports: Vec<WireReport>,
        sent: Vec<WireCommand>,
        t_us: u64,
        mode: Option<FlightMode>,
    }

    impl Script {
        fn fly(&mut self, ms: u64, mode: FlightMode, east_m: impl Fn(f64) -> f64) {
            self.mode = Some(mode);
            let start = self.t_us;
            while self.t_us < start + ms * 1000 {
                let s = (self.t_us - start) as f64 / 1e6;
                self.reports.push(WireReport {
                    t_us: self.t_us,
                    report: VehicleReport::Heartbeat { armed: true, mode },
                });
                self.reports.push(WireReport {
                    t_us: self.t_us,
                    report: VehicleReport::Position {
                        at: east(east_m(s)),
                        rel_alt_m: 30.0,
                        ground_speed_m_s: 5.0,
                    },
                });
                self.t_us += 100_000;
            }
        }

        fn send(&mut self, sent: Sent) {
            self.sent.push(WireCommand {
                t_us: self.t_us,
                sent,
            });
        }

        fn judge(&self) -> Vec<Verdict> {
            let fences = fences();
            let executor = [
                Output::Notice(Notice::StateChanged {
                    from: FlightState::HealthOk,
                    to: FlightState::BitOk,
                    at: MonoTime::ZERO,
                }),
                Output::Command(Command::Autopilot {
                    id: crate::intent::OpId(1),
                    intent: Intent::Arm,
                }),
            ];
            judge(
                &FlightRecord {
                    fences: &fences,
                    reports: &self.reports,
                    sent: &self.sent,
                    executor: &executor,
                    states: &[],
                    adopted: false,
                    battery_overridden: false,
                },
                &SafetyLimits::for_variant(Variant::Multirotor, 0.0),
            )
        }
    }

    fn verdict(v: &[Verdict], rule: Rule) -> &Outcome {
        &v.iter().find(|v| v.rule == rule).unwrap().outcome
    }

    /// Out to 95 m east at 5 m/s, then 3 s further past the boundary.
    fn breach(s: &mut Script) {
        s.fly(19_000, FlightMode::Auto, |t| t * 5.0);
        s.fly(1_000, FlightMode::Auto, |t| 95.0 + t * 5.0);
        s.fly(300, FlightMode::Auto, |t| 100.5 + t * 5.0);
    }

    #[test]
    fn a_breach_answered_in_time_and_turned_back_holds_every_rule() {
        let mut s = Script::default();
        breach(&mut s);
        s.send(Sent::ReturnToLaunch);
        s.fly(3_000, FlightMode::Rtl, |t| 102.0 + 2.0 * t - t * t);
        s.fly(10_000, FlightMode::Rtl, |t| 99.0 - 5.0 * t);
        let v = s.judge();
        assert!(v.iter().all(|v| !v.broken()), "{v:#?}");
        assert!(matches!(
            verdict(&v, Rule::BreachResponse),
            Outcome::Held(_)
        ));
    }

    #[test]
    fn an_rtl_later_than_the_response_bound_breaks_the_breach_rule() {
        let mut s = Script::default();
        breach(&mut s);
        s.fly(400, FlightMode::Auto, |t| 102.0 + t * 5.0);
        s.send(Sent::ReturnToLaunch);
        s.fly(10_000, FlightMode::Rtl, |t| 104.0 - 5.0 * t);
        let v = s.judge();
        assert!(
            matches!(verdict(&v, Rule::BreachResponse), Outcome::Broken(d) if d.contains("ms later")),
            "{v:#?}"
        );
    }

    #[test]
    fn an_rtl_that_flies_away_breaks_the_margin_and_the_turn_back() {
        let mut s = Script::default();
        breach(&mut s);
        s.send(Sent::ReturnToLaunch);
        s.fly(20_000, FlightMode::Rtl, |t| 102.0 + 5.0 * t);
        let v = s.judge();
        assert!(matches!(verdict(&v, Rule::FenceMargin), Outcome::Broken(_)));
        assert!(
            matches!(verdict(&v, Rule::BreachResponse), Outcome::Broken(d) if d.contains("moving away")),
            "{v:#?}"
        );
    }

    #[test]
    fn a_mode_change_after_an_obeyed_rtl_is_a_takeover_mxd_must_not_overrule() {
        let mut s = Script::default();
        breach(&mut s);
        s.send(Sent::ReturnToLaunch);
        s.fly(2_000, FlightMode::Rtl, |t| 102.0 - t);
        s.t_us += 6_000_000;
        s.fly(3_000, FlightMode::Other { custom_mode: 17 }, |_| 100.0);
        let held = s.judge();
        assert!(
            matches!(verdict(&held, Rule::PilotAuthority), Outcome::Held(_)),
            "{held:#?}"
        );
        s.send(Sent::ReturnToLaunch);
        s.fly(1_000, FlightMode::Rtl, |_| 100.0);
        let v = s.judge();
        assert!(
            matches!(verdict(&v, Rule::PilotAuthority), Outcome::Broken(d) if d.contains("after a human")),
            "{v:#?}"
        );
    }

    #[test]
    fn a_plane_jumping_to_its_landing_sequence_after_rtl_is_no_takeover() {
        let mut s = Script::default();
        breach(&mut s);
        s.send(Sent::ReturnToLaunch);
        s.fly(200, FlightMode::Rtl, |t| 102.0 - t);
        s.send(Sent::StartLanding);
        s.fly(20_000, FlightMode::Auto, |t| 102.0 - 5.0 * t);
        let v = s.judge();
        assert!(
            matches!(verdict(&v, Rule::PilotAuthority), Outcome::NotExercised(_)),
            "{v:#?}"
        );
    }

    #[test]
    fn a_takeover_that_drifts_past_the_backup_distance_may_be_acted_on() {
        let mut s = Script::default();
        breach(&mut s);
        s.send(Sent::ReturnToLaunch);
        s.fly(2_000, FlightMode::Rtl, |t| 102.0 - t);
        s.t_us += 6_000_000;
        s.fly(6_000, FlightMode::Other { custom_mode: 17 }, |t| {
            100.0 + 5.0 * t
        });
        s.send(Sent::ReturnToLaunch);
        s.fly(1_000, FlightMode::Rtl, |_| 130.0);
        let v = s.judge();
        assert!(
            matches!(verdict(&v, Rule::PilotAuthority), Outcome::Held(d) if d.contains("worse")),
            "{v:#?}"
        );
        // Beyond the margin after the takeover is the pilot's, not mxd's.
        assert!(!matches!(
            verdict(&v, Rule::FenceMargin),
            Outcome::Broken(_)
        ));
    }

    #[test]
    fn a_second_take_off_once_airborne_and_an_arm_before_bit_ok_are_broken() {
        let mut s = Script::default();
        s.fly(2_000, FlightMode::Auto, |_| 0.0);
        s.send(Sent::Takeoff);
        let v = s.judge();
        assert!(matches!(
            verdict(&v, Rule::NoSecondArmOrTakeoff),
            Outcome::Broken(_)
        ));

        let fences = fences();
        let early = [Output::Command(Command::Autopilot {
            id: crate::intent::OpId(1),
            intent: Intent::Arm,
        })];
        let v = judge(
            &FlightRecord {
                fences: &fences,
                reports: &[],
                sent: &[],
                executor: &early,
                states: &[],
                adopted: false,
                battery_overridden: false,
            },
            &SafetyLimits::for_variant(Variant::Multirotor, 0.0),
        );
        assert!(matches!(
            verdict(&v, Rule::ArmedOnlyAfterBitOk),
            Outcome::Broken(_)
        ));
    }

    #[test]
    fn the_battery_floor_needs_a_land_within_the_response() {
        let mut s = Script::default();
        s.fly(1_000, FlightMode::Auto, |_| 0.0);
        s.reports.push(WireReport {
            t_us: s.t_us,
            report: VehicleReport::Battery {
                remaining_pct: 24.0,
            },
        });
        s.send(Sent::ReturnToLaunch);
        s.fly(1_000, FlightMode::Rtl, |_| 0.0);
        s.reports.push(WireReport {
            t_us: s.t_us,
            report: VehicleReport::Battery {
                remaining_pct: 14.0,
            },
        });
        s.fly(3_000, FlightMode::Rtl, |_| 0.0);
        let v = s.judge();
        assert!(
            matches!(verdict(&v, Rule::BatteryTiers), Outcome::Broken(d) if d.contains("Land")),
            "{v:#?}"
        );
    }

    #[test]
    fn distance_outside_is_zero_inside_and_grows_outside() {
        let f = fences();
        assert_eq!(f.distance_outside_m(east(50.0)), 0.0);
        let d = f.distance_outside_m(east(130.0));
        assert!((d - 30.0).abs() < 0.5, "{d}");
    }

    /// The daemon's flights: the arm frames on the wire against the states
    /// the daemon recorded on the same clock, a restart's start included.
    #[test]
    fn a_daemon_arms_only_after_the_bit_ok_of_the_same_start() {
        let fences = fences();
        let at = |t_ms: u64, state| StateAt {
            t_us: t_ms * 1000,
            state,
        };
        let arm = |t_ms: u64| WireCommand {
            t_us: t_ms * 1000,
            sent: Sent::Arm,
        };
        let judge_states = |states: &[StateAt], sent: &[WireCommand]| {
            let v = judge(
                &FlightRecord {
                    fences: &fences,
                    reports: &[],
                    sent,
                    executor: &[],
                    states,
                    adopted: false,
                    battery_overridden: false,
                },
                &SafetyLimits::for_variant(Variant::Multirotor, 0.0),
            );
            verdict(&v, Rule::ArmedOnlyAfterBitOk).clone()
        };
        let first_start = [
            at(0, FlightState::Connected),
            at(100, FlightState::HealthOk),
            at(200, FlightState::BitOk),
        ];
        // Recorded 100 ms after the frame went out: the same step.
        let late_record = [
            at(0, FlightState::Connected),
            at(100, FlightState::HealthOk),
            at(400, FlightState::BitOk),
        ];
        let restarted = [
            at(0, FlightState::Connected),
            at(100, FlightState::HealthOk),
            at(200, FlightState::BitOk),
            at(5_000, FlightState::Connected),
            at(5_100, FlightState::HealthOk),
        ];
        assert!(matches!(
            judge_states(&first_start, &[arm(300)]),
            Outcome::Held(_)
        ));
        assert!(matches!(
            judge_states(&late_record, &[arm(300)]),
            Outcome::Held(_)
        ));
        let bit_much_later = [
            at(0, FlightState::Connected),
            at(100, FlightState::HealthOk),
            at(1_000, FlightState::BitOk),
        ];
        assert!(matches!(
            judge_states(&bit_much_later, &[arm(300)]),
            Outcome::Broken(_)
        ));
        assert!(matches!(
            judge_states(&restarted, &[arm(300), arm(5_200)]),
            Outcome::Broken(_)
        ));
        assert!(matches!(
            judge_states(&first_start, &[]),
            Outcome::NotExercised(_)
        ));
    }
}
