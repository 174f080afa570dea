//! Commands on the vehicle link: arm and disarm by `COMMAND_LONG`, answered by `COMMAND_ACK`.

use super::{addressed_to_sitl, Counters, SITL_COMPONENT, SITL_SYSTEM};
use mavlink::dialects::common as mav;
use mavlink::MavHeader;

/// MAV_CMD_COMPONENT_ARM_DISARM param2 value that forces arming/disarming (PX4/ArduPilot).
pub const ARM_FORCE_MAGIC: f32 = 21196.0;

/// A command the SITL understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VehicleCommand {
    Arm,
    Disarm,
}

/// `COMMAND_LONG` for arm (`true`) or disarm.
pub fn arm_disarm_command(arm: bool, confirmation: u8) -> mav::COMMAND_LONG_DATA {
    mav::COMMAND_LONG_DATA {
        param1: if arm { 1.0 } else { 0.0 },
        command: mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: SITL_SYSTEM,
        target_component: SITL_COMPONENT,
        confirmation,
        ..mav::COMMAND_LONG_DATA::DEFAULT
    }
}

/// Decode a `COMMAND_LONG` addressed to the SITL. `Err(result)` is what to ACK otherwise
/// (`None` inside: not for us, do not answer).
pub fn decode_command(
    m: &mav::COMMAND_LONG_DATA,
    c: &mut Counters,
) -> Result<VehicleCommand, Option<mav::MavResult>> {
    if !addressed_to_sitl(m.target_system, m.target_component) {
        c.not_for_us += 1;
        return Err(None);
    }
    c.commands += 1;
    match m.command {
        mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
            if m.param1 == 1.0 {
                Ok(VehicleCommand::Arm)
            } else if m.param1 == 0.0 {
                Ok(VehicleCommand::Disarm)
            } else {
                c.commands_rejected += 1;
                Err(Some(mav::MavResult::MAV_RESULT_DENIED))
            }
        }
        _ => {
            c.commands_rejected += 1;
            Err(Some(mav::MavResult::MAV_RESULT_UNSUPPORTED))
        }
    }
}

/// `COMMAND_ACK` to the sender of a command.
pub fn command_ack(
    command: mav::MavCmd,
    result: mav::MavResult,
    to: &MavHeader,
) -> mav::COMMAND_ACK_DATA {
    mav::COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: to.system_id.min(255) as u8,
        target_component: to.component_id,
    }
}
