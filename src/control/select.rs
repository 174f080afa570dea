//! Choosing the position controller: [`ControllerKind`] (the names `--controller` and
//! `QP_CTRL` take) and [`Controller`], the one type the flight loop, the step test and the
//! commander drive, whichever controller it is.

use super::{
    indi, mellinger, pid, ControlLimits, ControlOutput, Gains, PositionController, VehicleBelief,
};
use crate::trajectory::FlatOutput;
use qp_sitl::controller_gains::ControllerGains;
use qp_wire::state::ImuReading;
use qp_wire::VehicleState;
use serde::{Deserialize, Serialize};

/// Which position controller flies (`--controller`, GCS `QP_CTRL` = its index in [`Self::ALL`]).
/// (No clap here: this is a pure layer; the command line parses it with [`std::str::FromStr`].)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// Geometric SE(3) with integral (Lee et al.): the default.
    #[default]
    Se3,
    /// Cascaded PID (PX4 mc_pos_control, CrazyFlie position_controller_pid).
    Pid,
    /// Mellinger & Kumar 2011 (CrazyFlie controller_mellinger).
    Mellinger,
    /// Incremental nonlinear dynamic inversion on acceleration, from the IMU.
    Indi,
}

impl ControllerKind {
    /// Every controller, in `QP_CTRL` order.
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::Se3,
        ControllerKind::Pid,
        ControllerKind::Mellinger,
        ControllerKind::Indi,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Se3 => "se3",
            ControllerKind::Pid => "pid",
            ControllerKind::Mellinger => "mellinger",
            ControllerKind::Indi => "indi",
        }
    }

    /// The `QP_CTRL` value.
    pub fn index(self) -> usize {
        Self::ALL.iter().position(|k| *k == self).expect("in ALL")
    }

    pub fn from_index(i: usize) -> Option<Self> {
        Self::ALL.get(i).copied()
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let known: Vec<_> = Self::ALL.iter().map(|k| k.name()).collect();
                format!("unknown controller {s:?} (known: {})", known.join(", "))
            })
    }
}

/// One position controller of any kind: the flight loop, the commander and the step test
/// drive it through the same calls.
#[derive(Debug, Clone)]
pub enum Controller {
    Se3(PositionController),
    Pid(pid::PidController),
    Mellinger(mellinger::MellingerController),
    Indi(indi::IndiController),
}

impl Controller {
    /// A `kind` controller: SE(3) with `se3` gains, the others with the vehicle file's.
    pub fn new(
        kind: ControllerKind,
        se3: Gains,
        file: &ControllerGains,
        belief: VehicleBelief,
    ) -> Self {
        match kind {
            ControllerKind::Se3 => Controller::Se3(PositionController::new(se3, belief)),
            ControllerKind::Pid => Controller::Pid(pid::PidController::new(file.pid, belief)),
            ControllerKind::Mellinger => {
                Controller::Mellinger(mellinger::MellingerController::new(file.mellinger, belief))
            }
            ControllerKind::Indi => Controller::Indi(indi::IndiController::new(file.indi, belief)),
        }
    }

    pub fn kind(&self) -> ControllerKind {
        match self {
            Controller::Se3(_) => ControllerKind::Se3,
            Controller::Pid(_) => ControllerKind::Pid,
            Controller::Mellinger(_) => ControllerKind::Mellinger,
            Controller::Indi(_) => ControllerKind::Indi,
        }
    }

    /// The attitude/thrust setpoint for `state` tracking `reference`; `dt` is the time since
    /// the previous call.
    pub fn update(
        &mut self,
        state: &VehicleState,
        reference: &FlatOutput,
        dt: f64,
    ) -> ControlOutput {
        match self {
            Controller::Se3(c) => c.update(state, reference, dt),
            Controller::Pid(c) => c.update(state, reference, dt),
            Controller::Mellinger(c) => c.update(state, reference, dt),
            Controller::Indi(c) => c.update(state, reference, dt),
        }
    }

    /// The vehicle's latest IMU report, before [`Self::update`] (only INDI uses it).
    pub fn observe_imu(&mut self, imu: &ImuReading) {
        if let Controller::Indi(c) = self {
            c.observe_imu(imu);
        }
    }

    /// Forget integrators and filters (e.g. on a mode change).
    pub fn reset(&mut self) {
        match self {
            Controller::Se3(c) => c.reset(),
            Controller::Pid(c) => c.reset(),
            Controller::Mellinger(c) => c.reset(),
            Controller::Indi(c) => c.reset(),
        }
    }

    pub fn belief(&self) -> &VehicleBelief {
        match self {
            Controller::Se3(c) => &c.belief,
            Controller::Pid(c) => &c.belief,
            Controller::Mellinger(c) => &c.belief,
            Controller::Indi(c) => &c.belief,
        }
    }

    pub fn limits_mut(&mut self) -> &mut ControlLimits {
        match self {
            Controller::Se3(c) => &mut c.limits,
            Controller::Pid(c) => &mut c.limits,
            Controller::Mellinger(c) => &mut c.limits,
            Controller::Indi(c) => &mut c.limits,
        }
    }

    /// The SE(3) gains, when this is the SE(3) controller.
    pub fn se3_gains(&self) -> Option<&Gains> {
        match self {
            Controller::Se3(c) => Some(&c.gains),
            _ => None,
        }
    }

    /// New SE(3) gains (ignored by the other controllers, whose gains are the vehicle file's).
    pub fn set_se3_gains(&mut self, gains: Gains) {
        if let Controller::Se3(c) = self {
            c.gains = gains;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support;
    use super::*;
    use nalgebra::Vector3;
    use qp_wire::units::GRAVITY;

    #[test]
    fn names_round_trip_and_unknown_is_an_error() {
        for (i, k) in ControllerKind::ALL.into_iter().enumerate() {
            assert_eq!(k.to_string().parse::<ControllerKind>(), Ok(k));
            assert_eq!(k.index(), i);
            assert_eq!(ControllerKind::from_index(i), Some(k));
        }
        let e = "lqr".parse::<ControllerKind>().unwrap_err();
        assert!(e.contains("se3, pid, mellinger, indi"), "{e}");
        assert_eq!(ControllerKind::from_index(4), None);
    }

    #[test]
    fn every_kind_builds_and_hovers_level() {
        let file = ControllerGains::default();
        for k in ControllerKind::ALL {
            let mut c = Controller::new(k, Gains::tuned(), &file, test_support::belief());
            assert_eq!(c.kind(), k);
            let s = VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0));
            let out = c.update(&s, &test_support::hold(s.position), 0.01);
            assert!(
                (out.thrust.0 - 0.03 * GRAVITY).abs() < 1e-12,
                "{k}: {}",
                out.thrust.0
            );
            assert!(out.target.attitude.unwrap().angle() < 1e-12, "{k}");
        }
    }
}
