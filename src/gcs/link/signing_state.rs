//! The persisted signing state of the GCS link (key + stamp, PX4's key file layout): written at
//! once on a key change, every [`signing::STATE_WRITE_PERIOD`], early when an incoming stamp
//! pulls the local one far ahead, and at shutdown; and what a SETUP_SIGNING did, said to every
//! GCS in a STATUSTEXT.

use super::super::signing::{self, SigningState};
use super::{GcsLink, KeyEvent, PeerId};
use qp_wire::codec::{self, MavMessage};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// The STATUSTEXT of a refused SETUP_SIGNING: reason, sender, running count —
/// `SETUP_SIGNING refused (unsigned) 255/190 #3`. STATUSTEXT holds 50 characters; where the
/// whole does not fit (a long reason, a large count) the sender is left out, so the reason
/// and the count are never cut.
pub(super) fn setup_refusal_text(why: signing::SetupRefusal, s: u8, c: u8, n: u64) -> String {
    let full = format!("SETUP_SIGNING refused ({}) {s}/{c} #{n}", why.as_str());
    if full.len() <= codec::STATUSTEXT_LEN {
        full
    } else {
        format!("SETUP_SIGNING refused ({}) #{n}", why.as_str())
    }
}

impl GcsLink {
    /// Keep the signing state in `path` (PX4's key file layout, see [`SigningState`]).
    /// `stored`: what the file held at start — the local stamp is raised to
    /// [`signing::start_stamp`] of its stamp (plus [`signing::RESTART_MARGIN`]; one more than
    /// [`signing::FUTURE_WINDOW`] ahead of the clock is ignored under
    /// [`signing::FarAhead::Ignore`]). Writes the file now (errors surface here), then every
    /// [`signing::STATE_WRITE_PERIOD`] and at once when the local stamp rises more than
    /// [`signing::EARLY_WRITE_RISE`] above the written one (both when called inside a tokio
    /// runtime: a writer task, woken by the receive path), and on every key change; call
    /// [`GcsLink::save_signing_state`] at shutdown.
    pub fn persist_signing(
        &self,
        path: std::path::PathBuf,
        stored: Option<&SigningState>,
        far_ahead: signing::FarAhead,
    ) -> std::io::Result<()> {
        if let Some(st) = stored {
            let start = signing::start_stamp(st.timestamp, signing::now_timestamp(), far_ahead);
            self.inner.rx.lock().expect("rx lock").advance_to(start);
        }
        *self.inner.state_file.lock().expect("state lock") = Some(path);
        self.save_signing_state()?;
        if tokio::runtime::Handle::try_current().is_ok() {
            let l = self.clone();
            tokio::spawn(async move {
                let mut t = tokio::time::interval(signing::STATE_WRITE_PERIOD);
                t.tick().await; // the first tick is immediate: written above
                loop {
                    let early = tokio::select! {
                        _ = t.tick() => false,
                        _ = l.inner.write_now.notified() => true,
                    };
                    // A stale wake-up (a key change wrote the file meanwhile) writes nothing.
                    if early && !l.needs_early_write(l.signing_state().timestamp) {
                        continue;
                    }
                    match l.save_signing_state() {
                        Ok(()) if early => {
                            l.inner
                                .counters
                                .lock()
                                .expect("counters lock")
                                .state_writes_early += 1;
                        }
                        Ok(()) => {}
                        Err(e) => tracing::warn!(target: "gcs", "signing state not saved: {e}"),
                    }
                    // The next periodic write is a full period after this one, whatever
                    // caused it.
                    t.reset();
                }
            });
        }
        Ok(())
    }

    /// The local stamp `ts` is more than [`signing::EARLY_WRITE_RISE`] above the stored one.
    pub(super) fn needs_early_write(&self, ts: u64) -> bool {
        ts > self
            .inner
            .on_disk
            .load(Ordering::Relaxed)
            .saturating_add(signing::EARLY_WRITE_RISE)
    }

    /// Write the signing state file now (no-op without [`GcsLink::persist_signing`]).
    pub fn save_signing_state(&self) -> std::io::Result<()> {
        let path = self.inner.state_file.lock().expect("state lock");
        let Some(p) = path.as_ref() else {
            return Ok(());
        };
        let st = self.signing_state();
        let r = st.save(p);
        let mut c = self.inner.counters.lock().expect("counters lock");
        match &r {
            Ok(()) => {
                c.state_writes += 1;
                self.inner.on_disk.store(st.timestamp, Ordering::Relaxed);
            }
            Err(_) => c.state_write_errors += 1,
        }
        r
    }

    /// Announce and persist what SETUP_SIGNING did (after the rx lock is released).
    pub(super) fn on_key_events(&self, from: PeerId, events: Vec<KeyEvent>) {
        // Every GCS hears it; a detached link (no peer table) tells the sender.
        let announce = |m: &MavMessage| {
            if self.inner.sockets.is_empty() {
                self.send_to(from, m)
            } else {
                self.broadcast(m)
            }
        };
        use mavlink::dialects::common::MavSeverity as S;
        for e in events {
            let (sev, text) = match e {
                KeyEvent::Installed(s, c) => (
                    S::MAV_SEVERITY_NOTICE,
                    format!("signing key set by {s}/{c}"),
                ),
                KeyEvent::Disabled(s, c) => {
                    (S::MAV_SEVERITY_WARNING, format!("signing off, by {s}/{c}"))
                }
                KeyEvent::Refused(why, s, c) => {
                    let now = Instant::now();
                    let mut last = self.inner.last_setup_text.lock().expect("text lock");
                    if last.is_some_and(|t| now.duration_since(t) < Duration::from_secs(1)) {
                        continue;
                    }
                    *last = Some(now);
                    let n = self.counters().setup_signing.refused;
                    (S::MAV_SEVERITY_WARNING, setup_refusal_text(why, s, c, n))
                }
            };
            if !matches!(e, KeyEvent::Refused(..)) {
                tracing::info!(target: "gcs", "{text}");
                if let Err(err) = self.save_signing_state() {
                    tracing::warn!(target: "gcs", "signing state not saved: {err}");
                    announce(&MavMessage::STATUSTEXT(codec::statustext(
                        S::MAV_SEVERITY_CRITICAL,
                        "signing key not saved: see the vehicle's log",
                    )));
                }
            }
            announce(&MavMessage::STATUSTEXT(codec::statustext(sev, &text)));
        }
    }
}
