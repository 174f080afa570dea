//! CPU affinity of the calling thread, over the `core_affinity` crate: used to put the two
//! threads of one lockstep flight on different CPUs.
//!
//! Why: the two ends of a lockstep flight hand over to each other every tick, and the scheduler
//! tends to keep such a pair on one CPU — a cache-hot pair the balancer leaves alone — where
//! every hand-over is a context switch, while another CPU idles. Pinning each to its own CPU
//! settles that. Opt-in, for a single flight: runs side by side (`batch`) must stay free to
//! spread.
//!
//! The crate lists the CPUs the calling thread may run on and pins the calling thread to one of
//! them; it cannot put a wider mask back. So nothing here restores: a pinned thread stays pinned
//! for its life, and only threads made for the purpose are pinned — the SITL's own thread
//! (`qp_sitl::link::SitlConfig::pin_cpu`) and a flight thread of its own for the autopilot
//! ([`run_pinned`], which `quadpilot fly --pin-cpus` uses), never a thread that goes on to other
//! work. A thread spawned by a pinned one inherits its CPU (Linux), so a pinned thread spawns
//! none. Where the crate cannot pin (not Linux, Windows, macOS, FreeBSD or NetBSD), every pin
//! reports failure and nothing changes.

/// The highest CPU index the crate's Linux set can hold, plus one (glibc's `CPU_SETSIZE`): it
/// indexes a fixed-size `cpu_set_t`, so a larger index is refused here instead.
const MAX_CPUS: usize = 1024;

/// The CPUs the calling thread may run on, ascending (empty if that cannot be told).
pub fn allowed_cpus() -> Vec<usize> {
    let mut ids: Vec<usize> = core_affinity::get_core_ids()
        .unwrap_or_default()
        .into_iter()
        .map(|c| c.id)
        .collect();
    ids.sort_unstable();
    ids
}

/// Pin the calling thread to CPU `cpu` for the rest of its life; false if that failed (or is
/// not supported). Other threads are not touched.
pub fn pin_current_thread(cpu: usize) -> bool {
    cpu < MAX_CPUS && core_affinity::set_for_current(core_affinity::CoreId { id: cpu })
}

/// Run `f` on a new thread named `name` pinned to CPU `cpu`, wait for it and return what it
/// returns (a panic in `f` is resumed here). The calling thread's affinity is never changed.
/// If the pin fails `f` still runs, unpinned: pinning changes how fast a flight goes, never
/// what it does. `Err` only if the thread could not be started.
pub fn run_pinned<T: Send>(
    name: &str,
    cpu: usize,
    f: impl FnOnce() -> T + Send,
) -> std::io::Result<T> {
    std::thread::scope(|s| {
        let t = std::thread::Builder::new()
            .name(name.into())
            .spawn_scoped(s, move || {
                pin_current_thread(cpu);
                f()
            })?;
        Ok(t.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pin_holds_for_its_thread_only_and_a_run_pinned_returns_what_it_ran() {
        let cpus = allowed_cpus();
        assert!(!cpus.is_empty());
        let last = *cpus.last().unwrap();
        let seen = run_pinned("qp-test-pin", last, allowed_cpus).unwrap();
        assert_eq!(seen, vec![last]);
        // The caller was never pinned.
        assert_eq!(allowed_cpus(), cpus);
        assert!(!pin_current_thread(MAX_CPUS));
        let r = std::panic::catch_unwind(|| run_pinned("qp-test-panic", last, || panic!("boom")));
        assert!(
            r.is_err(),
            "a panic in the pinned thread reaches the caller"
        );
    }
}
