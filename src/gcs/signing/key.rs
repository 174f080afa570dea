//! Where a signing key comes from (a key file of 64 hex characters, a passphrase as MAVProxy
//! and Mission Planner derive it) and the persisted signing state: PX4's key file layout, key
//! and last stamp, written atomically.

use super::MAX_TIMESTAMP;

/// The shared secret.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(<secret>)")
    }
}

impl SigningKey {
    /// Parse the text of a key file: 64 hex characters.
    pub fn parse(text: &str) -> Result<SigningKey, String> {
        let t = text.trim();
        if t.len() != 64 || !t.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!(
                "a signing key is 64 hexadecimal characters (32 bytes); got {} characters",
                t.len()
            ));
        }
        let mut k = [0u8; 32];
        for (i, b) in k.iter_mut().enumerate() {
            *b = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
        }
        Ok(SigningKey(k))
    }

    /// Read a key file.
    pub fn from_file(path: &std::path::Path) -> Result<SigningKey, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("signing key {}: {e}", path.display()))?;
        Self::parse(&text).map_err(|e| format!("signing key {}: {e}", path.display()))
    }

    /// The key MAVProxy (`signing setup PASSPHRASE`) and Mission Planner derive from a
    /// passphrase: SHA-256 of its UTF-8 bytes, taken as given (no trimming).
    pub fn from_passphrase(passphrase: &str) -> Result<SigningKey, String> {
        use sha2::Digest;
        if passphrase.is_empty() {
            return Err("the signing passphrase is empty".into());
        }
        let digest = sha2::Sha256::digest(passphrase.as_bytes());
        let mut k = [0u8; 32];
        k.copy_from_slice(&digest);
        Ok(SigningKey(k))
    }

    /// All zero: "no key" (SETUP_SIGNING with it disables signing).
    pub fn is_zero(&self) -> bool {
        self.0.iter().all(|&b| b == 0)
    }
}

/// What the signing state file holds: PX4's `mavlink-signing-key.bin` layout, 40 bytes —
/// the 32-byte key, then the last timestamp as a little-endian u64. An all-zero key means
/// signing off (PX4 would read "zero key, non-zero stamp" as a zero key; we never sign with
/// one). Written atomically (temporary file, fsync, rename), mode 0600 on unix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SigningState {
    pub key: Option<SigningKey>,
    pub timestamp: u64,
}

/// Length of the state file.
pub const STATE_LEN: usize = 40;

impl SigningState {
    pub fn to_bytes(&self) -> [u8; STATE_LEN] {
        let mut b = [0u8; STATE_LEN];
        if let Some(k) = &self.key {
            b[..32].copy_from_slice(&k.0);
        }
        b[32..].copy_from_slice(&self.timestamp.to_le_bytes());
        b
    }

    /// Parse the file's bytes; anything but 40 bytes with a 48-bit stamp is an error.
    pub fn from_bytes(b: &[u8]) -> Result<SigningState, String> {
        if b.len() != STATE_LEN {
            return Err(format!(
                "not a signing state file: {} bytes, expected {STATE_LEN} (32-byte key + \
                 little-endian u64 timestamp, PX4's mavlink-signing-key.bin layout)",
                b.len()
            ));
        }
        let mut k = [0u8; 32];
        k.copy_from_slice(&b[..32]);
        let mut t = [0u8; 8];
        t.copy_from_slice(&b[32..]);
        let timestamp = u64::from_le_bytes(t);
        if timestamp > MAX_TIMESTAMP {
            return Err(format!(
                "not a signing state file: timestamp {timestamp:#x} does not fit 48 bits"
            ));
        }
        let key = SigningKey(k);
        Ok(SigningState {
            key: (!key.is_zero()).then_some(key),
            timestamp,
        })
    }

    /// Load `path`: `Ok(None)` if it does not exist, an error naming the file if it cannot be
    /// read or is corrupt.
    pub fn load(path: &std::path::Path) -> Result<Option<SigningState>, String> {
        match std::fs::read(path) {
            Ok(b) => Self::from_bytes(&b)
                .map(Some)
                .map_err(|e| format!("signing state {}: {e}", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(format!("signing state {}: {e}", path.display())),
        }
    }

    /// Write `path` atomically: `PATH.tmp` (created 0600 on unix), fsync, rename.
    pub fn save(&self, path: &std::path::Path) -> std::io::Result<()> {
        use std::io::Write;
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = std::path::PathBuf::from(tmp);
        let mut opts = std::fs::OpenOptions::new();
        opts.write(true).create(true).truncate(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        let result = (|| {
            let mut f = opts.open(&tmp)?;
            // A pre-existing temporary file keeps its mode through `open`: force it.
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                f.set_permissions(std::fs::Permissions::from_mode(0o600))?;
            }
            f.write_all(&self.to_bytes())?;
            f.sync_all()?;
            drop(f);
            std::fs::rename(&tmp, path)
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result.map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))
    }
}
