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
//! ([`TlogWriter::record_datagram`] cuts a datagram holding several frames into one record per
//! frame, as the format requires, through the one framer [`qp_wire::framing`]: only valid
//! frames are recorded, so every record reads back). [`TlogReader`] reads one back (tests,
//! replay). The codec knows nothing of flights: `crate::report::flight_tlog` writes a flown
//! flight as a tlog.

use mavlink::MavHeader;
use qp_wire::codec::MavMessage;
use qp_wire::framing::{self, Encoder};
use qp_wire::{Counters, SimTime};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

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

    /// Append every valid frame of a datagram as it went on (or came off) the wire (junk,
    /// truncated and corrupt frames are left out: the framer drops them).
    pub fn record_datagram(&mut self, time_us: u64, datagram: &[u8]) -> std::io::Result<()> {
        self.record_datagram_where(time_us, datagram, |_| true)
    }

    /// [`Self::record_datagram`], keeping only the frames whose message `keep` takes.
    pub fn record_datagram_where(
        &mut self,
        time_us: u64,
        datagram: &[u8],
        keep: impl Fn(&MavMessage) -> bool,
    ) -> std::io::Result<()> {
        let mut result = Ok(());
        framing::walk_frames(datagram, &mut Counters::default(), |raw, _, msg| {
            if result.is_ok() && keep(&msg) {
                result = self.record_frame(time_us, raw);
            }
        });
        result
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
        let n = framing::frame_len(&head)
            .ok_or_else(|| anyhow::anyhow!("tlog: no MAVLink frame after timestamp {time_us}"))?;
        let mut frame = head.to_vec();
        frame.resize(n, 0);
        self.input.read_exact(&mut frame[3..])?;
        let mut counters = Counters::default();
        let mut got = None;
        framing::parse_datagram(&frame, &mut counters, |h, m| {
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

    use qp_wire::codec;

    #[test]
    fn splits_concatenated_frames() {
        let mut enc = Encoder::sitl();
        let mut buf = vec![0x00, 0x42];
        let a = MavMessage::HEARTBEAT(codec::heartbeat_companion());
        enc.push(&mut buf, &a);
        enc.push(&mut buf, &a);
        // A corrupt third frame is not recorded (it would not read back).
        let mut bad = enc.frame(&a);
        bad[framing::V2_HEADER] ^= 0x40;
        buf.extend(bad);
        let mut w = TlogWriter::new(Vec::new());
        w.record_datagram(5, &buf).unwrap();
        assert_eq!(w.records(), 2);
        let bytes = w.finish().unwrap();
        let recs = TlogReader::new(bytes.as_slice()).read_all().unwrap();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[1].time_us, 5);
        assert_eq!(recs[1].header.sequence, 1);
    }
}
