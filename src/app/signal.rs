//! The one Ctrl-C path: `sitl` and `serve` run until the user stops them, and both learn of it
//! the same way — an `AtomicBool` their loops already poll, set from the `ctrlc` crate's handler
//! thread. With its `termination` feature that handler also takes SIGTERM (kill, systemd) and
//! SIGHUP (the terminal closed), so each is a clean stop too: `serve` writes its signing state
//! (README, "Surviving restarts") and the SITL prints its report, instead of the process dying
//! mid-write. The handler is installed once per process; every flag registered is set.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// The flags the handler sets.
static FLAGS: Mutex<Vec<Arc<AtomicBool>>> = Mutex::new(Vec::new());
/// Whether installing the handler worked (tried once).
static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();

/// Set `flag` when the process is asked to stop (SIGINT, SIGTERM, SIGHUP). Without a handler
/// (another one already installed in this process) the signal keeps its default action; that
/// is logged, not an error: the command still runs, only its stop is not clean.
pub fn stop_on_signal(flag: &Arc<AtomicBool>) {
    FLAGS
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .push(flag.clone());
    let installed = INSTALLED.get_or_init(|| {
        ctrlc::set_handler(|| {
            for f in FLAGS.lock().unwrap_or_else(|e| e.into_inner()).iter() {
                f.store(true, Ordering::SeqCst);
            }
        })
        .map_err(|e| e.to_string())
    });
    if let Err(e) = installed {
        tracing::warn!("no Ctrl-C/SIGTERM handler ({e}): a stop will not be clean");
    }
}
