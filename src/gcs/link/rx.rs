//! The receive path of the GCS link without the socket: framing (the one framer), then the
//! signing verdict of each frame, then SETUP_SIGNING. Pure apart from the clock stamp it is
//! given; the fuzz tests drive it directly.

use super::super::signing::{
    self, Auth, Refusal, Setup, SetupRefusal, Signer, SigningKey, SigningState,
};
use super::{LinkCounters, COMPONENT_ID, SYSTEM_ID};
use mavlink::MavHeader;
use qp_wire::codec::MavMessage;
use qp_wire::framing;

/// Signing verdicts on received frames. With signing on, every frame that passed framing is
/// in exactly one of `signed`, `unsigned_accepted` and the three refusals; with it off, in
/// `unchecked`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AuthCounters {
    pub unchecked: u64,
    pub signed: u64,
    pub unsigned_accepted: u64,
    pub unsigned_refused: u64,
    pub bad_signature: u64,
    pub replayed: u64,
}

impl AuthCounters {
    pub fn refused(&self) -> u64 {
        self.unsigned_refused + self.bad_signature + self.replayed
    }

    /// Every frame given a verdict.
    pub fn total(&self) -> u64 {
        self.unchecked + self.signed + self.unsigned_accepted + self.refused()
    }

    pub(super) fn count(&mut self, a: Auth) {
        match a {
            Auth::Unchecked => self.unchecked += 1,
            Auth::Signed => self.signed += 1,
            Auth::UnsignedAccepted => self.unsigned_accepted += 1,
            Auth::Refused(Refusal::Unsigned) => self.unsigned_refused += 1,
            Auth::Refused(Refusal::BadSignature) => self.bad_signature += 1,
            Auth::Refused(Refusal::Replayed) => self.replayed += 1,
        }
    }
}

/// SETUP_SIGNING messages addressed to us, by outcome (ones for other systems are not
/// counted).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SetupCounters {
    pub installed: u64,
    pub disabled: u64,
    /// Unsigned / wrong-key / replayed while a key is set, a bad initial timestamp, or not
    /// taken under the operator's [`signing::SetupPolicy`].
    pub refused: u64,
}

/// A change of the signing key made by a SETUP_SIGNING (or a refusal to make one), for the
/// link to announce and persist.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyEvent {
    /// A key was installed by (system, component).
    Installed(u8, u8),
    /// Signing was turned off by (system, component).
    Disabled(u8, u8),
    /// A SETUP_SIGNING from (system, component) was refused.
    Refused(SetupRefusal, u8, u8),
}

/// The receive path of the link without the socket: framing, then the signing verdict, then
/// SETUP_SIGNING. Pure apart from the clock stamp it is given; the fuzz tests drive it
/// directly.
#[derive(Debug, Clone, Default)]
pub struct RxPath {
    pub(super) signer: Option<Signer>,
    /// The signer of a key turned off by SETUP_SIGNING: its stamp and replay table carry
    /// over to the next key (a key switched back on must not accept old frames again).
    parked: Option<Signer>,
    /// Never stamp below this (the persisted stamp on start).
    floor: u64,
    /// Which SETUP_SIGNING messages are taken.
    policy: signing::SetupPolicy,
    pub counters: LinkCounters,
    events: Vec<KeyEvent>,
    /// The system ids a SETUP_SIGNING may target (empty: [`SYSTEM_ID`]).
    pub(super) system_ids: Vec<u8>,
}

impl RxPath {
    pub fn new(key: Option<SigningKey>) -> RxPath {
        RxPath {
            signer: key.map(Signer::new),
            ..RxPath::default()
        }
    }

    /// [`RxPath::new`] taking SETUP_SIGNING by `policy`.
    pub fn with_policy(key: Option<SigningKey>, policy: signing::SetupPolicy) -> RxPath {
        RxPath {
            policy,
            ..RxPath::new(key)
        }
    }

    /// Parse one datagram; every framed message, with its verdict, goes to `on_frame`.
    /// `now`: the local clock as a signing stamp ([`signing::now_timestamp`]).
    pub fn receive(
        &mut self,
        buf: &[u8],
        now: u64,
        mut on_frame: impl FnMut(MavHeader, MavMessage, Auth),
    ) {
        let RxPath {
            signer,
            parked,
            floor,
            policy,
            counters,
            events,
            system_ids,
        } = self;
        let LinkCounters {
            rx,
            auth,
            setup_signing,
            ..
        } = counters;
        framing::walk_frames(buf, rx, |bytes, h, m| {
            let verdict = match signer.as_mut() {
                None => Auth::Unchecked,
                Some(s) => s.check(bytes, &m, now),
            };
            auth.count(verdict);
            if let MavMessage::SETUP_SIGNING(d) = &m {
                let (sys, comp) = (h.system_id as u8, h.component_id);
                // One key for the whole link: a SETUP_SIGNING to any of its systems sets it.
                let ours = system_ids.contains(&d.target_system);
                let system = if ours { d.target_system } else { SYSTEM_ID };
                match signing::setup_verdict(d, verdict, system, COMPONENT_ID, now, *policy) {
                    Setup::NotForUs => {}
                    Setup::Install { key, initial } => {
                        let mut s = match (signer.take(), parked.take()) {
                            (Some(mut s), _) | (None, Some(mut s)) => {
                                s.rekey(key);
                                s
                            }
                            (None, None) => Signer::new(key),
                        };
                        s.advance_to(initial.max(now).max(*floor));
                        *signer = Some(s);
                        setup_signing.installed += 1;
                        events.push(KeyEvent::Installed(sys, comp));
                    }
                    Setup::Disable => {
                        if let Some(s) = signer.take() {
                            *parked = Some(s);
                        }
                        setup_signing.disabled += 1;
                        events.push(KeyEvent::Disabled(sys, comp));
                    }
                    Setup::Refused(r) => {
                        setup_signing.refused += 1;
                        events.push(KeyEvent::Refused(r, sys, comp));
                    }
                }
            }
            on_frame(h, m, verdict);
        });
    }

    /// Key changes (and refusals) since the last call, oldest first.
    pub fn take_events(&mut self) -> Vec<KeyEvent> {
        std::mem::take(&mut self.events)
    }

    /// The key in use (None: signing off).
    pub fn key(&self) -> Option<&SigningKey> {
        self.signer.as_ref().map(|s| s.key())
    }

    /// The local stamp: the last sent or accepted (or the floor).
    pub fn timestamp(&self) -> u64 {
        self.signer
            .as_ref()
            .or(self.parked.as_ref())
            .map_or(0, |s| s.timestamp())
            .max(self.floor)
    }

    /// Never stamp below `ts` from now on (the persisted stamp on start).
    pub fn advance_to(&mut self, ts: u64) {
        self.floor = self.floor.max(ts.min(signing::MAX_TIMESTAMP));
        for s in [&mut self.signer, &mut self.parked].into_iter().flatten() {
            s.advance_to(ts);
        }
    }

    /// What the state file should hold now.
    pub fn state(&self) -> SigningState {
        SigningState {
            key: self.key().cloned(),
            timestamp: self.timestamp(),
        }
    }
}
