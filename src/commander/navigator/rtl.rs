//! Return to launch (AUTO.RTL): a planned flight to above the destination (home, or the
//! nearest rally point the commander chose), then land there.

use super::{NavContext, Stage};
use nalgebra::Vector3;

impl NavContext<'_> {
    /// From the reference at `p`: fly to above `to` (home or a rally point;
    /// [`NavContext::above_destination`]), then land there.
    pub fn rtl(&self, p: Vector3<f64>, to: Vector3<f64>) -> Result<Vec<Stage>, String> {
        let above = self.above_destination(&p, to);
        let fly = self.fly(p, &self.leg(above))?;
        let land = self.descend(above, None)?;
        Ok(vec![fly, land])
    }

    /// Where a return from `p` to `to` (home or a rally point) flies before it lands: above
    /// `to` at the current height, or at the takeoff height when `p` is lower than the
    /// planner's inflation above the surface below it. Above a rally point whose column is not
    /// clear at that height (a block over it), the rally point itself. The one rule of the RTL
    /// mode and a mission's RETURN_TO_LAUNCH item.
    pub fn above_destination(&self, p: &Vector3<f64>, to: Vector3<f64>) -> Vector3<f64> {
        let z = if p.z > self.map.surface_below(p) + self.map.inflation() {
            p.z
        } else {
            self.default_takeoff_z()
        };
        let above = Vector3::new(to.x, to.y, z);
        if to != self.home && self.map.world().clearance(&above) < self.map.inflation() {
            to
        } else {
            above
        }
    }
}
