//! Mission (AUTO.MISSION): mission steps → stages, and the feasibility check a mission passes
//! before it replaces the old one (PX4's MissionFeasibility).
//!
//! Consecutive waypoints — across DO_CHANGE_SPEED and into a return to launch — are one flight
//! stage; a new stage starts only where the vehicle really stops (takeoff, a hold, landing).

use super::{Leg, MapContext, NavContext, Stage, Start};
use crate::commander::{MissionStep, NavItem};
use nalgebra::Vector3;

impl NavContext<'_> {
    /// The stages of `steps` flown from `start`. Items reached without flying (a takeoff while
    /// airborne, the home slot) are marked at the start of the next stage, or at the end of the
    /// last.
    pub fn mission(&self, start: &Start, steps: &[MissionStep]) -> Result<Vec<Stage>, String> {
        let mut b = StageBuilder {
            nav: *self,
            stages: Vec::new(),
            pending: Vec::new(),
            pos: start.reference,
            instant_marks: Vec::new(),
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
                    st.marks
                        .push((s.seq, st.traj.duration(), st.traj.sample(1e9).pos));
                    b.pos = st.traj.sample(1e9).pos;
                    // Inserted one by one at the front: several waiting items (home slots) are
                    // marked in reverse order here, unlike before a waypoint's climb below.
                    for m in b.instant_marks.drain(..) {
                        st.marks.insert(0, (m, 0.0, b.pos));
                    }
                    b.stages.push(st);
                    airborne = true;
                }
                NavItem::Waypoint { pos: p, hold_s } => {
                    if !airborne {
                        // No takeoff item: climb to the waypoint's height first.
                        let z = p.z.max(self.default_takeoff_z());
                        let mut st = self.climb(start.position, Some(z))?;
                        b.pos = st.traj.sample(1e9).pos;
                        for m in b.instant_marks.drain(..) {
                            st.marks.push((m, 0.0, b.pos));
                        }
                        b.stages.push(st);
                        airborne = true;
                    }
                    b.pending.push(Leg {
                        seq: Some(s.seq),
                        to: p,
                        speed,
                    });
                    if hold_s > 0.0 {
                        b.flush(hold_s)?;
                    }
                }
                NavItem::Home { .. } => b.instant_marks.push(s.seq),
                NavItem::ChangeSpeed { speed: v } => {
                    // Reached where the legs before it end; the legs after it fly at `v`.
                    speed = v;
                    let at = b.end();
                    b.pending.push(Leg {
                        seq: Some(s.seq),
                        to: at,
                        speed,
                    });
                }
                NavItem::Land { xy } => {
                    if let Some([x, y]) = xy {
                        if !airborne {
                            return Err(format!("item {}: land before takeoff", s.seq));
                        }
                        let z = b.end().z;
                        b.pending.push(Leg {
                            seq: None,
                            to: Vector3::new(x, y, z),
                            speed,
                        });
                    }
                    b.flush(0.0)?;
                    let st = self.descend(b.pos, Some(s.seq))?;
                    b.stages.push(st);
                    break;
                }
                NavItem::ReturnToLaunch => {
                    let z = b.end().z.max(self.home.z + self.map.inflation() + 0.05);
                    let above_home = Vector3::new(self.home.x, self.home.y, z);
                    b.pending.push(Leg {
                        seq: None,
                        to: above_home,
                        speed,
                    });
                    b.flush(0.0)?;
                    b.stages.push(self.descend(above_home, Some(s.seq))?);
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
}

impl StageBuilder<'_> {
    /// Where the legs so far end.
    fn end(&self) -> Vector3<f64> {
        self.pending.last().map_or(self.pos, |l| l.to)
    }

    /// Fly the pending legs as one stage, then hold `hold_s` seconds.
    fn flush(&mut self, hold_s: f64) -> Result<(), String> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let mut st = self.nav.fly(self.pos, &self.pending)?;
        st.hold_s = hold_s;
        for (i, m) in self.instant_marks.drain(..).enumerate() {
            st.marks.insert(i, (m, 0.0, self.pos));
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
                last.marks.push((m, end, pos));
            }
        }
        // Marks of items folded into a later stage keep their order.
        for st in &mut stages {
            st.marks.sort_by(|a, b| a.1.total_cmp(&b.1));
        }
        if stages.is_empty() {
            return Err("nothing to fly".into());
        }
        Ok(stages)
    }
}

/// Validate a mission against the map: every waypoint inside the bounds with the planner's
/// clearance, takeoff altitudes inside the bounds, speeds positive.
pub(in crate::commander) fn check_mission(
    map: &MapContext,
    steps: &[MissionStep],
) -> Result<(), String> {
    let infl = map.inflation();
    for s in steps {
        match s.item {
            NavItem::Waypoint { pos, hold_s } => {
                if !pos.iter().all(|x| x.is_finite()) || !hold_s.is_finite() || hold_s < 0.0 {
                    return Err(format!("item {}: not finite", s.seq));
                }
                let c = map.world().clearance(&pos);
                if c < infl {
                    return Err(format!(
                        "item {}: [{:.2}, {:.2}, {:.2}] has clearance {:.2} m < {:.2} m \
                         (inside a block, too close to one or outside the bounds)",
                        s.seq, pos.x, pos.y, pos.z, c, infl
                    ));
                }
            }
            NavItem::Takeoff { z: Some(z) } => {
                let b = &map.world().bounds;
                if !(z.is_finite() && z > b.min.z + infl && z < b.max.z - infl) {
                    return Err(format!("item {}: takeoff altitude out of bounds", s.seq));
                }
            }
            NavItem::ChangeSpeed { speed } if !(speed.is_finite() && speed > 0.0) => {
                return Err(format!("item {}: bad speed {speed}", s.seq));
            }
            _ => {}
        }
    }
    Ok(())
}
