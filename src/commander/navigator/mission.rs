//! Mission (AUTO.MISSION): mission steps → stages, and the feasibility check a mission passes
//! before it replaces the old one (PX4's MissionFeasibility).
//!
//! Consecutive waypoints — across DO_CHANGE_SPEED, DO_SET_ROI and into a return to launch — are
//! one flight stage; a new stage starts only where the vehicle really stops (takeoff, a hold, a
//! loiter, a delay, a turn on the spot, landing). DO_JUMP is unrolled before building
//! ([`unroll`]): the stages are the mission as it will be flown, every pass of a loop with its
//! own reached events. The heading follows DO_SET_ROI_LOCATION, a waypoint's yaw and
//! CONDITION_YAW through each stage's heading schedule ([`Heading`]).

use super::{Heading, Leg, MapContext, Mark, NavContext, Stage, Start};
use crate::commander::{MissionStep, NavItem};
use nalgebra::Vector3;

/// A mission unrolled through its DO_JUMPs may not fly more items than this.
pub const MAX_UNROLLED: usize = 10_000;

/// The steps flown from index `from` of `mission`, DO_JUMPs followed (PX4's: a jump with repeat
/// count n goes back n times, then is passed). The jump items themselves are not in the result.
pub(in crate::commander) fn unroll(
    mission: &[MissionStep],
    from: usize,
) -> Result<Vec<MissionStep>, String> {
    let mut left: Vec<Option<u16>> = vec![None; mission.len()];
    let mut out = Vec::new();
    let mut pc = from;
    while pc < mission.len() {
        let s = mission[pc];
        if let NavItem::Jump { target, repeat } = s.item {
            let n = left[pc].get_or_insert(repeat);
            if *n > 0 {
                *n -= 1;
                pc = mission
                    .iter()
                    .position(|m| m.seq == target)
                    .ok_or_else(|| {
                        format!(
                            "item {}: DO_JUMP to item {target}, which is not in the mission",
                            s.seq
                        )
                    })?;
            } else {
                pc += 1;
            }
            continue;
        }
        out.push(s);
        if out.len() > MAX_UNROLLED {
            return Err(format!(
                "the mission's DO_JUMPs unroll to more than {MAX_UNROLLED} items"
            ));
        }
        pc += 1;
    }
    Ok(out)
}

impl NavContext<'_> {
    /// The stages of `steps` (unrolled: no DO_JUMP) flown from `start`. Items reached without
    /// flying (a takeoff while airborne, the home slot, a DO_ item at the start) are marked at
    /// the start of the next stage, or at the end of the last.
    pub fn mission(&self, start: &Start, steps: &[MissionStep]) -> Result<Vec<Stage>, String> {
        let mut b = StageBuilder {
            nav: *self,
            stages: Vec::new(),
            pending: Vec::new(),
            pos: start.reference,
            instant_marks: Vec::new(),
            roi: None,
            heading: Heading::Keep,
        };
        let mut airborne = start.airborne;
        let mut speed = self.tuning.max_speed;
        for s in steps {
            match s.item {
                NavItem::Takeoff { z } => {
                    b.flush(0.0)?;
                    if airborne {
                        // Already flying: a takeoff item is reached at once (PX4 does the same).
                        b.instant_marks.push(s.seq);
                        continue;
                    }
                    let mut st = self.climb(start.position, z)?;
                    let end = st.traj.sample(1e9).pos;
                    st.marks.push(Mark::at(s.seq, st.traj.duration(), end));
                    b.pos = end;
                    // Inserted one by one at the front: several waiting items (home slots) are
                    // marked in reverse order here, unlike before a waypoint's climb below.
                    for m in b.instant_marks.drain(..) {
                        st.marks.insert(0, Mark::at(m, 0.0, b.pos));
                    }
                    b.push(st);
                    airborne = true;
                }
                NavItem::Waypoint {
                    pos: p,
                    hold_s,
                    acceptance,
                    yaw,
                } => {
                    b.climb_first(&mut airborne, start, p.z)?;
                    b.leg(Some(s.seq), p, speed, yaw, acceptance);
                    // Over a discovering map too the waypoints of a stage are flown through:
                    // its repairs go through every leg's end still ahead.
                    if hold_s > 0.0 {
                        b.flush(hold_s)?;
                    }
                }
                NavItem::Loiter { pos, time_s, yaw } => {
                    let p = pos.unwrap_or_else(|| b.end());
                    b.climb_first(&mut airborne, start, p.z)?;
                    b.leg(Some(s.seq), p, speed, yaw, None);
                    // Unlimited: the stage never ends; nothing after it is flown (PX4 too).
                    b.flush(time_s.unwrap_or(f64::INFINITY))?;
                    if time_s.is_none() {
                        break;
                    }
                }
                NavItem::Delay { s: wait } => {
                    if !airborne {
                        return Err(format!("item {}: a delay before takeoff", s.seq));
                    }
                    b.flush(0.0)?;
                    let mut st = Stage::stay(b.pos);
                    st.marks.push(Mark {
                        after_hold: true,
                        ..Mark::at(s.seq, 0.0, b.pos)
                    });
                    st.hold_s = wait;
                    b.push(st);
                }
                NavItem::Yaw {
                    yaw,
                    relative,
                    rate,
                } => {
                    if !airborne {
                        return Err(format!("item {}: a turn before takeoff", s.seq));
                    }
                    b.flush(0.0)?;
                    let mut st = Stage::stay(b.pos);
                    st.marks.push(Mark {
                        heading: true,
                        ..Mark::at(s.seq, 0.0, b.pos)
                    });
                    let h = if relative {
                        Heading::Turn(yaw)
                    } else {
                        Heading::Fixed(yaw)
                    };
                    st.headings.push((0.0, h));
                    if let Some(r) = rate {
                        st.yaw_rate = r;
                    }
                    b.stages.push(st);
                    // It keeps the heading it turned to; a region of interest is given up.
                    b.roi = None;
                    b.heading = Heading::Keep;
                }
                NavItem::Home { .. } => b.instant_marks.push(s.seq),
                NavItem::ChangeSpeed { speed: v } => {
                    // Reached where the legs before it end; the legs after it fly at `v`, at
                    // most at the vehicle's limit (PX4 caps it at MPC_XY_VEL_MAX too).
                    speed = v.min(self.tuning.max_speed);
                    b.mark_here(s.seq, speed);
                }
                NavItem::Roi { at } => {
                    b.roi = at;
                    b.heading = at.map_or(Heading::Keep, Heading::Roi);
                    b.mark_here(s.seq, speed);
                }
                NavItem::Jump { .. } => {
                    return Err(format!("item {}: DO_JUMP not unrolled", s.seq));
                }
                NavItem::Land { xy } => {
                    if let Some([x, y]) = xy {
                        if !airborne {
                            return Err(format!("item {}: land before takeoff", s.seq));
                        }
                        let z = b.end().z;
                        b.leg(None, Vector3::new(x, y, z), speed, None, None);
                    }
                    b.flush(0.0)?;
                    let st = self.descend(b.pos, Some(s.seq))?;
                    b.push(st);
                    break;
                }
                NavItem::ReturnToLaunch => {
                    // Home or the nearest rally point, as the RTL mode ([`NavContext::rtl`]).
                    let (to, _) = self.rtl_destination(&b.end());
                    let above_home = self.above_destination(&b.end(), to);
                    b.leg(None, above_home, speed, None, None);
                    b.flush(0.0)?;
                    let st = self.descend(above_home, Some(s.seq))?;
                    b.push(st);
                    break;
                }
            }
        }
        b.flush(0.0)?;
        b.finish()
    }
}

/// Mission items → stages: legs collect in `pending` until the vehicle must stop.
struct StageBuilder<'a> {
    nav: NavContext<'a>,
    stages: Vec<Stage>,
    pending: Vec<Leg>,
    /// Where the last flushed stage ends.
    pos: Vector3<f64>,
    /// Items reached at the start of the next stage (or the end of the last).
    instant_marks: Vec<u16>,
    /// The region of interest set, if any.
    roi: Option<Vector3<f64>>,
    /// The heading of the legs from here on.
    heading: Heading,
}

impl StageBuilder<'_> {
    /// Where the legs so far end.
    fn end(&self) -> Vector3<f64> {
        self.pending.last().map_or(self.pos, |l| l.to)
    }

    /// A leg to `to`; a leg with its own `yaw` flies with it, and the legs after keep it,
    /// unless a region of interest is set (the vehicle faces it again).
    fn leg(
        &mut self,
        seq: Option<u16>,
        to: Vector3<f64>,
        speed: f64,
        yaw: Option<f64>,
        acceptance: Option<f64>,
    ) {
        let heading = match yaw {
            Some(y) => Heading::Fixed(y),
            None => self.heading,
        };
        if yaw.is_some() && self.roi.is_none() {
            self.heading = Heading::Keep;
        }
        self.pending.push(Leg {
            seq,
            to,
            speed,
            heading,
            acceptance,
        });
    }

    /// An item reached where the legs before it end (a DO_ item): a zero-length leg.
    fn mark_here(&mut self, seq: u16, speed: f64) {
        let at = self.end();
        if self.pending.is_empty() {
            // Nothing flown yet in this stage: reached at the start of the next.
            self.instant_marks.push(seq);
            return;
        }
        let heading = self.heading;
        self.pending.push(Leg {
            seq: Some(seq),
            to: at,
            speed,
            heading,
            acceptance: None,
        });
    }

    /// Not flying yet: climb to `z` (at least the default takeoff height) first.
    fn climb_first(&mut self, airborne: &mut bool, start: &Start, z: f64) -> Result<(), String> {
        if *airborne {
            return Ok(());
        }
        let z = z.max(self.nav.default_takeoff_z());
        let mut st = self.nav.climb(start.position, Some(z))?;
        self.pos = st.traj.sample(1e9).pos;
        for m in self.instant_marks.drain(..) {
            st.marks.push(Mark::at(m, 0.0, self.pos));
        }
        self.push(st);
        *airborne = true;
        Ok(())
    }

    /// A stage that flies no legs (a climb, a descent) keeps the heading in force.
    fn push(&mut self, mut st: Stage) {
        if st.headings.is_empty() && self.heading != Heading::Keep {
            st.headings.push((0.0, self.heading));
        }
        self.stages.push(st);
    }

    /// Fly the pending legs as one stage, then hold `hold_s` seconds.
    fn flush(&mut self, hold_s: f64) -> Result<(), String> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let mut st = self.nav.fly(self.pos, &self.pending)?;
        st.hold_s = hold_s;
        // The item held at the end (a waypoint's hold, a loiter) is reached when it is over.
        let last = self.pending.last().and_then(|l| l.seq);
        if let (true, Some(seq), Some(m)) = (hold_s > 0.0, last, st.marks.last_mut()) {
            if m.seq == seq {
                m.after_hold = true;
            }
        }
        for (i, m) in self.instant_marks.drain(..).enumerate() {
            st.marks.insert(i, Mark::at(m, 0.0, self.pos));
        }
        self.pos = self.end();
        self.pending.clear();
        self.stages.push(st);
        Ok(())
    }

    /// The stages, with the items still waiting marked at the end of the last one.
    fn finish(self) -> Result<Vec<Stage>, String> {
        let StageBuilder {
            mut stages,
            pos,
            mut instant_marks,
            ..
        } = self;
        if let Some(last) = stages.last_mut() {
            let end = last.traj.duration();
            for m in instant_marks.drain(..) {
                last.marks.push(Mark::at(m, end, pos));
            }
        }
        // Marks of items folded into a later stage keep their order.
        for st in &mut stages {
            st.marks.sort_by(|a, b| a.t.total_cmp(&b.t));
        }
        if stages.is_empty() {
            return Err("nothing to fly".into());
        }
        Ok(stages)
    }
}

/// Validate a mission against the map: every waypoint inside the bounds with the planner's
/// clearance, takeoff altitudes inside the bounds, speeds positive, times finite, every jump to
/// an item of the mission, and the whole unrolled within [`MAX_UNROLLED`].
pub(in crate::commander) fn check_mission(
    map: &MapContext,
    steps: &[MissionStep],
) -> Result<(), String> {
    let infl = map.inflation();
    let clear = |seq: u16, pos: &Vector3<f64>| -> Result<(), String> {
        if !pos.iter().all(|x| x.is_finite()) {
            return Err(format!("item {seq}: not finite"));
        }
        let c = map.world().clearance(pos);
        if c < infl {
            return Err(format!(
                "item {}: [{:.2}, {:.2}, {:.2}] has clearance {:.2} m < {:.2} m \
                 (inside a block, too close to one or outside the bounds)",
                seq, pos.x, pos.y, pos.z, c, infl
            ));
        }
        Ok(())
    };
    let time = |seq: u16, t: f64| -> Result<(), String> {
        if t.is_finite() && t >= 0.0 {
            Ok(())
        } else {
            Err(format!("item {seq}: bad time {t} s"))
        }
    };
    for s in steps {
        match s.item {
            NavItem::Waypoint {
                pos,
                hold_s,
                acceptance,
                yaw,
            } => {
                clear(s.seq, &pos)?;
                time(s.seq, hold_s)?;
                if acceptance.is_some_and(|a| !(a.is_finite() && a > 0.0))
                    || yaw.is_some_and(|y| !y.is_finite())
                {
                    return Err(format!("item {}: bad acceptance radius or yaw", s.seq));
                }
            }
            NavItem::Loiter { pos, time_s, yaw } => {
                if let Some(p) = pos {
                    clear(s.seq, &p)?;
                }
                if let Some(t) = time_s {
                    time(s.seq, t)?;
                }
                if yaw.is_some_and(|y| !y.is_finite()) {
                    return Err(format!("item {}: bad yaw", s.seq));
                }
            }
            NavItem::Delay { s: t } => time(s.seq, t)?,
            NavItem::Takeoff { z: Some(z) } => {
                let b = &map.world().bounds;
                if !(z.is_finite() && z > b.min.z + infl && z < b.max.z - infl) {
                    return Err(format!("item {}: takeoff altitude out of bounds", s.seq));
                }
            }
            NavItem::ChangeSpeed { speed } if !(speed.is_finite() && speed > 0.0) => {
                return Err(format!("item {}: bad speed {speed}", s.seq));
            }
            NavItem::Roi { at: Some(p) } if !p.iter().all(|x| x.is_finite()) => {
                return Err(format!("item {}: region of interest not finite", s.seq));
            }
            NavItem::Yaw { yaw, rate, .. }
                if !yaw.is_finite() || rate.is_some_and(|r| !(r.is_finite() && r > 0.0)) =>
            {
                return Err(format!("item {}: bad heading or turn rate", s.seq));
            }
            _ => {}
        }
    }
    unroll(steps, 0)?;
    Ok(())
}
