//! Authentication of the two safety messages (DESIGN §6): operator commands to the arbiter
//! and the arbiter's gate verdicts to the beam interface. Each carries an HMAC-SHA256 over
//! a domain tag, the room and every other field, under a key from a file that only the
//! parties hold: the operator key (operators' consoles and the arbiter), the gate key (the
//! arbiter and the beam interface). A forged or altered message fails the check; a command
//! replayed from another room fails it too; replay within a room is the receiver's to
//! refuse (the command's time and nonce).
//!
//! A key file holds 64 hexadecimal digits (32 bytes) on one line and must not be readable
//! by group or others.

use std::fmt;
use std::path::Path;

use hmac::{Hmac, Mac};
use sha2::Sha256;

use crate::command::OperatorCommand;
use crate::gate::Gate;
use crate::names::Room;

/// A 32-byte secret. Its `Debug` never prints it.
#[derive(Clone, PartialEq, Eq)]
pub struct AuthKey([u8; 32]);

impl fmt::Debug for AuthKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("AuthKey(..)")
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

impl AuthKey {
    pub fn from_bytes(bytes: [u8; 32]) -> AuthKey {
        AuthKey(bytes)
    }

    /// Parses 64 hex digits (surrounding whitespace allowed).
    pub fn from_hex(text: &str) -> Option<AuthKey> {
        let text = text.trim();
        if text.len() != 64 || !text.is_ascii() {
            return None;
        }
        let mut bytes = [0u8; 32];
        for (i, byte) in bytes.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(AuthKey(bytes))
    }

    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Reads a key file, refusing one that others can read.
    pub fn load(path: &Path) -> Result<AuthKey, KeyError> {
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
        AuthKey::from_hex(&text).ok_or(KeyError::Format { file })
    }

    /// A fresh key from the kernel's random source, written with mode 600 (refusing to
    /// overwrite an existing file).
    pub fn generate(path: &Path) -> Result<AuthKey, KeyError> {
        use std::io::{Read, Write};
        use std::os::unix::fs::OpenOptionsExt;
        let file = path.display().to_string();
        let write = |source| KeyError::Write {
            file: file.clone(),
            source,
        };
        let mut bytes = [0u8; 32];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut bytes))
            .map_err(write)?;
        let key = AuthKey(bytes);
        let mut out = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(path)
            .map_err(write)?;
        writeln!(out, "{}", key.to_hex()).map_err(write)?;
        Ok(key)
    }

    fn mac(&self, domain: &str, room: &Room, body: &[u8]) -> Hmac<Sha256> {
        // Any key length is valid for HMAC.
        let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(&self.0)
            .unwrap_or_else(|_| unreachable!("HMAC takes keys of any length"));
        for part in [domain.as_bytes(), room.as_str().as_bytes()] {
            mac.update(&(part.len() as u32).to_le_bytes());
            mac.update(part);
        }
        mac.update(body);
        mac
    }
}

/// A message that carries its own MAC: signed over its wire bytes with the MAC zeroed.
trait Signed: crate::wire::Message + Clone {
    const DOMAIN: &'static str;
    fn mac_mut(&mut self) -> &mut [u8; 32];

    fn mac_over(&self, key: &AuthKey, room: &Room) -> Hmac<Sha256> {
        let mut unsigned = self.clone();
        *unsigned.mac_mut() = [0; 32];
        key.mac(Self::DOMAIN, room, &crate::wire::encode(&unsigned))
    }
}

impl Signed for Gate {
    const DOMAIN: &'static str = "eyegate/gate/v1";
    fn mac_mut(&mut self) -> &mut [u8; 32] {
        &mut self.mac
    }
}

impl Signed for OperatorCommand {
    const DOMAIN: &'static str = "eyegate/command/v1";
    fn mac_mut(&mut self) -> &mut [u8; 32] {
        &mut self.mac
    }
}

impl Gate {
    /// Sets the MAC for `room` under the gate key.
    pub fn sign(&mut self, key: &AuthKey, room: &Room) {
        self.mac = self.mac_over(key, room).finalize().into_bytes().into();
    }

    /// Whether the MAC is the gate key's for `room` (in constant time).
    pub fn verify(&self, key: &AuthKey, room: &Room) -> bool {
        self.mac_over(key, room).verify_slice(&self.mac).is_ok()
    }
}

impl OperatorCommand {
    /// Sets the MAC for `room` under the operator key.
    pub fn sign(&mut self, key: &AuthKey, room: &Room) {
        self.mac = self.mac_over(key, room).finalize().into_bytes().into();
    }

    /// Whether the MAC is the operator key's for `room` (in constant time).
    pub fn verify(&self, key: &AuthKey, room: &Room) -> bool {
        self.mac_over(key, room).verify_slice(&self.mac).is_ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::command::Command;
    use crate::gate::{ArbiterMode, GateState, ReasonSet};

    fn key(byte: u8) -> AuthKey {
        AuthKey::from_bytes([byte; 32])
    }

    fn gate() -> Gate {
        Gate {
            seq: 7,
            state: GateState::Enable,
            mode: ArbiterMode::Enabled,
            reasons: ReasonSet::EMPTY,
            produced_ns: 1_000,
            valid_until_ns: 9_000,
            stamp: None,
            calibration_id: Default::default(),
            plan_id: Default::default(),
            mac: [0; 32],
        }
    }

    #[test]
    fn a_signed_gate_verifies_and_any_change_breaks_it() {
        let room = Room::new("room1").unwrap();
        let mut g = gate();
        g.sign(&key(1), &room);
        assert!(g.verify(&key(1), &room));
        assert!(!g.verify(&key(2), &room), "another key");
        assert!(
            !g.verify(&key(1), &Room::new("room2").unwrap()),
            "another room"
        );
        let mut forged = g.clone();
        forged.valid_until_ns += 1;
        assert!(!forged.verify(&key(1), &room), "altered validity");
        let mut unsigned = gate();
        unsigned.state = GateState::Enable;
        assert!(!unsigned.verify(&key(1), &room), "no MAC");
    }

    #[test]
    fn a_command_is_bound_to_its_fields() {
        let room = Room::new("room1").unwrap();
        let mut c = OperatorCommand {
            operator: "physicist".into(),
            command: Command::Arm,
            issued_ns: 5,
            nonce: 42,
            mac: [0; 32],
        };
        c.sign(&key(3), &room);
        assert!(c.verify(&key(3), &room));
        let mut other = c.clone();
        other.command = Command::ResetLatch;
        assert!(!other.verify(&key(3), &room));
        let mut other = c.clone();
        other.nonce = 43;
        assert!(!other.verify(&key(3), &room));
    }

    #[test]
    fn key_files_round_trip_and_exposed_ones_are_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("eyegate-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("gate.key");
        let _ = std::fs::remove_file(&path);
        let made = AuthKey::generate(&path).unwrap();
        assert_eq!(AuthKey::load(&path).unwrap(), made);
        assert!(AuthKey::generate(&path).is_err(), "never overwrites a key");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let error = AuthKey::load(&path).unwrap_err().to_string();
        assert!(error.contains("chmod 600"), "{error}");
        std::fs::write(dir.join("bad.key"), "xyz\n").unwrap();
        std::fs::set_permissions(dir.join("bad.key"), std::fs::Permissions::from_mode(0o600))
            .unwrap();
        let error = AuthKey::load(&dir.join("bad.key")).unwrap_err().to_string();
        assert!(error.contains("64 hexadecimal digits"), "{error}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
