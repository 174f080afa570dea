//! Land (AUTO.LAND, a mission's LAND item, the end of RTL and of the offboard-loss failsafe): a
//! vertical descent to the surface below — a block top or the floor — ending a little under it
//! so the vehicle really sits down; touchdown is detected by stage following.

use super::{vertical, Mark, NavContext, Stage, StageKind, LAND_UNDERSHOOT};
use nalgebra::Vector3;

impl NavContext<'_> {
    /// A vertical descent from `p` to the surface below it; `seq` is the LAND item it reaches.
    pub fn descend(&self, p: Vector3<f64>, seq: Option<u16>) -> Result<Stage, String> {
        let ground = self.map.surface_below(&p);
        let to = Vector3::new(p.x, p.y, ground - LAND_UNDERSHOOT);
        self.check_vertical(&Vector3::new(p.x, p.y, ground), &p)?;
        let traj = vertical(p, to, self.tuning.land_speed, self.tuning.max_accel)?;
        let end = traj.duration();
        let mut st = Stage::new(StageKind::Descend, traj);
        st.marks.extend(seq.map(|s| Mark::at(s, end, to)));
        Ok(st)
    }
}
