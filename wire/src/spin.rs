//! The lockstep hand-over: a UDP receive that spin-polls a fast peer for a bounded time before
//! it blocks. Both ends of the vehicle link wait through it (the SITL's server,
//! `qp_sitl::link`, and the autopilot's `quadpilot::vehicle::udp::UdpVehicle`).
//!
//! Why: the lockstep hot path is a strict ping-pong — send one datagram, wait for one — and the
//! work of a tick is a few µs on each side, so the wall time of a tick is dominated by the two
//! hand-overs. A blocking `recv` costs a sleep and a wake-up per datagram, and that wake-up is
//! slow when the CPU is idle (on a VM the idle vCPU halts and the host must schedule it again):
//! tens of µs, up to several times the tick's work. So while the peer has lately answered
//! within the budget, the socket is polled non-blocking for that long before the blocking
//! `recv` with the usual timeout; a peer that keeps us waiting longer (real-time pacing, a
//! wall-clock paced autopilot) costs no spinning at all. Measured (`benches/vehicle_link.rs`,
//! 2-vCPU KVM guest otherwise idle): 9.2 µs per lockstep tick spinning, 80 µs with both ends
//! blocking.

use std::io::ErrorKind;
use std::net::UdpSocket;
use std::time::{Duration, Instant};

/// Default spin of a lockstep wait before it blocks: well above a tick's work on either side
/// (a few µs) and a loopback hand-over (~1 µs), short against a control period (10 ms).
pub const DEFAULT_LOCKSTEP_SPIN: Duration = Duration::from_micros(200);

/// A receive that spin-polls the socket for a bounded time before it blocks — the lockstep
/// ping-pong's hand-over without a sleep and wake-up (see the module doc). Both ends of the
/// vehicle link use it.
///
/// A receive with [`SpinRecv::recv`] and `spin` set first polls non-blocking for up to the
/// budget if the peer is *hot*, then blocks for what is left of `timeout`; it returns a datagram
/// or the error a blocking receive with that timeout would (`WouldBlock`/`TimedOut` when it runs
/// out), by the same deadline. The peer is hot once a receive got its datagram within the
/// budget, and cold again when a spin runs out: a peer that keeps us waiting longer than the
/// budget (real-time pacing, a wall-clock paced autopilot) costs no spinning at all.
///
/// A spin that runs out, or gets its datagram only after the budget (the thread was preempted
/// while spinning), doubles a back-off (1, 2, 4, … up to [`SPIN_BACKOFF_MAX`] receives that
/// block before the next spin); every [`SPIN_DECAY`] timely spins halve it. So one slow answer
/// in a lockstep run costs one blocking wait, while on a machine whose CPUs are busy with other
/// work — where a spinning thread is time-sliced against it and the hand-over then waits a
/// whole slice — the link settles to blocking, as it was before the spin. A zero budget always
/// blocks.
///
/// Still open: the scheduler often keeps the two threads on one CPU for a whole short run (the
/// balancer leaves a cache-hot pair alone), where each hand-over is a `yield_now` context switch
/// (~11–14 µs a tick instead of ~9); CPU affinity settles that ([`crate::affinity`]: `qp_sitl::link::SitlConfig::pin_cpu`
/// and `quadpilot fly --pin-cpus`, for a single lockstep flight).
///
/// The socket is left non-blocking while the peer is hot; a send on it then reports a full
/// buffer as `WouldBlock`, which both ends already count as a lost datagram (on loopback a
/// UDP send does not wait for the receiver anyway).
#[derive(Debug)]
pub struct SpinRecv {
    budget: Duration,
    /// The last receive got its datagram within the budget.
    hot: bool,
    /// Spinning receives left to block before spinning again, the next such pause, and the
    /// timely spins since it last changed.
    skip: u32,
    backoff: u32,
    streak: u32,
    nonblocking: bool,
    read_timeout: Option<Duration>,
}

/// The longest pause of [`SpinRecv`] after spins ran out, in receives.
pub const SPIN_BACKOFF_MAX: u32 = 1024;
/// Timely spins of [`SpinRecv`] that halve its back-off.
pub const SPIN_DECAY: u32 = 256;

impl SpinRecv {
    /// For a socket in its default (blocking, no read timeout) state.
    pub fn new(budget: Duration) -> Self {
        SpinRecv {
            budget,
            hot: false,
            skip: 0,
            backoff: 0,
            streak: 0,
            nonblocking: false,
            read_timeout: None,
        }
    }

    /// Whether the next spinning receive will spin.
    pub fn is_hot(&self) -> bool {
        self.hot && self.skip == 0 && !self.budget.is_zero()
    }

    /// Receive by `op` (`recv`, `recv_from`), waiting at most `timeout` (at least 1 µs is
    /// waited in the blocking call). Spins first only if `spin` is set and the peer is hot.
    pub fn recv<T>(
        &mut self,
        socket: &UdpSocket,
        timeout: Duration,
        spin: bool,
        mut op: impl FnMut(&UdpSocket) -> std::io::Result<T>,
    ) -> std::io::Result<T> {
        let spin = spin && !self.budget.is_zero();
        let start = Instant::now();
        if spin && self.skip > 0 {
            self.skip -= 1;
        } else if spin && self.hot {
            self.set_nonblocking(socket, true)?;
            let limit = self.budget.min(timeout);
            loop {
                match op(socket) {
                    Err(e) if e.kind() == ErrorKind::WouldBlock => {}
                    // An error the blocking call would have reported too.
                    Err(e) => return Err(e),
                    Ok(x) => {
                        // Late (we were preempted while spinning: the CPUs are contended)
                        // counts as a spin that ran out.
                        if start.elapsed() <= self.budget {
                            self.streak += 1;
                            if self.streak >= SPIN_DECAY {
                                self.backoff /= 2;
                                self.streak = 0;
                            }
                        } else {
                            self.back_off();
                        }
                        return Ok(x);
                    }
                }
                let spun = start.elapsed();
                if spun >= limit {
                    // Out of budget (not merely of this call's timeout): the peer is slow.
                    if spun >= self.budget {
                        self.back_off();
                    }
                    break;
                }
                // The peer may be on this CPU (blocking ping-pongs wake each other onto the
                // waker's CPU): let it run. On an idle CPU this returns at once.
                std::thread::yield_now();
            }
        }
        let rest = timeout.saturating_sub(start.elapsed());
        if rest.is_zero() {
            return Err(ErrorKind::WouldBlock.into());
        }
        self.set_nonblocking(socket, false)?;
        self.set_read_timeout(socket, rest)?;
        let r = op(socket);
        if spin && r.is_ok() && start.elapsed() <= self.budget {
            self.hot = true;
        }
        r
    }

    /// A spin ran out (or came back late): block for the next 1, 2, 4, … receives.
    fn back_off(&mut self) {
        self.hot = false;
        self.backoff = (self.backoff * 2).clamp(1, SPIN_BACKOFF_MAX);
        self.skip = self.backoff;
        self.streak = 0;
    }

    fn set_nonblocking(&mut self, socket: &UdpSocket, on: bool) -> std::io::Result<()> {
        if self.nonblocking != on {
            socket.set_nonblocking(on)?;
            self.nonblocking = on;
        }
        Ok(())
    }

    fn set_read_timeout(&mut self, socket: &UdpSocket, t: Duration) -> std::io::Result<()> {
        if self.read_timeout != Some(t) {
            socket.set_read_timeout(Some(t))?;
            self.read_timeout = Some(t);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair() -> (UdpSocket, UdpSocket) {
        let a = UdpSocket::bind("127.0.0.1:0").unwrap();
        let b = UdpSocket::bind("127.0.0.1:0").unwrap();
        b.connect(a.local_addr().unwrap()).unwrap();
        (a, b)
    }

    #[test]
    fn spin_recv_returns_datagrams_and_times_out_like_a_blocking_recv() {
        for budget in [Duration::ZERO, DEFAULT_LOCKSTEP_SPIN] {
            let (a, b) = pair();
            let mut w = SpinRecv::new(budget);
            let mut buf = [0u8; 64];
            for spin in [false, true, true, true] {
                b.send(b"tick").unwrap();
                let n = w
                    .recv(&a, Duration::from_secs(5), spin, |s| s.recv(&mut buf))
                    .unwrap();
                assert_eq!(&buf[..n], b"tick");
            }
            for spin in [false, true] {
                let e = w
                    .recv(&a, Duration::from_millis(2), spin, |s| s.recv(&mut buf))
                    .unwrap_err();
                assert!(
                    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut),
                    "{e}"
                );
            }
            assert!(!w.is_hot(), "a spin that ran out cools the peer");
            // Blocking again afterwards: a datagram sent later is still waited for.
            let t = std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(20));
                b.send(b"late").unwrap();
            });
            let n = w
                .recv(&a, Duration::from_secs(5), true, |s| s.recv(&mut buf))
                .unwrap();
            assert_eq!(&buf[..n], b"late");
            t.join().unwrap();
        }
    }
}
