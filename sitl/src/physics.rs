//! Point-mass kinematics stepped at a fixed sim-time step. A multirotor is a
//! position-controlled point with speed, climb and acceleration limits; a
//! fixed-wing is a point flying at an airspeed with a bank-limited turn rate,
//! a stall speed, a takeoff run and a glide to touchdown. Pure: no clock, no I/O.

use crate::geo::{bearing_rad, dist_m, wrap_pi};

pub const GRAVITY_M_S2: f64 = 9.80665;

/// Kinematic state in local metres around the EKF origin (north, east, up).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Kinematics {
    pub north_m: f64,
    pub east_m: f64,
    /// Height above the origin (= home altitude at boot), up positive.
    pub alt_m: f64,
    pub vn_m_s: f64,
    pub ve_m_s: f64,
    pub vu_m_s: f64,
    /// Heading in radians, 0 = north, clockwise.
    pub heading_rad: f64,
    /// Fixed-wing airspeed; for multirotors the horizontal speed.
    pub airspeed_m_s: f64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rate_rad_s: f64,
    pub on_ground: bool,
}

impl Kinematics {
    pub fn at_origin() -> Self {
        Kinematics {
            on_ground: true,
            ..Default::default()
        }
    }
    pub fn pos_ne(&self) -> (f64, f64) {
        (self.north_m, self.east_m)
    }
    pub fn ground_speed_m_s(&self) -> f64 {
        (self.vn_m_s.powi(2) + self.ve_m_s.powi(2)).sqrt()
    }
}

/// What the autopilot asks the airframe to do this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Guidance {
    /// Motors off / idle: stay on the ground, or fall if in the air.
    Idle,
    /// Fly to (and then hold at) a point and altitude at up to `speed_m_s`.
    GoTo {
        north_m: f64,
        east_m: f64,
        alt_m: f64,
        speed_m_s: f64,
    },
    /// Vertical takeoff (multirotor) or takeoff run and climb (fixed-wing) to `alt_m`.
    Takeoff { alt_m: f64 },
    /// Circle a point (fixed-wing; multirotors hold the centre). Clockwise.
    Loiter {
        north_m: f64,
        east_m: f64,
        alt_m: f64,
        radius_m: f64,
    },
    /// Multirotor: descend at this point. Fixed-wing: glide to touchdown at this point.
    Land { north_m: f64, east_m: f64 },
}

/// Performance limits (defaults from ArduPilot parameters).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub climb_m_s: f64,
    /// Climb rate of a take-off (multirotor: the take-off speed; plane: its take-off climb).
    pub takeoff_climb_m_s: f64,
    pub descent_m_s: f64,
    pub land_speed_m_s: f64,
    /// Below this height a multirotor lands at `land_speed_m_s`.
    pub land_slow_below_m: f64,
    pub accel_m_s2: f64,
    pub cruise_m_s: f64,
    pub stall_m_s: f64,
    pub bank_limit_rad: f64,
}

impl Limits {
    pub fn copter() -> Self {
        Limits {
            climb_m_s: 2.5,
            takeoff_climb_m_s: 2.5,
            descent_m_s: 1.5,
            land_speed_m_s: 0.5,
            land_slow_below_m: 10.0,
            accel_m_s2: 2.5,
            cruise_m_s: 10.0,
            stall_m_s: 0.0,
            bank_limit_rad: 30f64.to_radians(),
        }
    }
    pub fn plane() -> Self {
        Limits {
            climb_m_s: 5.0,
            takeoff_climb_m_s: 9.0,
            descent_m_s: 5.0,
            land_speed_m_s: 2.0,
            land_slow_below_m: 0.0,
            accel_m_s2: 3.0,
            cruise_m_s: 22.0,
            stall_m_s: 10.0,
            bank_limit_rad: 45f64.to_radians(),
        }
    }

    /// Minimum turn radius at `speed_m_s` under the bank limit: r = v² / (g·tan φ).
    pub fn turn_radius_m(&self, speed_m_s: f64) -> f64 {
        speed_m_s.powi(2) / (GRAVITY_M_S2 * self.bank_limit_rad.tan())
    }
}

/// Horizontal wind or an external push, as a ground-frame velocity.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Drift {
    pub vn_m_s: f64,
    pub ve_m_s: f64,
}

fn approach(current: f64, target: f64, max_delta: f64) -> f64 {
    current + (target - current).clamp(-max_delta, max_delta)
}

/// One multirotor step. `drift` is added on top of the position controller
/// (zero when the controller can reject it).
pub fn step_multirotor(k: &mut Kinematics, g: &Guidance, lim: &Limits, drift: Drift, dt_s: f64) {
    let (tn, te, talt, speed, landing) = match *g {
        Guidance::Idle => {
            if k.alt_m <= 0.0 {
                *k = Kinematics {
                    north_m: k.north_m,
                    east_m: k.east_m,
                    heading_rad: k.heading_rad,
                    on_ground: true,
                    ..Default::default()
                };
            } else {
                k.vu_m_s -= GRAVITY_M_S2 * dt_s;
                integrate(k, dt_s);
                if k.alt_m <= 0.0 {
                    k.alt_m = 0.0;
                    k.vu_m_s = 0.0;
                    k.vn_m_s = 0.0;
                    k.ve_m_s = 0.0;
                    k.on_ground = true;
                }
            }
            return;
        }
        Guidance::GoTo {
            north_m,
            east_m,
            alt_m,
            speed_m_s,
        } => (north_m, east_m, alt_m, speed_m_s, false),
        Guidance::Takeoff { alt_m } => (k.north_m, k.east_m, alt_m, lim.cruise_m_s, false),
        Guidance::Loiter {
            north_m,
            east_m,
            alt_m,
            ..
        } => (north_m, east_m, alt_m, lim.cruise_m_s, false),
        Guidance::Land { north_m, east_m } => (north_m, east_m, 0.0, lim.cruise_m_s, true),
    };
    if k.on_ground && (landing || talt <= 0.0) {
        k.vn_m_s = 0.0;
        k.ve_m_s = 0.0;
        k.vu_m_s = 0.0;
        return;
    }

    // Horizontal: velocity towards the target limited by speed and by stopping distance.
    let dn = tn - k.north_m;
    let de = te - k.east_m;
    let d = (dn * dn + de * de).sqrt();
    let v_des = speed.min((2.0 * lim.accel_m_s2 * d).sqrt()).min(d / dt_s);
    let (vn_des, ve_des) = if d > 1e-6 {
        (v_des * dn / d, v_des * de / d)
    } else {
        (0.0, 0.0)
    };
    let dvn = vn_des - k.vn_m_s;
    let dve = ve_des - k.ve_m_s;
    let dv = (dvn * dvn + dve * dve).sqrt();
    let max_dv = lim.accel_m_s2 * dt_s;
    let scale = if dv > max_dv { max_dv / dv } else { 1.0 };
    k.vn_m_s += dvn * scale;
    k.ve_m_s += dve * scale;
    k.pitch_rad = -(dvn * scale / dt_s / GRAVITY_M_S2).atan();
    k.roll_rad = (dve * scale / dt_s / GRAVITY_M_S2).atan();

    // Vertical.
    let vu_des = if landing {
        if k.alt_m > lim.land_slow_below_m {
            -lim.descent_m_s
        } else {
            -lim.land_speed_m_s
        }
    } else {
        let err = talt - k.alt_m;
        let v = (2.0 * lim.accel_m_s2 * err.abs())
            .sqrt()
            .min(err.abs() / dt_s);
        let climb = if matches!(g, Guidance::Takeoff { .. }) {
            lim.takeoff_climb_m_s
        } else {
            lim.climb_m_s
        };
        (v * err.signum()).clamp(-lim.descent_m_s, climb)
    };
    k.vu_m_s = approach(k.vu_m_s, vu_des, lim.accel_m_s2 * dt_s);
    if k.on_ground && k.vu_m_s > 0.0 {
        k.on_ground = false;
    }

    let vn = k.vn_m_s + drift.vn_m_s;
    let ve = k.ve_m_s + drift.ve_m_s;
    k.north_m += vn * dt_s;
    k.east_m += ve * dt_s;
    k.alt_m += k.vu_m_s * dt_s;
    if k.alt_m <= 0.0 && !k.on_ground {
        k.alt_m = 0.0;
        if k.vu_m_s <= 0.0 {
            k.on_ground = true;
            k.vu_m_s = 0.0;
            k.vn_m_s = 0.0;
            k.ve_m_s = 0.0;
        }
    }
    let gs = (vn * vn + ve * ve).sqrt();
    k.airspeed_m_s = k.ground_speed_m_s();
    if gs > 1.0 {
        let new_heading = ve.atan2(vn);
        k.yaw_rate_rad_s = wrap_pi(new_heading - k.heading_rad) / dt_s;
        k.heading_rad = new_heading;
    } else {
        k.yaw_rate_rad_s = 0.0;
    }
}

fn integrate(k: &mut Kinematics, dt_s: f64) {
    k.north_m += k.vn_m_s * dt_s;
    k.east_m += k.ve_m_s * dt_s;
    k.alt_m += k.vu_m_s * dt_s;
}

/// Fixed-wing state the step needs besides the kinematics (the touchdown rollout course).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlaneMemory {
    pub final_course_rad: Option<f64>,
    /// Where the landing's glide began: distance to the aim point and height.
    pub glide_from: Option<(f64, f64)>,
}

/// ArduPlane aims its glide slope this far short of the landing point, flares below
/// [`PLANE_FLARE_ALT_M`] and touches down about 60 m short (real SITL), then rolls out.
pub const PLANE_AIM_SHORT_M: f64 = 25.0;
pub const PLANE_FLARE_ALT_M: f64 = 3.0;
const PLANE_FLARE_SINK_M_S: f64 = 2.0;
const PLANE_ROLLOUT_DECEL_M_S2: f64 = 2.9;
const PLANE_APPROACH_M_S: f64 = 17.0;

/// One fixed-wing step. `drift` (wind) always acts: a plane flies through the air mass.
pub fn step_fixed_wing(
    k: &mut Kinematics,
    mem: &mut PlaneMemory,
    g: &Guidance,
    lim: &Limits,
    cruise_m_s: f64,
    drift: Drift,
    dt_s: f64,
) {
    let cruise = cruise_m_s.max(lim.stall_m_s * 1.25);
    match *g {
        Guidance::Idle => {
            if k.on_ground {
                k.airspeed_m_s = approach(k.airspeed_m_s, 0.0, lim.accel_m_s2 * dt_s);
                k.vu_m_s = 0.0;
                k.vn_m_s = k.airspeed_m_s * k.heading_rad.cos();
                k.ve_m_s = k.airspeed_m_s * k.heading_rad.sin();
                k.north_m += k.vn_m_s * dt_s;
                k.east_m += k.ve_m_s * dt_s;
            } else {
                // Glide unpowered straight ahead.
                k.vu_m_s = -3.0;
                fly(
                    k,
                    k.heading_rad,
                    k.airspeed_m_s.max(lim.stall_m_s),
                    lim,
                    drift,
                    dt_s,
                );
                touch_down(k);
            }
        }
        Guidance::Takeoff { alt_m } => {
            if k.on_ground {
                k.airspeed_m_s = approach(k.airspeed_m_s, cruise, lim.accel_m_s2 * dt_s);
                let course = k.heading_rad;
                if k.airspeed_m_s >= lim.stall_m_s * 1.3 {
                    k.on_ground = false;
                    k.vu_m_s = lim.takeoff_climb_m_s;
                }
                k.vn_m_s = k.airspeed_m_s * course.cos();
                k.ve_m_s = k.airspeed_m_s * course.sin();
                k.north_m += k.vn_m_s * dt_s;
                k.east_m += k.ve_m_s * dt_s;
                k.alt_m += k.vu_m_s * dt_s;
            } else {
                let err = alt_m - k.alt_m;
                k.vu_m_s = (err * 0.5).clamp(-lim.descent_m_s, lim.takeoff_climb_m_s);
                fly(k, k.heading_rad, cruise, lim, drift, dt_s);
            }
        }
        Guidance::GoTo {
            north_m,
            east_m,
            alt_m,
            speed_m_s,
        } => {
            let course = bearing_rad(k.pos_ne(), (north_m, east_m));
            let err = alt_m - k.alt_m;
            k.vu_m_s = (err * 0.5).clamp(-lim.descent_m_s, lim.climb_m_s);
            let speed = speed_m_s.clamp(lim.stall_m_s * 1.25, cruise.max(speed_m_s));
            fly(k, course, speed, lim, drift, dt_s);
        }
        Guidance::Loiter {
            north_m,
            east_m,
            alt_m,
            radius_m,
        } => {
            let r = dist_m(k.pos_ne(), (north_m, east_m));
            let outward = bearing_rad((north_m, east_m), k.pos_ne());
            let correction = ((r - radius_m) / radius_m.max(1.0) * 1.5).clamp(-1.2, 1.5);
            let course = outward + std::f64::consts::FRAC_PI_2 + correction;
            let err = alt_m - k.alt_m;
            k.vu_m_s = (err * 0.5).clamp(-lim.descent_m_s, lim.climb_m_s);
            fly(k, course, cruise, lim, drift, dt_s);
        }
        Guidance::Land { north_m, east_m } => {
            if k.on_ground {
                k.airspeed_m_s = approach(k.airspeed_m_s, 0.0, PLANE_ROLLOUT_DECEL_M_S2 * dt_s);
                let course = mem.final_course_rad.unwrap_or(k.heading_rad);
                k.vn_m_s = k.airspeed_m_s * course.cos();
                k.ve_m_s = k.airspeed_m_s * course.sin();
                k.vu_m_s = 0.0;
                k.north_m += k.vn_m_s * dt_s;
                k.east_m += k.ve_m_s * dt_s;
                return;
            }
            let d = dist_m(k.pos_ne(), (north_m, east_m));
            let to_aim = (d - PLANE_AIM_SHORT_M).max(1.0);
            let (from_d, from_alt) = *mem.glide_from.get_or_insert((to_aim, k.alt_m.max(1.0)));
            let course = if d < 40.0 || mem.final_course_rad.is_some() {
                *mem.final_course_rad.get_or_insert(k.heading_rad)
            } else {
                bearing_rad(k.pos_ne(), (north_m, east_m))
            };
            if k.alt_m <= PLANE_FLARE_ALT_M {
                mem.final_course_rad.get_or_insert(k.heading_rad);
                k.vu_m_s = -PLANE_FLARE_SINK_M_S;
            } else {
                // A straight glide from where the landing began to the aim point.
                let target_alt = from_alt * (to_aim / from_d).min(1.0);
                let err = target_alt - k.alt_m;
                k.vu_m_s = (err * 0.5 - from_alt / from_d * PLANE_APPROACH_M_S)
                    .clamp(-lim.descent_m_s, lim.climb_m_s);
            }
            fly(k, course, PLANE_APPROACH_M_S, lim, drift, dt_s);
            touch_down(k);
        }
    }
}

fn touch_down(k: &mut Kinematics) {
    if k.alt_m <= 0.0 {
        k.alt_m = 0.0;
        k.vu_m_s = 0.0;
        k.on_ground = true;
        k.roll_rad = 0.0;
        k.pitch_rad = 0.0;
    }
}

fn fly(k: &mut Kinematics, course_rad: f64, speed_m_s: f64, lim: &Limits, drift: Drift, dt_s: f64) {
    k.airspeed_m_s = approach(k.airspeed_m_s, speed_m_s, lim.accel_m_s2 * dt_s);
    let v = k.airspeed_m_s.max(1.0);
    let max_rate = GRAVITY_M_S2 * lim.bank_limit_rad.tan() / v;
    let err = wrap_pi(course_rad - k.heading_rad);
    let rate = (err * 1.5).clamp(-max_rate, max_rate);
    k.heading_rad = wrap_pi(k.heading_rad + rate * dt_s);
    k.yaw_rate_rad_s = rate;
    k.roll_rad = (rate * v / GRAVITY_M_S2).atan();
    k.pitch_rad = (k.vu_m_s / v).clamp(-0.5, 0.5).asin();
    k.vn_m_s = k.airspeed_m_s * k.heading_rad.cos() + drift.vn_m_s;
    k.ve_m_s = k.airspeed_m_s * k.heading_rad.sin() + drift.ve_m_s;
    integrate(k, dt_s);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turn_radius_matches_formula() {
        let r = Limits::plane().turn_radius_m(22.0);
        assert!((r - 22.0f64.powi(2) / GRAVITY_M_S2).abs() < 0.01, "{r}");
    }

    #[test]
    fn copter_climb_rate_is_limited() {
        let mut k = Kinematics::at_origin();
        let lim = Limits::copter();
        for _ in 0..50 {
            step_multirotor(
                &mut k,
                &Guidance::Takeoff { alt_m: 100.0 },
                &lim,
                Drift::default(),
                0.02,
            );
        }
        assert!(k.vu_m_s <= 2.5 + 1e-9 && k.alt_m < 2.5, "{k:?}");
    }

    #[test]
    fn plane_loiter_settles_on_radius() {
        let mut k = Kinematics {
            alt_m: 100.0,
            airspeed_m_s: 22.0,
            ..Default::default()
        };
        let mut mem = PlaneMemory::default();
        let lim = Limits::plane();
        let g = Guidance::Loiter {
            north_m: 0.0,
            east_m: 500.0,
            alt_m: 100.0,
            radius_m: 80.0,
        };
        for _ in 0..(120 * 50) {
            step_fixed_wing(&mut k, &mut mem, &g, &lim, 22.0, Drift::default(), 0.02);
        }
        let r = dist_m(k.pos_ne(), (0.0, 500.0));
        assert!((r - 80.0).abs() < 15.0, "radius {r}");
    }
}
