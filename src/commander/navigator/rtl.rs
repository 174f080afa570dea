//! Return to launch (AUTO.RTL): a planned flight to above home, then land there.

use super::{NavContext, Stage};
use nalgebra::Vector3;

impl NavContext<'_> {
    /// From the reference at `p`: fly to above home at the current height (or the takeoff
    /// height, when lower than the planner's inflation above the surface), then land.
    pub fn rtl(&self, p: Vector3<f64>) -> Result<Vec<Stage>, String> {
        let z = if p.z > self.map.surface_below(&p) + self.map.inflation() {
            p.z
        } else {
            self.default_takeoff_z()
        };
        let above_home = Vector3::new(self.home.x, self.home.y, z);
        let fly = self.fly(p, &self.leg(above_home))?;
        let land = self.descend(above_home, None)?;
        Ok(vec![fly, land])
    }
}
