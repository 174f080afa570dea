//! The pymavlink interop tests' view of the shared real-client harness (`tests/interop/`): the
//! venv's python with pymavlink, `quadpilot serve` on free ports, one `tests/py/` script with a
//! hard timeout.
#![allow(dead_code)]

#[path = "../interop/mod.rs"]
mod interop;

#[allow(unused_imports)]
pub use interop::{free_udp_port, root, Server};
use std::path::PathBuf;
use std::time::Duration;

/// `QUADPILOT_PYTHON` or `.venv/bin/python` with pymavlink; panics saying to run scripts/test.sh.
pub fn python() -> PathBuf {
    interop::python_with("pymavlink", "pymavlink")
}

/// Start `serve` sending to `gcs_port` (and an unused API port) from ephemeral local ports.
pub fn serve(mission: &str, gcs_port: u16, extra: &[&str]) -> Server {
    Server::start(mission, gcs_port, free_udp_port(), extra)
}

/// Run `tests/py/<script>` with `args`; returns its last stdout line (JSON figures).
pub fn run_script(script: &str, args: &[String], timeout: Duration, server: &mut Server) -> String {
    interop::run_script(&python(), script, args, timeout, server)
}
