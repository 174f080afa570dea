//! The SETUP_SIGNING rule (see the [module doc](super)): who may set, rotate or remove the key
//! over the link, and what a taken one does.

use super::{far_ahead, Auth, Refusal, SigningKey, MAX_TIMESTAMP};
use mavlink::dialects::common::SETUP_SIGNING_DATA;

/// What to do with a SETUP_SIGNING (see the module's rule).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Setup {
    /// Not addressed to us: ignored, like any message for another system.
    NotForUs,
    /// Install this key; the local stamp becomes at least `initial`.
    Install { key: SigningKey, initial: u64 },
    /// Turn signing off (all-zero key).
    Disable,
    /// Refused: the key (or its absence) stays.
    Refused(SetupRefusal),
}

/// Why a SETUP_SIGNING was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetupRefusal {
    /// A key is set and the frame did not pass the signature check (unsigned, wrong key,
    /// replayed).
    NotSigned(Refusal),
    /// The initial timestamp does not fit 48 bits.
    BadTimestamp,
    /// The initial timestamp is more than [`super::FUTURE_WINDOW`] ahead of our clock.
    TooFarAhead,
    /// [`SetupPolicy::Refuse`]: no SETUP_SIGNING is taken at all.
    PolicyRefuse,
    /// [`SetupPolicy::Signed`] and signing is off: nobody holds a key to sign it with.
    PolicyNeedsKey,
}

/// Which SETUP_SIGNING messages a vehicle takes (`serve --setup-signing`).
///
/// PX4 and ArduPilot take SETUP_SIGNING only over USB, where whoever holds the cable owns the
/// vehicle; a UDP link has no such place, so the choice is the operator's:
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum SetupPolicy {
    /// While signing is off any GCS may set a key (MAVProxy's `signing setup` works); once a
    /// key is set, only a frame signed with it may change or remove it.
    #[default]
    Open,
    /// Only a frame signed with the current key: a key holder may rotate or remove it, and a
    /// vehicle without a key stays without one (nobody on the network can lock it).
    Signed,
    /// Never: the key comes only from --signing-key, a passphrase or the state file.
    Refuse,
}

impl SetupRefusal {
    pub fn as_str(self) -> &'static str {
        match self {
            SetupRefusal::NotSigned(r) => r.as_str(),
            SetupRefusal::BadTimestamp => "stamp > 48 bits",
            SetupRefusal::TooFarAhead => "stamp ahead",
            SetupRefusal::PolicyRefuse => "policy: refuse",
            SetupRefusal::PolicyNeedsKey => "policy: signed",
        }
    }
}

/// The SETUP_SIGNING rule: `auth` is the frame's verdict on this link (Unchecked with signing
/// off), `system`/`component` our ids, `now` the wall clock as a signing stamp, `policy` the
/// operator's [`SetupPolicy`]. Pure.
pub fn setup_verdict(
    d: &SETUP_SIGNING_DATA,
    auth: Auth,
    system: u8,
    component: u8,
    now: u64,
    policy: SetupPolicy,
) -> Setup {
    if d.target_system != system || (d.target_component != component && d.target_component != 0) {
        return Setup::NotForUs;
    }
    match (policy, auth) {
        (SetupPolicy::Refuse, _) => return Setup::Refused(SetupRefusal::PolicyRefuse),
        (SetupPolicy::Signed, Auth::Unchecked) => {
            return Setup::Refused(SetupRefusal::PolicyNeedsKey)
        }
        _ => {}
    }
    match auth {
        Auth::Refused(r) => return Setup::Refused(SetupRefusal::NotSigned(r)),
        // Unsigned but on the accept-unsigned list: SETUP_SIGNING never is; stay strict.
        Auth::UnsignedAccepted => {
            return Setup::Refused(SetupRefusal::NotSigned(Refusal::Unsigned))
        }
        Auth::Unchecked | Auth::Signed => {}
    }
    let key = SigningKey(d.secret_key);
    if key.is_zero() {
        return Setup::Disable;
    }
    if d.initial_timestamp > MAX_TIMESTAMP {
        return Setup::Refused(SetupRefusal::BadTimestamp);
    }
    if far_ahead(d.initial_timestamp, now) {
        return Setup::Refused(SetupRefusal::TooFarAhead);
    }
    Setup::Install {
        key,
        initial: d.initial_timestamp,
    }
}
