//! MAVLink telemetry logs (`.tlog`): the format QGroundControl, MAVProxy and pymavlink's
//! `mavlogdump.py` read.
//!
//! A tlog is a plain concatenation of records, each an 8-byte **big-endian** timestamp in
//! microseconds followed by exactly one raw MAVLink packet (v1 or v2, as it went on the wire).
//! There is no file header. pymavlink reads the low two bits of the timestamp as a link id, so
//! the exact microsecond is not sacred; we stamp with simulated time, which is what makes a
//! lockstep flight's log replay deterministically.
//!
//! [`TlogWriter`] is what the links call for every datagram they send or receive
//! ([`TlogWriter::record_datagram`] splits a datagram holding several frames into one record per
//! frame, as the format requires). [`write_flight_tlog`] writes the vehicle link of a flown
//! [`Flight`] (state up, setpoints down) from the runner's log, so every `fly --out` has a tlog
//! even where the link itself does not record. [`TlogReader`] reads one back (tests, replay).

use crate::flight::Flight;
use mavlink::MavHeader;
use qp_sitl::wire::{
    self, Encoder, MavMessage, CRC_LEN, IFLAG_SIGNED, SIGNATURE_LEN, STX_V1, STX_V2, V2_HEADER,
};
use qp_sitl::SimTime;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

/// MAVLink 1 header length (marker, len, seq, sys, comp, msgid).
const V1_HEADER: usize = 6;

/// Length of the complete frame starting at `buf[0]`, if `buf` starts with a frame header.
/// Lengths come from the header alone (the CRC is the reader's business; the frame layout
/// constants are `qp_sitl::wire`'s, the one framing module).
pub fn frame_len(buf: &[u8]) -> Option<usize> {
    match *buf.first()? {
        STX_V2 if buf.len() >= 3 => {
            let signed = buf[2] & IFLAG_SIGNED != 0;
            let sig = if signed { SIGNATURE_LEN } else { 0 };
            Some(V2_HEADER + buf[1] as usize + CRC_LEN + sig)
        }
        STX_V1 if buf.len() >= 2 => Some(V1_HEADER + buf[1] as usize + CRC_LEN),
        _ => None,
    }
}

/// Split a datagram into its MAVLink frames (bytes before a start marker and a truncated tail
/// are skipped).
pub fn split_frames(mut buf: &[u8]) -> Vec<&[u8]> {
    let mut out = Vec::new();
    while !buf.is_empty() {
        match frame_len(buf) {
            Some(n) if n <= buf.len() => {
                out.push(&buf[..n]);
                buf = &buf[n..];
            }
            Some(_) => break,
            None => {
                // Resynchronise on the next start marker.
                match buf[1..].iter().position(|b| *b == STX_V2 || *b == STX_V1) {
                    Some(i) => buf = &buf[i + 1..],
                    None => break,
                }
            }
        }
    }
    out
}

/// Writes a `.tlog`. Buffered; call [`TlogWriter::finish`] (or drop it) to flush.
pub struct TlogWriter<W: Write = BufWriter<File>> {
    out: W,
    records: u64,
    last_us: u64,
}

impl TlogWriter<BufWriter<File>> {
    /// Create (truncate) a tlog file.
    pub fn create(path: impl AsRef<Path>) -> std::io::Result<Self> {
        let path = path.as_ref();
        let f = File::create(path).map_err(|e| {
            std::io::Error::new(e.kind(), format!("cannot create {}: {e}", path.display()))
        })?;
        Ok(Self::new(BufWriter::new(f)))
    }
}

impl<W: Write> TlogWriter<W> {
    pub fn new(out: W) -> Self {
        TlogWriter {
            out,
            records: 0,
            last_us: 0,
        }
    }

    /// Records written so far.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Append one record: `time_us` then the raw packet `frame` (exactly one MAVLink frame).
    /// Timestamps are kept non-decreasing (a late packet takes the previous stamp).
    pub fn record_frame(&mut self, time_us: u64, frame: &[u8]) -> std::io::Result<()> {
        let t = time_us.max(self.last_us);
        self.last_us = t;
        self.out.write_all(&t.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.records += 1;
        Ok(())
    }

    /// Append every frame of a datagram as it went on (or came off) the wire.
    pub fn record_datagram(&mut self, time_us: u64, datagram: &[u8]) -> std::io::Result<()> {
        for f in split_frames(datagram) {
            self.record_frame(time_us, f)?;
        }
        Ok(())
    }

    /// Encode `msg` with `enc` (keeping its sequence numbers) and append it.
    pub fn record_message(
        &mut self,
        time_us: u64,
        enc: &mut Encoder,
        msg: &MavMessage,
    ) -> std::io::Result<()> {
        let frame = enc.frame(msg);
        self.record_frame(time_us, &frame)
    }

    /// Flush and return the inner writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Write the vehicle link of `flight` as a tlog: per control tick, the SITL's
/// `LOCAL_POSITION_NED` + `ATTITUDE_QUATERNION` (+ `ACTUATOR_OUTPUT_STATUS` when rotor speeds
/// are known) up, and the autopilot's `SET_ATTITUDE_TARGET` down, plus the vehicle's HEARTBEAT
/// once a second; stamped with the tick's simulated time. Returns the number of records.
pub fn write_flight_tlog(path: &Path, flight: &Flight) -> anyhow::Result<u64> {
    let mut w = TlogWriter::create(path)?;
    let mut up = Encoder::sitl();
    let mut down = Encoder::autopilot();
    let mut next_heartbeat = f64::NEG_INFINITY;
    for tick in &flight.ticks {
        let s = &tick.state;
        let us = s.time.micros();
        if s.time.secs() >= next_heartbeat {
            let hb = wire::heartbeat_vehicle(
                true,
                mavlink::dialects::common::MavState::MAV_STATE_ACTIVE,
            );
            w.record_message(us, &mut up, &MavMessage::HEARTBEAT(hb))?;
            next_heartbeat = s.time.secs() + 1.0;
        }
        w.record_message(
            us,
            &mut up,
            &MavMessage::LOCAL_POSITION_NED(wire::local_position_ned(s)),
        )?;
        w.record_message(
            us,
            &mut up,
            &MavMessage::ATTITUDE_QUATERNION(wire::attitude_quaternion(s)),
        )?;
        if s.rotor_speeds.iter().any(|w| *w != 0.0) {
            w.record_message(
                us,
                &mut up,
                &MavMessage::ACTUATOR_OUTPUT_STATUS(wire::actuator_output_status(s)),
            )?;
        }
        let sp = wire::encode_attitude_target(&tick.output.target, s.time);
        w.record_message(us, &mut down, &MavMessage::SET_ATTITUDE_TARGET(sp))?;
    }
    let n = w.records();
    w.finish()?;
    Ok(n)
}

/// One record read back from a tlog.
#[derive(Debug, Clone)]
pub struct TlogRecord {
    pub time_us: u64,
    pub header: MavHeader,
    pub message: MavMessage,
}

impl TlogRecord {
    pub fn time(&self) -> SimTime {
        SimTime(self.time_us as f64 / 1e6)
    }
}

/// Reads a tlog record by record (MAVLink v2 and v1 frames, CRC-checked by the `mavlink` crate).
pub struct TlogReader<R: Read> {
    input: R,
}

impl TlogReader<BufReader<File>> {
    pub fn open(path: impl AsRef<Path>) -> std::io::Result<Self> {
        Ok(TlogReader {
            input: BufReader::new(File::open(path)?),
        })
    }
}

impl<R: Read> TlogReader<R> {
    pub fn new(input: R) -> Self {
        TlogReader { input }
    }

    /// The next record; `Ok(None)` at a clean end of file.
    pub fn next_record(&mut self) -> anyhow::Result<Option<TlogRecord>> {
        let mut ts = [0u8; 8];
        match self.input.read_exact(&mut ts) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
            Err(e) => return Err(e.into()),
        }
        let time_us = u64::from_be_bytes(ts);
        let mut head = [0u8; 3];
        self.input.read_exact(&mut head)?;
        let n = frame_len(&head)
            .ok_or_else(|| anyhow::anyhow!("tlog: no MAVLink frame after timestamp {time_us}"))?;
        let mut frame = head.to_vec();
        frame.resize(n, 0);
        self.input.read_exact(&mut frame[3..])?;
        let mut counters = wire::Counters::default();
        let mut got = None;
        wire::parse_datagram(&frame, &mut counters, |h, m| {
            got.get_or_insert((h, m));
        });
        let (header, message) = got.ok_or_else(|| {
            anyhow::anyhow!("tlog: bad MAVLink frame at {time_us} µs ({counters:?})")
        })?;
        Ok(Some(TlogRecord {
            time_us,
            header,
            message,
        }))
    }

    /// Every remaining record.
    pub fn read_all(mut self) -> anyhow::Result<Vec<TlogRecord>> {
        let mut out = Vec::new();
        while let Some(r) = self.next_record()? {
            out.push(r);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_concatenated_frames() {
        let mut enc = Encoder::sitl();
        let mut buf = vec![0x00, 0x42];
        let a = MavMessage::HEARTBEAT(wire::heartbeat_companion());
        enc.push(&mut buf, &a);
        enc.push(&mut buf, &a);
        let frames = split_frames(&buf);
        assert_eq!(frames.len(), 2);
        let mut w = TlogWriter::new(Vec::new());
        w.record_datagram(5, &buf).unwrap();
        let bytes = w.finish().unwrap();
        let recs = TlogReader::new(bytes.as_slice()).read_all().unwrap();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[1].time_us, 5);
        assert_eq!(recs[1].header.sequence, 1);
    }
}
