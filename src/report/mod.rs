//! Flight reports: plots, CSV and logs written by `fly --out DIR`. (Being written.)

use crate::runner::{Flight, Metrics, Prepared};
use std::path::Path;

/// Write everything a person wants to look at after a flight into `dir` (summary.json is
/// already there).
pub fn write_flight_report(
    _dir: &Path,
    _prep: &Prepared,
    _flight: &Flight,
    _metrics: &Metrics,
) -> anyhow::Result<()> {
    Ok(())
}
