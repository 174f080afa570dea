//! The vehicle link of a flown flight as a MAVLink telemetry log (`vehicle.tlog` of every
//! `fly --out`), rebuilt from the flight's tick log, so there is a tlog even where the link
//! itself did not record. It lives with the reports, not in `crate::tlog`: the tlog codec knows
//! nothing of flights.

use crate::flight::Flight;
use crate::tlog::TlogWriter;
use qp_wire::codec::{self, MavMessage};
use qp_wire::framing::Encoder;
use std::path::Path;

/// Write the vehicle link of `flight` as a tlog: per control tick, the SITL's
/// `LOCAL_POSITION_NED` + `ATTITUDE_QUATERNION` (+ `ACTUATOR_OUTPUT_STATUS` when rotor speeds
/// are known) up, and the autopilot's `SET_ATTITUDE_TARGET` down, plus the vehicle's HEARTBEAT
/// once a second; stamped with the tick's simulated time. Returns the number of records.
pub fn write_flight_tlog(path: &Path, flight: &Flight) -> anyhow::Result<u64> {
    write_flight_tlog_as(path, flight, codec::SITL_SYSTEM)
}

/// [`write_flight_tlog`] for the vehicle with MAVLink system id `system` (a swarm's vehicle i
/// is system i + 1, as `serve SWARM.json` presents it): its messages come from that system
/// and its setpoints are addressed to it, so the tlogs of a team can be told apart and merged.
pub fn write_flight_tlog_as(path: &Path, flight: &Flight, system: u8) -> anyhow::Result<u64> {
    let mut w = TlogWriter::create(path)?;
    let mut up = Encoder::new(system, codec::SITL_COMPONENT);
    let mut down = Encoder::new(system, codec::AUTOPILOT_COMPONENT);
    let mut next_heartbeat = f64::NEG_INFINITY;
    for tick in &flight.ticks {
        let s = &tick.state;
        let us = s.time.micros();
        if s.time.secs() >= next_heartbeat {
            let hb = codec::heartbeat_vehicle(
                true,
                mavlink::dialects::common::MavState::MAV_STATE_ACTIVE,
            );
            w.record_message(us, &mut up, &MavMessage::HEARTBEAT(hb))?;
            next_heartbeat = s.time.secs() + 1.0;
        }
        w.record_message(
            us,
            &mut up,
            &MavMessage::LOCAL_POSITION_NED(codec::local_position_ned(s)),
        )?;
        w.record_message(
            us,
            &mut up,
            &MavMessage::ATTITUDE_QUATERNION(codec::attitude_quaternion(s)),
        )?;
        if s.rotor_speeds.iter().any(|w| *w != 0.0) {
            w.record_message(
                us,
                &mut up,
                &MavMessage::ACTUATOR_OUTPUT_STATUS(codec::actuator_output_status(s)),
            )?;
        }
        let mut sp = codec::encode_attitude_target(&tick.output.target, s.time);
        sp.target_system = system;
        w.record_message(us, &mut down, &MavMessage::SET_ATTITUDE_TARGET(sp))?;
    }
    let n = w.records();
    w.finish()?;
    Ok(n)
}
