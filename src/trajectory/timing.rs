//! Time allocation: how long each segment takes.
//!
//! Two rules:
//! - [`TimeAllocation::Seed`] is the seed report's rule verbatim (§III, eq. 7): an average speed
//!   per segment, t_i = d_i / v̄_i. It ignores the vehicle's limits.
//! - [`TimeAllocation::Limits`] (the default) starts from a trapezoidal velocity profile along the
//!   polyline (rest at both ends, speed capped at sharp corners) and then retimes the
//!   minimum-jerk trajectory until its sampled speed, acceleration (and optionally jerk and
//!   thrust) stay within [`KinematicLimits`] everywhere: a few local passes that stretch or
//!   shrink individual segments, then one global time scaling, which for a rest-to-rest
//!   trajectory scales v by 1/λ, a by 1/λ² and jerk by 1/λ³ exactly.
//!
//! ## CrazyFlie defaults and why
//! The tracking budget (RMS ≤ 1–2 cm on the maze with a ~0.06 s motor lag) dominates, not speed.
//! A first-order thrust lag τ turns the trajectory's jerk j into an acceleration error of about
//! τ·j, which a position loop with K_p ≈ 10–15 s⁻² turns into a position error of about
//! τ·j / K_p: 5 m/s³ → ≈ 2–3 cm peak, well under that in RMS. Acceleration 1.5 m/s² is a tilt of
//! ≈ 9° and uses ≈ 52 % of a CrazyFlie's 0.575 N (T/m ≈ 19.2 m/s²), leaving the rest for feedback;
//! the thrust-fraction limit 0.7 keeps |a + g e3| ≤ 13.4 m/s² even when a tight corner combines
//! with climbing. 1.0 m/s cruise is what the seed flew (0.7–1.0 m/s) with ≈ 2 cm error on hardware
//! and what Crazyswarm's < 2 cm figure-8 used (0.76 m/s average). All are plain numbers in
//! [`KinematicLimits::crazyflie`]; raise them for speed, lower them for accuracy.

use nalgebra::Vector3;

use super::{BoundaryConditions, Objective, Trajectory, TrajectoryError};
use qp_wire::units::GRAVITY;

/// Default cruise speed limit for a CrazyFlie 2.0 (m/s); see the module docs.
pub const CRAZYFLIE_MAX_SPEED: f64 = 1.0;
/// Default acceleration limit (m/s²).
pub const CRAZYFLIE_MAX_ACCEL: f64 = 1.5;
/// Default jerk limit (m/s³).
pub const CRAZYFLIE_MAX_JERK: f64 = 5.0;
/// CrazyFlie 2.0 maximum thrust over mass: 0.575 N / 0.030 kg (m/s²), DESIGN §6.
pub const CRAZYFLIE_THRUST_TO_MASS: f64 = 0.575 / 0.030;
/// Default usable fraction of the maximum thrust.
pub const CRAZYFLIE_THRUST_FRACTION: f64 = 0.7;

/// How segment durations are chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeAllocation {
    /// The seed's rule: v̄ = 0.7 m/s on the first and last three segments, otherwise 0.8 / 0.9 /
    /// 1.0 m/s for d ≤ 0.24, 0.24 < d < 0.35, d ≥ 0.35 m; t_i = d_i / v̄_i.
    Seed,
    /// Respect the vehicle's limits (m/s, m/s²); optional jerk and thrust limits come from
    /// [`KinematicLimits`] (see [`super::TrajectoryOptions`]).
    Limits { max_speed: f64, max_accel: f64 },
    /// Minimise the total time under every limit in the [`KinematicLimits`] (thrust window,
    /// tilt, body rate, speed, and acceleration or jerk when set), checked on the reference
    /// every millisecond: see [`optimize`]. The options' own `max_jerk` and `thrust` are not
    /// used; these limits are the whole set.
    Optimal(KinematicLimits),
}

impl Default for TimeAllocation {
    fn default() -> Self {
        TimeAllocation::Limits {
            max_speed: CRAZYFLIE_MAX_SPEED,
            max_accel: CRAZYFLIE_MAX_ACCEL,
        }
    }
}

/// A limit on the total specific thrust: |a + g e3| ≤ fraction · thrust_to_mass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustLimit {
    /// Maximum thrust over mass, T_max / m (m/s²).
    pub thrust_to_mass: f64,
    /// Usable fraction of it, in (g / thrust_to_mass, 1].
    pub fraction: f64,
}

impl ThrustLimit {
    pub fn crazyflie() -> Self {
        ThrustLimit {
            thrust_to_mass: CRAZYFLIE_THRUST_TO_MASS,
            fraction: CRAZYFLIE_THRUST_FRACTION,
        }
    }

    /// Usable specific thrust (m/s²).
    pub fn max_specific_thrust(&self) -> f64 {
        self.thrust_to_mass * self.fraction
    }
}

/// The limits a retimed trajectory respects when sampled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicLimits {
    pub max_speed: f64,
    pub max_accel: f64,
    pub max_jerk: Option<f64>,
    pub thrust: Option<ThrustLimit>,
    /// The attitude limits of [`TimeAllocation::Optimal`] (`None`: off).
    pub attitude: Option<AttitudeLimits>,
}

/// Limits on what the reference asks of the attitude loop, from its flat outputs: the thrust
/// direction (tilt), its rate of turn (body rate) and a floor under the thrust (authority).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeLimits {
    /// Smallest specific thrust |a + g e3| (m/s²): below it the attitude loop loses authority
    /// (and a mismatched vehicle its margin to recover), so the reference never dives at g.
    pub min_specific_thrust: f64,
    /// Largest tilt of the thrust vector a + g e3 from vertical (rad), in (0, π/2).
    pub max_tilt: f64,
    /// Largest body rate the thrust direction needs, |ω_xy| = |j_⊥| / |a + g e3| (rad/s), the
    /// rate the controller feeds forward.
    pub max_body_rate: f64,
}

impl KinematicLimits {
    /// The CrazyFlie defaults (module docs).
    pub fn crazyflie() -> Self {
        KinematicLimits {
            max_speed: CRAZYFLIE_MAX_SPEED,
            max_accel: CRAZYFLIE_MAX_ACCEL,
            max_jerk: Some(CRAZYFLIE_MAX_JERK),
            thrust: Some(ThrustLimit::crazyflie()),
            attitude: None,
        }
    }

    /// Speed and acceleration only.
    pub fn speed_accel(max_speed: f64, max_accel: f64) -> Self {
        KinematicLimits {
            max_speed,
            max_accel,
            max_jerk: None,
            thrust: None,
            attitude: None,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), TrajectoryError> {
        let pos = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(TrajectoryError::InvalidOption {
                    name,
                    reason: format!("must be finite and > 0, got {v}"),
                })
            }
        };
        pos("max_speed", self.max_speed)?;
        pos("max_accel", self.max_accel)?;
        if let Some(j) = self.max_jerk {
            pos("max_jerk", j)?;
        }
        if let Some(att) = self.attitude {
            att.validate()?;
        }
        if let Some(th) = self.thrust {
            pos("thrust_to_mass", th.thrust_to_mass)?;
            if !(th.max_specific_thrust() > GRAVITY && th.fraction <= 1.0) {
                return Err(TrajectoryError::InvalidOption {
                    name: "thrust fraction",
                    reason: format!(
                        "{} · {} m/s² must exceed g and the fraction be ≤ 1",
                        th.fraction, th.thrust_to_mass
                    ),
                });
            }
        }
        Ok(())
    }

    /// Time-scale factor λ this flat state needs so that, after t → λt (v/λ, a/λ², j/λ³), it is
    /// within the limits. ≤ 1 means it is already within them.
    #[inline]
    pub fn required_scale(
        &self,
        vel: &Vector3<f64>,
        acc: &Vector3<f64>,
        jerk: &Vector3<f64>,
    ) -> f64 {
        let tan = self.tilt_tan();
        let mut e = Extremes::EMPTY;
        e.add(self, tan, vel, acc, jerk);
        e.scale(self, tan)
    }

    /// tan of the tilt limit (0 without attitude limits), computed once per run of samples.
    fn tilt_tan(&self) -> f64 {
        self.attitude.map_or(0.0, |a| a.max_tilt.tan())
    }

    /// Whether these limits can be met at all by a vehicle at rest and moving level: the
    /// thrust window contains hover, and `max_accel` is reachable level within the tilt and
    /// thrust limits. Says which limit is the problem (the CLI's exit 2 before flight).
    pub fn check_feasible(&self) -> Result<(), TrajectoryError> {
        let bad = |name, reason: String| Err(TrajectoryError::InvalidOption { name, reason });
        // The thrust window first: without hover nothing else means anything.
        if let Some(th) = self.thrust {
            if th.max_specific_thrust().is_nan() || th.max_specific_thrust() <= GRAVITY {
                return bad(
                    "thrust fraction",
                    format!(
                        "{} · {:.2} m/s² must exceed g: the vehicle could not hover",
                        th.fraction, th.thrust_to_mass
                    ),
                );
            }
        }
        self.validate()?;
        let level = self.level_accel();
        if let Some(att) = self.attitude {
            if att.min_specific_thrust >= GRAVITY {
                return bad(
                    "min thrust",
                    format!(
                        "{:.2} m/s² of specific thrust is not below g: the vehicle could not hover",
                        att.min_specific_thrust
                    ),
                );
            }
        }
        if self.max_accel > level * (1.0 + 1e-9) {
            return bad(
                "max_accel",
                format!(
                    "{} m/s² is beyond what the thrust and tilt limits allow level ({level:.2} m/s²)",
                    self.max_accel
                ),
            );
        }
        Ok(())
    }

    /// The largest level acceleration the thrust and tilt limits allow (m/s²; infinite when
    /// neither is set).
    pub fn level_accel(&self) -> f64 {
        let mut a = f64::INFINITY;
        if let Some(th) = self.thrust {
            let l = th.max_specific_thrust();
            a = a.min((l * l - GRAVITY * GRAVITY).max(0.0).sqrt());
        }
        if let Some(att) = self.attitude {
            a = a.min(GRAVITY * att.max_tilt.tan());
        }
        a
    }
}

/// The raw extremes, per limit, of a run of flat samples: [`KinematicLimits::required_scale`]
/// is a monotone function (a root) of one raw quantity per limit, so its maximum over a run is
/// the function of the extreme — one root per limit and run instead of a `sqrt`, two `cbrt` and
/// a `tan` per sample (the allocation's descent evaluates millions of samples).
#[derive(Debug, Clone, Copy)]
struct Extremes {
    speed2: f64,
    accel2: f64,
    jerk2: f64,
    /// Smallest u = 1/λ² the thrust ceiling allows.
    thrust_u: f64,
    /// Largest |a_h| − tan θ a_z.
    tilt: f64,
    /// Smallest u at which the thrust floor is first violated.
    floor_u: f64,
    /// Largest (|j_⊥| / |a + g e3|)².
    rate2: f64,
    /// A sample with no thrust at all (the body rate is unbounded).
    singular: bool,
}

impl Extremes {
    const EMPTY: Extremes = Extremes {
        speed2: 0.0,
        accel2: 0.0,
        jerk2: 0.0,
        thrust_u: f64::INFINITY,
        tilt: 0.0,
        floor_u: f64::INFINITY,
        rate2: 0.0,
        singular: false,
    };

    #[inline]
    fn add(
        &mut self,
        lim: &KinematicLimits,
        tan: f64,
        vel: &Vector3<f64>,
        acc: &Vector3<f64>,
        jerk: &Vector3<f64>,
    ) {
        let g = GRAVITY;
        self.speed2 = self.speed2.max(vel.norm_squared());
        let a2 = acc.norm_squared();
        self.accel2 = self.accel2.max(a2);
        if lim.max_jerk.is_some() {
            self.jerk2 = self.jerk2.max(jerk.norm_squared());
        }
        if let Some(th) = lim.thrust {
            // Largest u = 1/λ² with |u a + g e3| ≤ L: u²|a|² + 2u a_z g + g² − L² ≤ 0.
            let l = th.max_specific_thrust();
            if a2 > 0.0 {
                let b = acc.z * g;
                let disc = b * b - a2 * (g * g - l * l);
                self.thrust_u = self.thrust_u.min((-b + disc.sqrt()) / a2);
            }
        }
        if let Some(att) = lim.attitude {
            // Tilt: |u a_h| ≤ tan θ (g + u a_z) ⇔ u (|a_h| − tan θ a_z) ≤ g tan θ, u = 1/λ².
            let ah = (acc.x * acc.x + acc.y * acc.y).sqrt();
            self.tilt = self.tilt.max(ah - tan * acc.z);
            // Minimum thrust: u²|a|² + 2u a_z g + g² ≥ L², violated first at the smaller root.
            if let Some(u1) = min_thrust_root(acc, a2, g, att.min_specific_thrust) {
                self.floor_u = self.floor_u.min(u1);
            }
            // Body rate ω = |j_⊥| / |a + g e3|.
            let f = acc + Vector3::new(0.0, 0.0, g);
            let c2 = f.norm_squared();
            if c2 > 1e-18 {
                let jf = jerk.dot(&f);
                let perp2 = (jerk.norm_squared() - jf * jf / c2).max(0.0);
                self.rate2 = self.rate2.max(perp2 / c2);
            } else {
                self.singular = true;
            }
        }
    }

    /// The largest [`KinematicLimits::required_scale`] of the samples added.
    fn scale(&self, lim: &KinematicLimits, tan: f64) -> f64 {
        let mut r =
            (self.speed2.sqrt() / lim.max_speed).max((self.accel2.sqrt() / lim.max_accel).sqrt());
        if let Some(j) = lim.max_jerk {
            r = r.max((self.jerk2.sqrt() / j).cbrt());
        }
        if lim.thrust.is_some() && self.thrust_u.is_finite() {
            r = r.max(1.0 / self.thrust_u.sqrt());
        }
        if let Some(att) = lim.attitude {
            if self.tilt > 0.0 {
                r = r.max((self.tilt / (GRAVITY * tan)).sqrt());
            }
            if self.floor_u.is_finite() {
                r = r.max(1.0 / self.floor_u.sqrt());
            }
            // Body rate scales as λ⁻³ at constant thrust: λ = (ω/ω_max)^⅓ (see
            // [`AttitudeLimits::required_scale`]).
            r = r.max((self.rate2.sqrt() / att.max_body_rate).cbrt());
            if self.singular {
                r = f64::INFINITY;
            }
        }
        r
    }
}

impl AttitudeLimits {
    fn validate(&self) -> Result<(), TrajectoryError> {
        let bad = |name, reason: String| Err(TrajectoryError::InvalidOption { name, reason });
        if !(self.min_specific_thrust.is_finite() && self.min_specific_thrust >= 0.0) {
            return bad(
                "min thrust",
                format!("must be finite and ≥ 0, got {}", self.min_specific_thrust),
            );
        }
        if !(self.max_tilt > 0.0 && self.max_tilt < std::f64::consts::FRAC_PI_2) {
            return bad(
                "max_tilt_deg",
                format!(
                    "must be within (0, 90)°, got {}°",
                    self.max_tilt.to_degrees()
                ),
            );
        }
        if !(self.max_body_rate.is_finite() && self.max_body_rate > 0.0) {
            return bad(
                "max_body_rate",
                format!("must be finite and > 0, got {}", self.max_body_rate),
            );
        }
        Ok(())
    }

    /// Time-scale factor λ (t → λt: a/λ², j/λ³) these limits need at a flat state with
    /// acceleration `acc` and jerk `jerk`; ≤ 1 when already within them.
    #[inline]
    pub fn required_scale(&self, acc: &Vector3<f64>, jerk: &Vector3<f64>) -> f64 {
        let g = GRAVITY;
        let mut r: f64 = 0.0;
        // Tilt: |u a_h| ≤ tan θ (g + u a_z) ⇔ u (|a_h| − tan θ a_z) ≤ g tan θ, u = 1/λ².
        let tan = self.max_tilt.tan();
        let ah = (acc.x * acc.x + acc.y * acc.y).sqrt();
        let den = ah - tan * acc.z;
        if den > 0.0 {
            r = r.max((den / (g * tan)).sqrt());
        }
        // Minimum thrust: u²|a|² + 2u a_z g + g² ≥ L², violated first at the smaller root.
        let a2 = acc.norm_squared();
        if let Some(u1) = min_thrust_root(acc, a2, g, self.min_specific_thrust) {
            r = r.max(1.0 / u1.sqrt());
        }
        // Body rate ω = |j_⊥| / |a + g e3| scales as λ⁻³ at constant thrust: λ = (ω/ω_max)^⅓,
        // exactly 1 where ω = ω_max (the verdict is exact; the step ignores the thrust's own
        // change, which the iterations absorb).
        let f = acc + Vector3::new(0.0, 0.0, g);
        let c2 = f.norm_squared();
        if c2 > 1e-18 {
            let jf = jerk.dot(&f);
            let perp2 = (jerk.norm_squared() - jf * jf / c2).max(0.0);
            let w = (perp2 / c2).sqrt();
            r = r.max((w / self.max_body_rate).cbrt());
        } else {
            r = f64::INFINITY;
        }
        r
    }
}

/// Peaks of a reference, sampled every [`PEAK_SAMPLE_S`] over its whole duration: what
/// `plan --json` and `fly --json` report (`peak_*`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReferencePeaks {
    /// max |a + g e3| / (T_max / m).
    pub thrust_fraction: f64,
    /// min |a + g e3| / (T_max / m).
    pub min_thrust_fraction: f64,
    /// Largest tilt of a + g e3 from vertical (degrees).
    pub tilt_deg: f64,
    /// Largest |j_⊥| / |a + g e3| (rad/s).
    pub body_rate_rad_s: f64,
    pub speed_m_s: f64,
    pub accel_m_s2: f64,
}

/// The sampling step of [`reference_peaks`] and of the final check of
/// [`TimeAllocation::Optimal`] (s).
pub const PEAK_SAMPLE_S: f64 = 0.001;

/// At most this many dense samples per piece: a piece longer than this many milliseconds (a
/// long cruise leg) is sampled this many times evenly instead. Its derivatives are polynomials
/// of degree ≤ 4 (≤ 6 for minimum snap: a handful of extrema), so 4096 samples resolve them as
/// finely as the millisecond does on a 4 s piece, and a 3-hour route is checked in milliseconds.
pub const DENSE_MAX_PER_SEGMENT: usize = 4096;

/// Dense samples of a piece of `duration` s: one per [`PEAK_SAMPLE_S`], at most
/// [`DENSE_MAX_PER_SEGMENT`].
fn dense_count(duration: f64) -> usize {
    ((duration / PEAK_SAMPLE_S).ceil() as usize).clamp(1, DENSE_MAX_PER_SEGMENT)
}

/// The peaks of `traj` sampled every millisecond on every piece (both ends included; at most
/// [`DENSE_MAX_PER_SEGMENT`] per piece), for a vehicle with `thrust_to_mass` = T_max / m.
pub fn reference_peaks(traj: &Trajectory, thrust_to_mass: f64) -> ReferencePeaks {
    let mut p = ReferencePeaks {
        min_thrust_fraction: f64::INFINITY,
        ..Default::default()
    };
    if traj.segments().is_empty() {
        p.min_thrust_fraction = GRAVITY / thrust_to_mass;
        return p;
    }
    let samples = traj.segments().iter().flat_map(|seg| {
        let n = dense_count(seg.duration());
        (0..=n).map(move |k| seg.eval(seg.duration() * (k as f64 / n as f64)))
    });
    for [_, vel, acc, jerk, _] in samples {
        let f = crate::trajectory::FlatOutput {
            pos: Vector3::zeros(),
            vel,
            acc,
            jerk,
            snap: Vector3::zeros(),
            yaw: 0.0,
            yaw_rate: 0.0,
        };
        let thrust = f.acc + Vector3::new(0.0, 0.0, GRAVITY);
        let c = thrust.norm();
        p.thrust_fraction = p.thrust_fraction.max(c / thrust_to_mass);
        p.min_thrust_fraction = p.min_thrust_fraction.min(c / thrust_to_mass);
        if c > 1e-9 {
            let b3 = thrust / c;
            p.tilt_deg = p.tilt_deg.max(b3.z.clamp(-1.0, 1.0).acos().to_degrees());
            p.body_rate_rad_s = p
                .body_rate_rad_s
                .max((f.jerk - b3 * b3.dot(&f.jerk)).norm() / c);
        }
        p.speed_m_s = p.speed_m_s.max(f.vel.norm());
        p.accel_m_s2 = p.accel_m_s2.max(f.acc.norm());
    }
    p
}

/// The largest [`KinematicLimits::required_scale`] of `traj` sampled every millisecond (per
/// segment `speeds` when zoned): ≤ 1 when the reference is within the limits at every sample.
pub fn peak_ratio_dense(
    traj: &Trajectory,
    limits: &KinematicLimits,
    speeds: Option<&[f64]>,
) -> f64 {
    let mut r: f64 = 0.0;
    let tan = limits.tilt_tan();
    for (i, seg) in traj.segments().iter().enumerate() {
        let mut lim = *limits;
        if let Some(s) = speeds {
            lim.max_speed = s[i];
        }
        let n = dense_count(seg.duration());
        let mut e = Extremes::EMPTY;
        for k in 0..=n {
            let tau = seg.duration() * (k as f64 / n as f64);
            let [v, a, j] = seg.eval_vaj(tau);
            e.add(&lim, tan, &v, &a, &j);
        }
        r = r.max(e.scale(&lim, tan));
    }
    r
}

impl Default for KinematicLimits {
    fn default() -> Self {
        Self::crazyflie()
    }
}

fn lengths(waypoints: &[Vector3<f64>]) -> impl Iterator<Item = f64> + '_ {
    waypoints.windows(2).map(|w| (w[1] - w[0]).norm())
}

/// The seed's rule, exactly (see [`TimeAllocation::Seed`]). A zero-length segment gets 0 s,
/// which [`Trajectory::min_jerk`] rejects; [`super::fit()`] merges such points first.
pub fn seed_durations(waypoints: &[Vector3<f64>]) -> Vec<f64> {
    let m = waypoints.len().saturating_sub(1);
    lengths(waypoints)
        .enumerate()
        .map(|(i, d)| {
            let v = if i < 3 || i + 3 >= m {
                0.7
            } else if d <= 0.24 {
                0.8
            } else if d < 0.35 {
                0.9
            } else {
                1.0
            };
            d / v
        })
        .collect()
}

/// Initial durations from a trapezoidal velocity profile along the polyline: rest at both ends,
/// acceleration ≤ `max_accel`, speed ≤ `max_speed`, and at each interior waypoint at most the
/// speed at which the turn (angle θ between segments of length d) can be rounded with
/// `max_accel` over half the shorter adjacent segment: v² ≤ a · min(d)/2 / sin(θ/2).
pub fn trapezoid_durations(waypoints: &[Vector3<f64>], max_speed: f64, max_accel: f64) -> Vec<f64> {
    trapezoid_impl(waypoints, |_| max_speed, max_accel)
}

/// [`trapezoid_durations`] with a speed limit per segment (`speeds[i]` for `waypoints[i]` →
/// `waypoints[i + 1]`; `speeds.len()` = segments). A junction between two segments is capped at
/// the lower of their speeds, so the profile has slowed to a slow zone's speed *before* it
/// enters it and only speeds up after leaving it. With all speeds equal to `v` this is
/// `trapezoid_durations(waypoints, v, max_accel)` bit for bit.
///
/// Panics if `speeds.len()` is not the number of segments.
pub fn trapezoid_durations_zoned(
    waypoints: &[Vector3<f64>],
    speeds: &[f64],
    max_accel: f64,
) -> Vec<f64> {
    assert_eq!(
        speeds.len(),
        waypoints.len().saturating_sub(1),
        "one speed per segment"
    );
    trapezoid_impl(waypoints, |i| speeds[i], max_accel)
}

fn trapezoid_impl(
    waypoints: &[Vector3<f64>],
    speed: impl Fn(usize) -> f64,
    max_accel: f64,
) -> Vec<f64> {
    let m = waypoints.len().saturating_sub(1);
    if m == 0 {
        return Vec::new();
    }
    let d: Vec<f64> = lengths(waypoints).collect();
    let a = max_accel;
    // Junction speed caps: the slower adjacent segment's limit, then the turn.
    let mut v: Vec<f64> = (0..=m)
        .map(|k| {
            if k == 0 || k == m {
                0.0
            } else {
                speed(k - 1).min(speed(k))
            }
        })
        .collect();
    for k in 1..m {
        let u0 = (waypoints[k] - waypoints[k - 1]) / d[k - 1].max(f64::MIN_POSITIVE);
        let u1 = (waypoints[k + 1] - waypoints[k]) / d[k].max(f64::MIN_POSITIVE);
        let half_sin = ((u1 - u0).norm() / 2.0).clamp(0.0, 1.0); // sin(θ/2)
        if half_sin > 1e-9 {
            let cap = (a * 0.5 * d[k - 1].min(d[k]) / half_sin).sqrt();
            v[k] = v[k].min(cap);
        }
    }
    // Forward and backward passes: reachable with |accel| ≤ a.
    for k in 0..m {
        v[k + 1] = v[k + 1].min((v[k] * v[k] + 2.0 * a * d[k]).sqrt());
    }
    for k in (0..m).rev() {
        v[k] = v[k].min((v[k + 1] * v[k + 1] + 2.0 * a * d[k]).sqrt());
    }
    (0..m)
        .map(|k| {
            let (vs, ve, dk) = (v[k], v[k + 1], d[k]);
            let peak = speed(k)
                .min(((2.0 * a * dk + vs * vs + ve * ve) / 2.0).sqrt())
                .max(vs.max(ve));
            if peak <= 0.0 {
                return 0.0;
            }
            let ramp = (2.0 * peak * peak - vs * vs - ve * ve) / (2.0 * a);
            (peak - vs) / a + (peak - ve) / a + (dk - ramp).max(0.0) / peak
        })
        .collect()
}

/// Initial durations for `allocation` (before any retiming).
pub fn allocate(waypoints: &[Vector3<f64>], allocation: &TimeAllocation) -> Vec<f64> {
    match *allocation {
        TimeAllocation::Seed => seed_durations(waypoints),
        TimeAllocation::Limits {
            max_speed,
            max_accel,
        } => trapezoid_durations(waypoints, max_speed, max_accel),
        TimeAllocation::Optimal(l) => {
            trapezoid_durations(waypoints, l.max_speed, l.max_accel.min(l.level_accel()))
        }
    }
}

/// What [`retime`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetimeReport {
    /// Local passes performed.
    pub local_passes: usize,
    /// The final global time scale applied.
    pub global_scale: f64,
    /// Peak ratio (λ) of the final trajectory (≤ 1 within the limits).
    pub peak_ratio: f64,
}

/// Samples per segment used to find the peaks of v, a, j when retiming.
pub const RETIME_SAMPLES_PER_SEGMENT: usize = 32;
/// The retimed trajectory aims for this fraction of each limit, covering what the sampling
/// between samples can miss.
pub const RETIME_MARGIN: f64 = 0.98;

/// Per-segment required time scale (max over samples of [`KinematicLimits::required_scale`],
/// with the margin applied).
pub fn segment_ratios(traj: &Trajectory, limits: &KinematicLimits, out: &mut Vec<f64>) {
    segment_ratios_zoned(traj, limits, None, out)
}

/// [`segment_ratios`] where segment i's speed limit is `speeds[i]` instead of
/// `limits.max_speed` (the other limits stay global). `None`: `limits.max_speed` everywhere.
pub fn segment_ratios_zoned(
    traj: &Trajectory,
    limits: &KinematicLimits,
    speeds: Option<&[f64]>,
    out: &mut Vec<f64>,
) {
    out.clear();
    let n = RETIME_SAMPLES_PER_SEGMENT;
    // Ratios at each segment's two ends (zoned only).
    let mut ends: Vec<(f64, f64)> = Vec::new();
    let tan = limits.tilt_tan();
    for (i, seg) in traj.segments().iter().enumerate() {
        let mut lim = *limits;
        if let Some(s) = speeds {
            lim.max_speed = s[i];
        }
        let mut e = Extremes::EMPTY;
        let mut first = 0.0;
        for k in 0..=n {
            let tau = seg.duration() * (k as f64 / n as f64);
            let [v, a, j] = seg.eval_vaj(tau);
            e.add(&lim, tan, &v, &a, &j);
            if k == 0 && speeds.is_some() {
                first = e.scale(&lim, tan);
            }
        }
        let r = e.scale(&lim, tan);
        if speeds.is_some() {
            let [v, a, j] = seg.eval_vaj(seg.duration());
            ends.push((first, lim.required_scale(&v, &a, &j)));
        }
        out.push(r / RETIME_MARGIN);
    }
    // At a zone boundary the knot's velocity is shared: a slow segment that starts too fast is
    // fixed by slowing down the end of the fast one too, so the knot's ratio applies to both.
    if let Some(s) = speeds {
        for i in 0..out.len().saturating_sub(1) {
            if s[i] != s[i + 1] {
                let knot = ends[i].1.max(ends[i + 1].0) / RETIME_MARGIN;
                out[i] = out[i].max(knot);
                out[i + 1] = out[i + 1].max(knot);
            }
        }
    }
}

/// Retime a minimum-jerk trajectory through `waypoints`, starting from `durations`, until it
/// respects `limits` when sampled. `local_passes` (e.g. 6) local passes balance the segments;
/// a final global scaling makes the tightest limit active (it may also *speed up* a trajectory
/// that is slower than it needs to be).
pub fn retime(
    waypoints: &[Vector3<f64>],
    durations: &[f64],
    bc: &BoundaryConditions,
    limits: &KinematicLimits,
    local_passes: usize,
) -> Result<(Trajectory, RetimeReport), TrajectoryError> {
    retime_zoned(
        waypoints,
        durations,
        bc,
        limits,
        None,
        local_passes,
        Objective::Jerk,
    )
}

/// Speed zones that are all the same speed are no zones: `limits` at that speed, no zones.
fn unzoned<'a>(
    limits: &KinematicLimits,
    speeds: Option<&'a [f64]>,
) -> (KinematicLimits, Option<&'a [f64]>) {
    let mut limits = *limits;
    let speeds = match speeds {
        Some(s) if s.windows(2).all(|w| w[0] == w[1]) => {
            if let Some(&v) = s.first() {
                limits.max_speed = v;
            }
            None
        }
        other => other,
    };
    (limits, speeds)
}

/// [`retime`] with a speed limit per segment: segment i must keep its sampled speed ≤
/// `speeds[i]` (replacing `limits.max_speed`); acceleration, jerk and thrust limits stay global.
/// `None` is exactly [`retime`].
pub fn retime_zoned(
    waypoints: &[Vector3<f64>],
    durations: &[f64],
    bc: &BoundaryConditions,
    limits: &KinematicLimits,
    speeds: Option<&[f64]>,
    local_passes: usize,
    objective: Objective,
) -> Result<(Trajectory, RetimeReport), TrajectoryError> {
    limits.validate()?;
    if let Some(s) = speeds {
        validate_speeds(s, durations.len())?;
    }
    // One speed everywhere is no zoning: the plain retiming at that speed, bit for bit.
    let (limits, speeds) = unzoned(limits, speeds);
    let limits = &limits;
    let mut t = durations.to_vec();
    let cap = stretch_caps(waypoints, limits, speeds);
    let mut ratios = Vec::with_capacity(t.len());
    let mut traj = Trajectory::solve(waypoints, &t, bc, objective)?;
    let mut passes = 0;
    // The best durations seen, by their total after the global scaling (λ_max · Σ t).
    let mut best_t: Option<(f64, Vec<f64>)> = None;
    let mut ratios_of_traj = false;
    for _ in 0..local_passes {
        segment_ratios_zoned(&traj, limits, speeds, &mut ratios);
        let worst = ratios.iter().cloned().fold(0.0, f64::max);
        let best = ratios.iter().cloned().fold(f64::INFINITY, f64::min);
        let scaled = worst * t.iter().sum::<f64>();
        if best_t.as_ref().is_none_or(|(c, _)| scaled < *c) {
            best_t = Some((scaled, t.clone()));
        }
        if worst <= 1.0 && best >= 0.9 {
            ratios_of_traj = true;
            break;
        }
        // Stretch violators, shrink the ones well inside (bounded steps: a segment's peak also
        // depends on its neighbours), never past a segment's cap (see [`stretch_caps`]).
        if speeds.is_some() {
            smooth_stretch(&mut ratios);
        }
        for ((ti, r), c) in t.iter_mut().zip(&ratios).zip(&cap) {
            let stretched = *ti * r.clamp(0.8, 2.0);
            *ti = if stretched > *ti {
                stretched.min(c.max(*ti))
            } else {
                stretched
            };
        }
        traj = Trajectory::solve(waypoints, &t, bc, objective)?;
        passes += 1;
    }
    if !ratios_of_traj {
        segment_ratios_zoned(&traj, limits, speeds, &mut ratios);
    }
    // A pass that made things worse (a stretched segment whose knots its short neighbours pin
    // loops further out the longer it gets) is undone: keep the best durations seen.
    if let Some((c, tb)) = best_t {
        let worst = ratios.iter().cloned().fold(0.0, f64::max);
        if c < worst * t.iter().sum::<f64>() {
            t = tb;
            traj = Trajectory::solve(waypoints, &t, bc, objective)?;
            segment_ratios_zoned(&traj, limits, speeds, &mut ratios);
        }
    }
    // Global scaling; exact for rest-to-rest, repeated for other boundary conditions.
    let mut global = 1.0;
    let mut peak = 0.0;
    // `ratios` are always those of `traj` here.
    for _ in 0..4 {
        let lambda = ratios.iter().cloned().fold(0.0, f64::max);
        peak = lambda;
        if (0.999..=1.0).contains(&lambda) || lambda == 0.0 {
            break;
        }
        let lambda = if lambda < 1.0 {
            lambda
        } else {
            lambda * 1.0001
        };
        for ti in t.iter_mut() {
            *ti *= lambda;
        }
        global *= lambda;
        traj = Trajectory::solve(waypoints, &t, bc, objective)?;
        segment_ratios_zoned(&traj, limits, speeds, &mut ratios);
        peak = ratios.iter().cloned().fold(0.0, f64::max);
        if peak <= 1.0 {
            break;
        }
    }
    Ok((
        traj,
        RetimeReport {
            local_passes: passes,
            global_scale: global,
            peak_ratio: peak * RETIME_MARGIN,
        },
    ))
}

/// Peak speed of a rest-to-rest minimum-jerk (quintic) segment over its mean speed, 15/8.
const QUINTIC_PEAK_SPEED: f64 = 1.875;
/// Peak acceleration of a rest-to-rest quintic of length d and duration T, over d/T²: 10/√3.
const QUINTIC_PEAK_ACCEL: f64 = 5.773_502_691_896_258;
/// How far past its rest-to-rest time [`retime_zoned`] may stretch one segment.
pub const STRETCH_CAP: f64 = 2.0;

/// The longest duration the local passes of [`retime_zoned`] give each segment:
/// [`STRETCH_CAP`] × the time a lone rest-to-rest quintic over its length needs at the speed
/// and level-acceleration limits (peak speed 15/8 d/T, peak acceleration 10/√3 d/T²).
///
/// Why: a segment's ratio is the time scale its worst sample needs if *everything* were
/// scaled; stretching one segment alone does not scale the velocity and acceleration at its
/// knots, which its neighbours share. A long leg beside short segments that violates at its
/// ends (the knots' state, pinned by the short ones) gets *worse* when stretched: with the
/// knot's velocity and acceleration fixed, a longer quintic swings further out and back
/// (faster), so its ratio grows with its duration, and the passes doubled it every time — a
/// 20 m hall leg reached 21 000 s in 12 passes and the global scaling then made the whole
/// trajectory 55 million s long, looping kilometres outside the map (field_6km: 8·10⁹ s). A
/// segment already given more than its own length needs is not the one to stretch; its
/// neighbours (which the passes stretch too) are.
pub fn stretch_caps(
    waypoints: &[Vector3<f64>],
    limits: &KinematicLimits,
    speeds: Option<&[f64]>,
) -> Vec<f64> {
    let accel = limits.max_accel.min(limits.level_accel());
    lengths(waypoints)
        .enumerate()
        .map(|(i, d)| {
            let v = speeds.map_or(limits.max_speed, |s| s[i]);
            let rest = (QUINTIC_PEAK_SPEED * d / v).max((QUINTIC_PEAK_ACCEL * d / accel).sqrt());
            STRETCH_CAP * rest
        })
        .collect()
}

/// The minimum-thrust constraint under time scaling: with u = 1/λ² the specific thrust of a
/// sample of acceleration `acc` (|acc|² = `a2`) is √(u²|a|² + 2u a_z g + g²), and it first falls
/// to `lmin` at the smaller root u₁ of u²|a|² + 2u a_z g + g² = lmin²; `None` when it never does
/// (no descent, or it stays above).
#[inline]
fn min_thrust_root(acc: &Vector3<f64>, a2: f64, g: f64, lmin: f64) -> Option<f64> {
    if !(a2 > 0.0 && acc.z < 0.0) {
        return None;
    }
    let b = acc.z * g;
    let disc = b * b - a2 * (g * g - lmin * lmin);
    if disc < 0.0 {
        return None;
    }
    let u1 = (-b - disc.sqrt()) / a2;
    (u1 > 0.0).then_some(u1)
}

/// Local passes [`optimize`] gives [`retime_zoned`] before its descent.
pub const OPTIMAL_LOCAL_PASSES: usize = 12;
/// The descent's trial factors on one segment's duration, coarse to fine.
pub const DESCENT_FACTORS: [f64; 3] = [0.8, 0.9, 0.96];
/// Sweeps over all segments per descent factor (each stops early when nothing was accepted).
pub const DESCENT_SWEEPS: usize = 2;

/// What [`optimize`] did, beyond its retiming.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimizeReport {
    pub retime: RetimeReport,
    /// Duration after the balancing retiming, and after the descent (s).
    pub balanced_s: f64,
    pub descended_s: f64,
    /// Trial solves the descent made, and how many it kept.
    pub trials: usize,
    pub accepted: usize,
    /// Peak ratio sampled every millisecond after the final check (≤ 1).
    pub dense_peak_ratio: f64,
}

/// The time-optimal allocation ([`TimeAllocation::Optimal`]): minimise Σ T_i subject to every
/// limit at every sample of the reference.
///
/// 1. **Balance**: [`retime_zoned`] scales each segment by its sampled constraint ratio (the
///    time scale its worst sample needs, from the flat outputs: thrust |a + g e3|, tilt of it
///    from vertical, body rate |j_⊥|/|a + g e3|, speed) until every segment has an active
///    constraint, then one global scaling makes the tightest one exactly active. A
///    rest-to-rest trajectory scales exactly (v/λ, a/λ², j/λ³), so the global step is a
///    bisection-free exact solve.
/// 2. **Descent**: coordinate descent on the durations — shorten one segment by a factor
///    (coarse to fine, [`DESCENT_FACTORS`]) and keep it if the whole trajectory still samples
///    within the limits. Balancing makes every segment tight on its *own* worst sample, which
///    is not optimal where a segment's neighbours carry the curve; the descent takes the rest.
/// 3. **Check**: sample the reference every millisecond ([`PEAK_SAMPLE_S`]); if anything
///    exceeds a limit between the coarse samples, scale globally until nothing does.
///
/// Compare TOPP-RA (exact on a fixed path) and MINCO/GCOPTER (joint waypoints and durations
/// with penalties): here the path shape changes with the durations (the minimum-jerk spline
/// is re-solved, O(m), at every trial), so each step is checked on the real spline.
pub fn optimize(
    waypoints: &[Vector3<f64>],
    durations: &[f64],
    bc: &BoundaryConditions,
    limits: &KinematicLimits,
    speeds: Option<&[f64]>,
    objective: Objective,
) -> Result<(Trajectory, OptimizeReport), TrajectoryError> {
    let (traj, mut report) = optimize_sampled(waypoints, durations, bc, limits, speeds, objective)?;
    let traj = enforce_dense(waypoints, traj, bc, limits, speeds)?.0;
    report.dense_peak_ratio = peak_ratio_dense(&traj, limits, speeds);
    Ok((traj, report))
}

/// Steps 1 and 2 of [`optimize`] (balance, descent) without the millisecond check, which
/// [`super::fit()`] runs once on its final trajectory (`dense_peak_ratio` is NaN here).
pub fn optimize_sampled(
    waypoints: &[Vector3<f64>],
    durations: &[f64],
    bc: &BoundaryConditions,
    limits: &KinematicLimits,
    speeds: Option<&[f64]>,
    objective: Objective,
) -> Result<(Trajectory, OptimizeReport), TrajectoryError> {
    let (mut traj, retime) = retime_zoned(
        waypoints,
        durations,
        bc,
        limits,
        speeds,
        OPTIMAL_LOCAL_PASSES,
        objective,
    )?;
    // One speed everywhere is no zoning (as in retime_zoned).
    let (limits, speeds) = unzoned(limits, speeds);
    let limits = &limits;
    let balanced_s = traj.duration();
    let mut t = traj.durations();
    let mut ratios = Vec::with_capacity(t.len());
    let (mut trials, mut accepted) = (0, 0);
    if retime.peak_ratio <= 1.0 {
        for &f in &DESCENT_FACTORS {
            for _ in 0..DESCENT_SWEEPS {
                let mut any = false;
                for i in 0..t.len() {
                    let keep = t[i];
                    t[i] = keep * f;
                    trials += 1;
                    let trial = Trajectory::solve(waypoints, &t, bc, objective)?;
                    // A minimum-jerk spline answers a change of one duration mostly nearby
                    // (the influence decays by a factor of several per knot): check the
                    // neighbourhood here, the whole trajectory after the descent.
                    let lo = i.saturating_sub(DESCENT_WINDOW);
                    let hi = (i + DESCENT_WINDOW + 1).min(t.len());
                    if window_ratio(&trial, limits, speeds, lo..hi) <= 1.0 {
                        traj = trial;
                        accepted += 1;
                        any = true;
                    } else {
                        t[i] = keep;
                    }
                }
                if !any {
                    break;
                }
            }
        }
    }
    // The whole trajectory at the coarse samples (the window may have missed a far effect).
    segment_ratios_zoned(&traj, limits, speeds, &mut ratios);
    let worst = ratios.iter().cloned().fold(0.0, f64::max);
    if worst > 1.0 {
        for ti in t.iter_mut() {
            *ti *= worst;
        }
        traj = Trajectory::solve(waypoints, &t, bc, objective)?;
    }
    let descended_s = traj.duration();
    Ok((
        traj,
        OptimizeReport {
            retime,
            balanced_s,
            descended_s,
            trials,
            accepted,
            dense_peak_ratio: f64::NAN,
        },
    ))
}

/// The millisecond check of [`optimize`]: sample `traj` (through `waypoints`) every
/// [`PEAK_SAMPLE_S`] and, while anything exceeds a limit between the coarse samples, scale all
/// durations by the excess. Returns the trajectory and its [`dense_excess`] (≤ 1 when it is
/// within the limits at every millisecond; the exact dense peak ratio when not). For
/// rest-to-rest boundaries a uniform scaling keeps the curve's shape (so its clearance).
pub fn enforce_dense(
    waypoints: &[Vector3<f64>],
    traj: Trajectory,
    bc: &BoundaryConditions,
    limits: &KinematicLimits,
    speeds: Option<&[f64]>,
) -> Result<(Trajectory, f64), TrajectoryError> {
    let mut traj = traj;
    let objective = traj.objective();
    let mut dense = dense_excess(&traj, limits, speeds);
    for _ in 0..6 {
        if dense <= 1.0 {
            break;
        }
        let t: Vec<f64> = traj
            .durations()
            .iter()
            .map(|ti| ti * dense * 1.0005)
            .collect();
        traj = Trajectory::solve(waypoints, &t, bc, objective)?;
        dense = dense_excess(&traj, limits, speeds);
    }
    Ok((traj, dense))
}

/// [`peak_ratio_dense`] where it matters, at a fraction of the samples: the same millisecond
/// grid, but a run of grid samples is evaluated only when a certified bound over the whole
/// time interval it spans cannot show it within the limits. Returns exactly
/// [`peak_ratio_dense`]'s value when that is > 1 (every grid sample over a limit lies in an
/// interval the bound cannot clear, so it is evaluated, and the largest of them is the dense
/// peak); otherwise some value ≤ 1 (the largest ratio among the samples it evaluated, 0 if
/// none). So the millisecond check's verdict and its rescaling are bit for bit those of
/// sampling every millisecond.
///
/// The bound ([`interval_within`]): on an interval of half-width h around s_c, each
/// component of v, a, j is within its Taylor polynomial's value at s_c ± Σ |q_m| m!/(m−d)! h^(m−d)
/// (exact for a polynomial); speed, acceleration, jerk and thrust are bounded by the norms of
/// the componentwise maxima, the tilt by the largest horizontal over the smallest vertical
/// component, the body rate by |j|max / |a + g e3|min, the thrust floor by g + min(0, a_z) —
/// every limit is then checked at u = 1 exactly as [`Extremes::scale`] ≤ 1 means it. Where no
/// limit is near (cruise, hover, gentle legs) a whole piece clears in a few bounds; near an
/// active limit the intervals halve down to a few samples.
pub fn dense_excess(traj: &Trajectory, limits: &KinematicLimits, speeds: Option<&[f64]>) -> f64 {
    let mut r: f64 = 0.0;
    let tan = limits.tilt_tan();
    let mut stack = Vec::with_capacity(64);
    for (i, seg) in traj.segments().iter().enumerate() {
        let mut lim = *limits;
        if let Some(s) = speeds {
            lim.max_speed = s[i];
        }
        let n = dense_count(seg.duration());
        if let Some(peak) = uncleared_peak(seg, &lim, tan, n, n, 1.0, &mut stack) {
            r = r.max(peak);
        }
    }
    r
}

/// A lower bound of [`peak_ratio_dense`] for `traj`: the largest limit ratio among the middle
/// millisecond sample of each piece (each is one of [`peak_ratio_dense`]'s own samples, so
/// this never exceeds it). The seed of [`peak_ratio_above`]; 0 for a trajectory at rest.
pub fn peak_ratio_seed(traj: &Trajectory, limits: &KinematicLimits) -> f64 {
    let tan = limits.tilt_tan();
    let mut r: f64 = 0.0;
    for seg in traj.segments() {
        let n = dense_count(seg.duration());
        let tau = seg.duration() * ((n / 2) as f64 / n as f64);
        let [v, a, j] = seg.eval_vaj(tau);
        let mut e = Extremes::EMPTY;
        e.add(limits, tan, &v, &a, &j);
        r = r.max(e.scale(limits, tan));
    }
    r
}

/// max([`peak_ratio_dense`]`(traj, limits, None)`, `known`), bit for bit, evaluating only the
/// millisecond samples that could exceed the running maximum (`known` ≥ 0, typically
/// [`peak_ratio_seed`] of a whole team, so that low vehicles are cleared in a few bounds).
///
/// Why it is exact: let R be the dense peak, reached by limit l* at sample s* of piece i*
/// (the dense peak of a piece is [`Extremes::scale`] of its samples' extremes; every limit's
/// term is a monotone function of one raw extreme, so it is the largest per-sample scale, and
/// s* has scale exactly R). Pieces are scanned in order with the margin m = the largest ratio
/// found so far (≥ `known`, > 0; never above R when `known` ≤ R). A run of samples is skipped
/// only when the certified bound [`interval_within`] shows every point of its interval at scale
/// ≤ m (with [`BOUND_SLACK`] below it, so rounding cannot clear a sample at m). If R > m when
/// piece i* is scanned, s* is not skipped, so the extremes of the evaluated samples of i*
/// contain s*'s, and their scale is R (no evaluated sample exceeds the piece's extremes, and
/// the same operations on the same extreme give the same float); otherwise R = m was found
/// earlier (or R ≤ `known`). Either way the result is max(R, `known`). A margin of 0 cannot
/// use the bound (its thrust terms divide by m²): then every sample is evaluated.
pub fn peak_ratio_above(traj: &Trajectory, limits: &KinematicLimits, known: f64) -> f64 {
    let tan = limits.tilt_tan();
    let mut r = known.max(peak_ratio_seed(traj, limits));
    let mut stack = Vec::with_capacity(64);
    for seg in traj.segments() {
        let n = dense_count(seg.duration());
        if r > 0.0 && r.is_finite() {
            if let Some(peak) = uncleared_peak(seg, limits, tan, n, n, r, &mut stack) {
                r = r.max(peak);
            }
        } else if r == 0.0 {
            let mut e = Extremes::EMPTY;
            for k in 0..=n {
                let tau = seg.duration() * (k as f64 / n as f64);
                let [v, a, j] = seg.eval_vaj(tau);
                e.add(limits, tan, &v, &a, &j);
            }
            r = r.max(e.scale(limits, tan));
        } else {
            // Infinite (a sample with no thrust) or NaN: nothing exceeds it.
            break;
        }
    }
    r
}

/// Grid intervals at most this many samples wide are evaluated sample by sample when their
/// bound fails (a bound costs about what a few samples do).
const SAMPLE_LEAF: usize = 4;

/// The peak limit ratio ([`Extremes::scale`]) of the samples `k / n` (k = 0..=n) of `seg` that
/// a certified bound at `margin` ([`interval_within`]) cannot clear, or `None` when it clears
/// them all. Intervals start `chunk` samples wide, in order, and halve down to
/// [`SAMPLE_LEAF`]. The one refinement of the millisecond check ([`dense_excess`]) and the
/// descent's coarse test ([`window_ratio`]).
fn uncleared_peak(
    seg: &super::Segment,
    lim: &KinematicLimits,
    tan: f64,
    n: usize,
    chunk: usize,
    margin: f64,
    stack: &mut Vec<(usize, usize)>,
) -> Option<f64> {
    let mut e = Extremes::EMPTY;
    let mut any = false;
    let chunk = chunk.max(1);
    stack.clear();
    stack.extend(
        (0..n.max(1))
            .step_by(chunk)
            .rev()
            .map(|k| (k, (k + chunk).min(n))),
    );
    while let Some((k0, k1)) = stack.pop() {
        let (s0, s1) = (k0 as f64 / n as f64, k1 as f64 / n as f64);
        if interval_within(seg, lim, tan, s0, s1, margin) {
            continue;
        }
        if k1 - k0 <= SAMPLE_LEAF {
            for k in k0..=k1 {
                let tau = seg.duration() * (k as f64 / n as f64);
                let [v, a, j] = seg.eval_vaj(tau);
                e.add(lim, tan, &v, &a, &j);
            }
            any = true;
        } else {
            let mid = (k0 + k1) / 2;
            stack.push((mid, k1));
            stack.push((k0, mid));
        }
    }
    any.then(|| e.scale(lim, tan))
}
/// Relative slack a bound keeps below each limit, so rounding in the bound (and the last ulp
/// between a grid sample's time and the interval's end) cannot clear a sample at the limit.
const BOUND_SLACK: f64 = 1.0 - 1e-9;

/// Whether every point of `seg` at normalised times s ∈ [s0, s1] has a
/// [`KinematicLimits::required_scale`] ≤ `lam` (1: within `lim`; the certified bound of
/// [`dense_excess`]); `false` means "not shown", not "violated". Each limit's scale is a root
/// of one raw quantity, so "scale ≤ λ" is that quantity against the limit times λ, λ², λ³
/// (speed; acceleration and tilt; jerk and body rate), and the thrust ceiling and floor at
/// the acceleration a/λ².
fn interval_within(
    seg: &super::Segment,
    lim: &KinematicLimits,
    tan: f64,
    s0: f64,
    s1: f64,
    lam: f64,
) -> bool {
    let c = seg.normalized_coefficients();
    let deg = c.len() - 1;
    let sc = 0.5 * (s0 + s1);
    let h = 0.5 * (s1 - s0);
    // Taylor coefficients at s_c: q_m = Σ_{k ≥ m} C(k, m) c_k s_c^(k − m).
    let mut q = [Vector3::zeros(); 8];
    // (q_0, the position, is not needed.)
    for (m, qm) in q.iter_mut().enumerate().take(deg + 1).skip(1) {
        let mut acc = Vector3::zeros();
        for k in (m..=deg).rev() {
            acc = acc * sc + c[k] * BINOM[k][m];
        }
        *qm = acc;
    }
    // Derivative d at s_c (centre) and its deviation bound over |δ| ≤ h, in s units.
    let deriv = |d: usize| -> (Vector3<f64>, Vector3<f64>) {
        let centre = q[d] * FALLING[d][d];
        let mut rad = Vector3::zeros();
        let mut hp = h;
        for m in d + 1..=deg {
            rad += q[m].abs() * (FALLING[m][d] * hp);
            hp *= h;
        }
        (centre, rad)
    };
    let k = seg.inv_duration;
    let g = GRAVITY;
    let (l2, l3) = (lam * lam, lam * lam * lam);
    let (vc, vr) = deriv(1);
    let vmax = (vc.abs() + vr) * k;
    if vmax.norm() > lim.max_speed * lam * BOUND_SLACK {
        return false;
    }
    let (ac, ar) = deriv(2);
    let (ac, ar) = (ac * (k * k), ar * (k * k));
    let amax = ac.abs() + ar;
    if amax.norm() > lim.max_accel * l2 * BOUND_SLACK {
        return false;
    }
    let (jc, jr) = deriv(3);
    let jmax = ((jc.abs() + jr) * (k * k * k)).norm();
    if let Some(jl) = lim.max_jerk {
        if jmax > jl * l3 * BOUND_SLACK {
            return false;
        }
    }
    let up = Vector3::new(0.0, 0.0, g);
    if let Some(th) = lim.thrust {
        // |a/λ² + g e3| ≤ L over the box.
        let (lo, hi) = ((ac - ar) / l2 + up, (ac + ar) / l2 + up);
        if lo.abs().sup(&hi.abs()).norm() > th.max_specific_thrust() * BOUND_SLACK {
            return false;
        }
    }
    if let Some(att) = lim.attitude {
        // The specific thrust f = a + g e3 over the interval: within [lo, hi] componentwise.
        let (lo, hi) = (ac - ar + up, ac + ar + up);
        let fmax = lo.abs().sup(&hi.abs());
        // Tilt: |a_h| − tan θ a_z ≤ λ² g tan θ.
        let ah = (fmax.x * fmax.x + fmax.y * fmax.y).sqrt();
        let az_lo = lo.z - g;
        if ah - tan * az_lo > l2 * g * tan * BOUND_SLACK {
            return false;
        }
        // Thrust floor at every u ∈ (0, 1/λ²]: |u a + g e3| ≥ g + u a_z ≥ g + min(0, a_z)/λ².
        if g + az_lo.min(0.0) / l2 < att.min_specific_thrust / BOUND_SLACK {
            return false;
        }
        // Body rate |j_⊥| / |f| ≤ |j| / |f|min, |f|min the box's distance from the origin.
        let gap = |l: f64, u: f64| {
            if l > 0.0 {
                l
            } else if u < 0.0 {
                -u
            } else {
                0.0
            }
        };
        let fmin = Vector3::new(gap(lo.x, hi.x), gap(lo.y, hi.y), gap(lo.z, hi.z)).norm();
        if fmin <= 0.0 || fmin.is_nan() || jmax > att.max_body_rate * l3 * fmin * BOUND_SLACK {
            return false;
        }
    }
    true
}

/// Binomial coefficients C(k, m), k, m ≤ 7.
const BINOM: [[f64; 8]; 8] = {
    let mut b = [[0.0; 8]; 8];
    let mut k = 0;
    while k < 8 {
        b[k][0] = 1.0;
        let mut m = 1;
        while m <= k {
            b[k][m] = b[k - 1][m - 1] + if m < k { b[k - 1][m] } else { 0.0 };
            m += 1;
        }
        k += 1;
    }
    b
};

/// Falling factorials m!/(m − d)!, m, d ≤ 7 (0 for d > m).
const FALLING: [[f64; 8]; 8] = {
    let mut f = [[0.0; 8]; 8];
    let mut m = 0;
    while m < 8 {
        f[m][0] = 1.0;
        let mut d = 1;
        while d <= m {
            f[m][d] = f[m][d - 1] * (m + 1 - d) as f64;
            d += 1;
        }
        m += 1;
    }
    f
};

/// Segments on each side of a shortened one that the descent checks.
pub const DESCENT_WINDOW: usize = 3;

/// The runs [`window_ratio`] starts from.
const WINDOW_CHUNK: usize = RETIME_SAMPLES_PER_SEGMENT / 4;

/// Whether the segments in `range` are within the limits at their coarse samples (the
/// descent's test, `≤ 1`): the largest sampled ratio (with [`RETIME_MARGIN`]) when it is over,
/// else some value ≤ 1 (the largest among the samples a certified bound did not clear).
fn window_ratio(
    traj: &Trajectory,
    limits: &KinematicLimits,
    speeds: Option<&[f64]>,
    range: std::ops::Range<usize>,
) -> f64 {
    let n = RETIME_SAMPLES_PER_SEGMENT;
    let tan = limits.tilt_tan();
    let mut r: f64 = 0.0;
    let mut stack = Vec::with_capacity(16);
    // The shortened segment (the middle of the window) first, then outwards: a trial that
    // fails mostly fails there, and the verdict is the same in any order.
    let mid = (range.start + range.end) / 2;
    let order = (0..range.len()).map(|d| {
        if d % 2 == 0 {
            mid + d / 2
        } else {
            mid - d.div_ceil(2)
        }
    });
    for i in order.filter(|i| range.contains(i)) {
        let seg = &traj.segments()[i];
        let mut lim = *limits;
        if let Some(s) = speeds {
            lim.max_speed = s[i];
        }
        // Only the verdict (within the margin or not) matters: runs of samples whose whole
        // interval is certified within the margin are skipped (see [`dense_excess`]). A whole
        // piece is rarely clear of its own active limit: start from quarters.
        if let Some(peak) =
            uncleared_peak(seg, &lim, tan, n, WINDOW_CHUNK, RETIME_MARGIN, &mut stack)
        {
            r = r.max(peak);
        }
        if r > RETIME_MARGIN {
            // Over on this segment: the trial fails whatever the others say.
            return r / RETIME_MARGIN;
        }
    }
    r / RETIME_MARGIN
}

/// Neighbours a stretch spreads to (each one [`STRETCH_SPREAD`] of the previous in log scale).
const STRETCH_RADIUS: usize = 3;
/// Decay of a stretch per neighbour, in log scale.
const STRETCH_SPREAD: f64 = 0.5;

/// Zoned retiming's local step: with short knots around a zone boundary, a single stretched
/// segment changes its neighbours' durations *ratio*, which is what shapes a minimum-jerk spline,
/// and the peaks move instead of shrinking. So a stretch spreads to the neighbours (decaying in
/// log scale), and a segment shrinks only as much as the least-shrinking of its neighbourhood:
/// the update is locally close to a uniform time scaling, which scales v, a, j exactly.
fn smooth_stretch(ratios: &mut [f64]) {
    let n = ratios.len();
    let logs: Vec<f64> = ratios.iter().map(|r| r.clamp(0.8, 2.0).ln()).collect();
    for (i, r) in ratios.iter_mut().enumerate() {
        let (a, b) = (
            i.saturating_sub(STRETCH_RADIUS),
            (i + STRETCH_RADIUS).min(n - 1),
        );
        let mut stretch: f64 = 0.0;
        let mut shrink = f64::NEG_INFINITY;
        for (j, &l) in logs.iter().enumerate().take(b + 1).skip(a) {
            let w = STRETCH_SPREAD.powi(i.abs_diff(j) as i32);
            stretch = stretch.max(l * w);
            shrink = shrink.max(l);
        }
        *r = if stretch > 0.0 { stretch } else { shrink }.exp();
    }
}

/// One finite, positive speed per segment.
pub(crate) fn validate_speeds(speeds: &[f64], segments: usize) -> Result<(), TrajectoryError> {
    if speeds.len() != segments {
        return Err(TrajectoryError::InvalidOption {
            name: "zone_speed",
            reason: format!(
                "{segments} segments need {segments} speeds, got {}",
                speeds.len()
            ),
        });
    }
    if let Some((i, v)) = speeds
        .iter()
        .enumerate()
        .find(|(_, v)| !(v.is_finite() && **v > 0.0))
    {
        return Err(TrajectoryError::InvalidOption {
            name: "zone_speed",
            reason: format!("speed {i} must be finite and > 0, got {v}"),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_rule() {
        // 8 segments: 0..3 and 5..8 at 0.7 m/s; segments 3, 4 by distance.
        let d = [0.5, 0.5, 0.5, 0.2, 0.3, 0.5, 0.5, 0.5];
        let mut w = vec![Vector3::zeros()];
        for di in d {
            let last = *w.last().unwrap();
            w.push(last + Vector3::new(di, 0.0, 0.0));
        }
        let t = seed_durations(&w);
        let expect = [0.5 / 0.7, 0.5 / 0.7, 0.5 / 0.7, 0.2 / 0.8, 0.3 / 0.9];
        for (a, b) in t.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!((t[5] - 0.5 / 0.7).abs() < 1e-12);
    }

    #[test]
    fn trapezoid_zoned_caps_the_junction_at_the_slower_zone() {
        let w: Vec<_> = (0..=4).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        let uniform = trapezoid_durations(&w, 1.3, 2.0);
        assert_eq!(trapezoid_durations_zoned(&w, &[1.3; 4], 2.0), uniform);
        // 1 m at 0.5 m/s between fast segments: at least 2 s, and the fast neighbours are slower
        // than in the uniform profile (they ramp down to 0.5 m/s).
        let z = trapezoid_durations_zoned(&w, &[1.3, 1.3, 0.5, 1.3], 2.0);
        assert!((z[2] - 2.0).abs() < 1e-12, "{z:?}");
        assert!(z[1] > uniform[1] && z[3] > uniform[3]);
        assert_eq!(z[0], uniform[0]);
    }

    #[test]
    fn smooth_stretch_spreads_and_shrinks_only_with_the_neighbourhood() {
        let mut r = vec![0.9, 0.9, 0.9, 0.9, 1.6, 0.9, 0.9, 0.9, 0.9, 0.5];
        smooth_stretch(&mut r);
        assert!((r[4] - 1.6).abs() < 1e-12);
        assert!((r[3] - 1.6f64.sqrt()).abs() < 1e-12 && (r[5] - 1.6f64.sqrt()).abs() < 1e-12);
        assert!(r[1] > 1.0 && r[7] > 1.0); // three neighbours away: 1.6^(1/8)
        assert!((r[0] - 0.9).abs() < 1e-12); // four away: untouched
        assert!((r[9] - 0.9).abs() < 1e-12); // shrinks only as much as its neighbours allow
    }

    /// Issue 11: long legs beside short ones (the hall's and field_6km's routes) made the
    /// balancing passes double the long segments every pass (their knots pinned by the short
    /// neighbours, they loop further out the longer they get) and the global scaling then made
    /// the whole trajectory millions of seconds long. No segment may take longer than a few
    /// times what a rest-to-rest quintic over its length needs at the limits.
    ///
    /// Fails if any segment of the retimed (`limits`) or optimised (lab profile) trajectory
    /// exceeds 4 × (1.875 d / v + √(5.77 d / a)).
    #[test]
    fn no_segment_blows_up_beside_short_neighbours() {
        let lab = crate::flight::prepare::profile_limits(
            &qp_sitl::params::FlightProfile::LAB,
            CRAZYFLIE_THRUST_TO_MASS,
            None,
            None,
        );
        let heuristic = KinematicLimits::crazyflie();
        // A tour of 20 m legs joined by 1–1.5 m jogs, turning at every knot.
        let mut w = vec![Vector3::new(0.0, 0.0, 1.0)];
        for k in 0..6 {
            let l = *w.last().unwrap();
            let (long, jog) = if k % 2 == 0 {
                (Vector3::new(20.0, 0.0, 0.0), Vector3::new(0.3, 1.3, 0.2))
            } else {
                (Vector3::new(-20.0, 0.0, 0.0), Vector3::new(-0.4, 1.0, -0.2))
            };
            w.push(l + long);
            w.push(l + long + jog);
        }
        let bc = BoundaryConditions::rest();
        for (name, limits) in [("limits", heuristic), ("lab", lab)] {
            let t0 = trapezoid_durations(
                &w,
                limits.max_speed,
                limits.max_accel.min(limits.level_accel()),
            );
            let retimed = retime(&w, &t0, &bc, &limits, OPTIMAL_LOCAL_PASSES)
                .unwrap()
                .0;
            let optimal = optimize(&w, &t0, &bc, &limits, None, Objective::Jerk)
                .unwrap()
                .0;
            let accel = limits.max_accel.min(limits.level_accel());
            for (what, traj) in [("retime", &retimed), ("optimize", &optimal)] {
                for (i, (t, d)) in traj.durations().iter().zip(lengths(&w)).enumerate() {
                    let bound = 4.0
                        * (QUINTIC_PEAK_SPEED * d / limits.max_speed)
                            .max((QUINTIC_PEAK_ACCEL * d / accel).sqrt());
                    assert!(
                        *t <= bound,
                        "{name} {what}: segment {i} ({d:.1} m) {t:.1} s > {bound:.1} s"
                    );
                }
            }
        }
    }

    /// The millisecond check with certified bounds between samples gives the same verdict as
    /// sampling every millisecond, and the same ratio whenever a limit is exceeded: on the
    /// tour below, both objectives, the lab and race profiles, time-scaled from well inside
    /// the limits to past them.
    ///
    /// Fails if [`dense_excess`] clears a trajectory that [`peak_ratio_dense`] finds over a
    /// limit, or reports a different excess.
    #[test]
    fn certified_dense_check_agrees_with_sampling_every_millisecond() {
        let mut w = vec![Vector3::new(0.0, 0.0, 1.0)];
        for k in 0..8 {
            let l = *w.last().unwrap();
            let f = k as f64;
            w.push(
                l + Vector3::new(
                    1.0 + 0.7 * (f * 1.3).sin().abs(),
                    0.8 * (f * 0.9).cos(),
                    0.3 * (f * 2.1).sin(),
                ),
            );
        }
        let bc = BoundaryConditions::rest();
        let (mut over, mut coarse_mixed) = (0, 0);
        for (limits, objective) in profiles_and_objectives() {
            let t0 = trapezoid_durations(
                &w,
                limits.max_speed,
                limits.max_accel.min(limits.level_accel()),
            );
            let base = optimize(&w, &t0, &bc, &limits, None, objective).unwrap().0;
            for scale in [1.5, 1.0, 0.999, 0.99, 0.97, 0.9, 0.7] {
                let t: Vec<f64> = base.durations().iter().map(|x| x * scale).collect();
                let traj = Trajectory::solve(&w, &t, &bc, objective).unwrap();
                let exact = peak_ratio_dense(&traj, &limits, None);
                let fast = dense_excess(&traj, &limits, None);
                // The descent's coarse verdict, certified, against every coarse sample.
                let mut coarse = Vec::new();
                segment_ratios(&traj, &limits, &mut coarse);
                for (i, r) in coarse.iter().enumerate() {
                    let brute = *r <= 1.0;
                    let fast = window_ratio(&traj, &limits, None, i..i + 1) <= 1.0;
                    assert_eq!(fast, brute, "scale {scale} {objective:?} segment {i}");
                    if brute != (scale >= 1.0) {
                        coarse_mixed += 1;
                    }
                }
                if exact > 1.0 {
                    over += 1;
                    assert_eq!(fast, exact, "scale {scale} {objective:?}");
                } else {
                    assert!(
                        fast <= 1.0,
                        "scale {scale} {objective:?}: {fast} vs {exact}"
                    );
                }
            }
        }
        assert!(over >= 8, "{over}");
        assert!(coarse_mixed > 0);
    }

    /// [`peak_ratio_above`] is max([`peak_ratio_dense`], known) bit for bit, whatever is
    /// known: below the peak (the bound skips less), at it, above it, and nothing (0).
    #[test]
    fn certified_peak_is_the_dense_peak_bit_for_bit() {
        let mut w = vec![Vector3::new(0.0, 0.0, 1.0)];
        for k in 0..8 {
            let l = *w.last().unwrap();
            let f = k as f64;
            w.push(l + Vector3::new(0.4 + 0.3 * (f * 1.3).sin(), 0.35 * (f * 0.9).cos(), 0.2));
        }
        let bc = BoundaryConditions::rest();
        for (limits, objective) in profiles_and_objectives() {
            for step in [0.05, 0.34, 1.0, 3.0] {
                let t = vec![step; w.len() - 1];
                let traj = Trajectory::solve(&w, &t, &bc, objective).unwrap();
                let dense = peak_ratio_dense(&traj, &limits, None);
                let seed = peak_ratio_seed(&traj, &limits);
                assert!(seed <= dense && seed > 0.0);
                for known in [0.0, seed, 0.5 * dense, dense, 2.0 * dense] {
                    assert_eq!(
                        peak_ratio_above(&traj, &limits, known),
                        dense.max(known),
                        "{objective:?} step {step} known {known}"
                    );
                }
            }
        }
    }

    /// The CrazyFlie's lab and race limits, each under both objectives.
    fn profiles_and_objectives() -> Vec<(KinematicLimits, Objective)> {
        let mut out = Vec::new();
        for profile in [
            qp_sitl::params::FlightProfile::LAB,
            qp_sitl::params::FlightProfile::RACE,
        ] {
            let limits = crate::flight::prepare::profile_limits(
                &profile,
                CRAZYFLIE_THRUST_TO_MASS,
                None,
                None,
            );
            for objective in [Objective::Jerk, Objective::Snap] {
                out.push((limits, objective));
            }
        }
        out
    }

    #[test]
    fn trapezoid_long_straight() {
        let w = [Vector3::zeros(), Vector3::new(10.0, 0.0, 0.0)];
        let t = trapezoid_durations(&w, 1.0, 1.0);
        // 1 s up, 1 s down (1 m), 9 m cruise.
        assert!((t[0] - 11.0).abs() < 1e-12);
    }
}
