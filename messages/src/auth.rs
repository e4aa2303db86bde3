//! Keys of a room (docs/design.md §6, the gate-integrity contract): every producer on the bus holds
//! its own Ed25519 private key, and every consumer only the room's trust file of public
//! keys (`trust.rs`). A private key file holds the 32-byte seed as 64 hexadecimal digits on
//! one line and must not be readable by group or others.

use std::fmt;
use std::path::Path;

/// A 32-byte secret (an Ed25519 seed). Its `Debug` never prints it.
#[derive(Clone, PartialEq, Eq)]
pub struct SecretKey([u8; 32]);

impl fmt::Debug for SecretKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SecretKey(..)")
    }
}

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("{file}: cannot read the key: {source}")]
    Read {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: a key is 64 hexadecimal digits on one line")]
    Format { file: String },
    #[error("{file}: readable by group or others (mode {mode:o}); chmod 600 it")]
    Exposed { file: String, mode: u32 },
    #[error("{file}: cannot write the key: {source}")]
    Write {
        file: String,
        #[source]
        source: std::io::Error,
    },
}

/// Parses 64 hex digits into 32 bytes (surrounding whitespace allowed).
pub fn parse_hex32(text: &str) -> Option<[u8; 32]> {
    let text = text.trim();
    if text.len() != 64 || !text.is_ascii() {
        return None;
    }
    let mut bytes = [0u8; 32];
    for (i, byte) in bytes.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(bytes)
}

pub fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// 32 bytes from the kernel's random source.
pub fn random_bytes() -> std::io::Result<[u8; 32]> {
    use std::io::Read;
    let mut bytes = [0u8; 32];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes)
}

impl SecretKey {
    pub fn from_bytes(bytes: [u8; 32]) -> SecretKey {
        SecretKey(bytes)
    }

    pub fn from_hex(text: &str) -> Option<SecretKey> {
        parse_hex32(text).map(SecretKey)
    }

    pub fn to_hex(&self) -> String {
        to_hex(&self.0)
    }

    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// The password this key's holder gives a launched router (Zenoh's user/password
    /// authentication): derived, so a node needs no second secret, and one-way, so a
    /// router's users file reveals no signing key.
    pub fn bus_password(&self, room: &str) -> String {
        use sha2::{Digest, Sha256};
        let mut hash = Sha256::new();
        hash.update(b"eyegate bus password v1\0");
        hash.update(room.as_bytes());
        hash.update(b"\0");
        hash.update(self.0);
        to_hex(&hash.finalize())
    }

    /// Reads a key file, refusing one that others can read.
    pub fn load(path: &Path) -> Result<SecretKey, KeyError> {
        use std::os::unix::fs::PermissionsExt;
        let file = path.display().to_string();
        let read = |source| KeyError::Read {
            file: file.clone(),
            source,
        };
        let mode = std::fs::metadata(path).map_err(read)?.permissions().mode();
        if mode & 0o077 != 0 {
            return Err(KeyError::Exposed {
                file,
                mode: mode & 0o777,
            });
        }
        let text = std::fs::read_to_string(path).map_err(read)?;
        SecretKey::from_hex(&text).ok_or(KeyError::Format { file })
    }

    /// A fresh key from the kernel's random source, written with mode 600 (refusing to
    /// overwrite an existing file).
    pub fn generate(path: &Path) -> Result<SecretKey, KeyError> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let file = path.display().to_string();
        let write = |source| KeyError::Write {
            file: file.clone(),
            source,
        };
        let key = SecretKey(random_bytes().map_err(write)?);
        let mut out = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(path)
            .map_err(write)?;
        writeln!(out, "{}", key.to_hex()).map_err(write)?;
        Ok(key)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_passwords_differ_by_key_and_room() {
        let a = SecretKey::from_bytes([1; 32]);
        let b = SecretKey::from_bytes([2; 32]);
        assert_eq!(a.bus_password("room1"), a.bus_password("room1"));
        assert_ne!(a.bus_password("room1"), b.bus_password("room1"));
        assert_ne!(a.bus_password("room1"), a.bus_password("room2"));
        assert_eq!(a.bus_password("room1").len(), 64);
        assert!(!a.bus_password("room1").contains(&a.to_hex()));
    }

    #[test]
    fn key_files_round_trip_and_exposed_ones_are_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("eyegate-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("solver.key");
        let _ = std::fs::remove_file(&path);
        let made = SecretKey::generate(&path).unwrap();
        assert_eq!(SecretKey::load(&path).unwrap(), made);
        assert!(
            SecretKey::generate(&path).is_err(),
            "never overwrites a key"
        );
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let error = SecretKey::load(&path).unwrap_err().to_string();
        assert!(error.contains("chmod 600"), "{error}");
        std::fs::write(dir.join("bad.key"), "xyz\n").unwrap();
        std::fs::set_permissions(dir.join("bad.key"), std::fs::Permissions::from_mode(0o600))
            .unwrap();
        let error = SecretKey::load(&dir.join("bad.key"))
            .unwrap_err()
            .to_string();
        assert!(error.contains("64 hexadecimal digits"), "{error}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
