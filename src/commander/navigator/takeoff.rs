//! Takeoff (AUTO.TAKEOFF, and a mission's first climb): a vertical climb from the surface the
//! vehicle stands on, checked against the blocks with the robot radius (the planner's inflation
//! forbids the points next to the floor).

use super::{vertical, NavContext, Stage, StageKind};
use nalgebra::Vector3;

impl NavContext<'_> {
    /// A vertical climb from the vehicle at `position` to `z` (`None`: the default takeoff
    /// altitude, `takeoff_height` above home).
    pub fn climb(&self, position: Vector3<f64>, z: Option<f64>) -> Result<Stage, String> {
        let p0 = position;
        let from = Vector3::new(p0.x, p0.y, p0.z.max(self.map.surface_below(&p0)));
        let z = z.unwrap_or_else(|| self.default_takeoff_z());
        let to = Vector3::new(from.x, from.y, z);
        let b = &self.map.world().bounds;
        if !(z > from.z && z < b.max.z - self.map.mission.robot_radius) {
            return Err(format!("takeoff altitude {z:.2} m is out of range"));
        }
        self.check_vertical(&from, &to)?;
        let traj = vertical(from, to, self.tuning.climb_speed, self.tuning.max_accel)?;
        Ok(Stage::new(StageKind::Climb, traj))
    }
}
