//! Return to launch (AUTO.RTL): a planned flight to above the destination (home, or the
//! nearest rally point the commander chose), then land there.

use super::{NavContext, Stage};
use nalgebra::Vector3;

impl NavContext<'_> {
    /// From the reference at `p`: fly to above `to` (home or a rally point) at the current
    /// height (or the takeoff height, when lower than the planner's inflation above the
    /// surface), then land there. Above a rally point whose column is not clear at that height
    /// (a block over it), the vehicle flies to the rally point itself, then lands.
    pub fn rtl(&self, p: Vector3<f64>, to: Vector3<f64>) -> Result<Vec<Stage>, String> {
        let z = if p.z > self.map.surface_below(&p) + self.map.inflation() {
            p.z
        } else {
            self.default_takeoff_z()
        };
        let mut above = Vector3::new(to.x, to.y, z);
        if to != self.home && self.map.world().clearance(&above) < self.map.inflation() {
            above = to;
        }
        let fly = self.fly(p, &self.leg(above))?;
        let land = self.descend(above, None)?;
        Ok(vec![fly, land])
    }
}
