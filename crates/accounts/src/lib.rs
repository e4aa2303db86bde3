//! Operators' password accounts for the monitor's sign-in. Each operator's signing key (the
//! one the trust file lists for them) is kept sealed under their password: Argon2id makes
//! 64 bytes of the password and a random salt, the first 32 check the password and the
//! other 32 unseal the key. The control-room PC so holds no key a thief of its disk could
//! sign a command with, and no hash that tells a password faster than Argon2id allows.
//!
//! ```toml
//! # keys/accounts.toml, mode 600 (`eyegate keys account NAME`)
//! [operator.alice]
//! kdf = "argon2id"
//! memory_kib = 19456
//! passes = 2
//! salt = "…32 hex digits…"
//! check = "…64 hex digits…"
//! sealed = "…64 hex digits…"
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use argon2::{Algorithm, Argon2, Params, Version};
use messages::SecretKey;
use serde::{Deserialize, Serialize};

/// OWASP's password-storage setting for Argon2id: 19 MiB, 2 passes, 1 lane.
pub const MEMORY_KIB: u32 = 19 * 1024;
pub const PASSES: u32 = 2;
/// Shorter passwords are refused when an account is made.
pub const MIN_PASSWORD_CHARS: usize = 12;
/// Above this an account file is not read (a handful of operators is a few kB).
const MAX_FILE_BYTES: u64 = 1 << 20;

#[derive(Debug, thiserror::Error)]
pub enum AccountsError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: readable by group or others (mode {mode:o}); chmod 600 it")]
    Exposed { file: String, mode: u32 },
    #[error("{file}: larger than {MAX_FILE_BYTES} bytes: not an accounts file")]
    TooLarge { file: String },
    #[error("{file}: {detail}")]
    Format { file: String, detail: String },
    #[error("a password of at least {MIN_PASSWORD_CHARS} characters")]
    ShortPassword,
    #[error("the password derivation: {0}")]
    Kdf(String),
}

/// One operator's account as stored.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Account {
    pub kdf: String,
    pub memory_kib: u32,
    pub passes: u32,
    pub salt: String,
    pub check: String,
    pub sealed: String,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Accounts {
    #[serde(default)]
    pub operator: BTreeMap<String, Account>,
}

/// Argon2id's 64 bytes of `password` and `salt`: the check, then the pad.
fn derive(
    password: &str,
    salt: &[u8],
    memory_kib: u32,
    passes: u32,
) -> Result<[u8; 64], AccountsError> {
    let params = Params::new(memory_kib, passes, 1, Some(64))
        .map_err(|e| AccountsError::Kdf(e.to_string()))?;
    let mut out = [0u8; 64];
    Argon2::new(Algorithm::Argon2id, Version::V0x13, params)
        .hash_password_into(password.as_bytes(), salt, &mut out)
        .map_err(|e| AccountsError::Kdf(e.to_string()))?;
    Ok(out)
}

fn hex_bytes(text: &str) -> Option<Vec<u8>> {
    if !text.len().is_multiple_of(2) || !text.is_ascii() {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).ok())
        .collect()
}

/// Equal in time whatever the bytes: a check compared early-out would tell its prefix.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

impl Account {
    /// `secret` sealed under `password` with a fresh salt.
    pub fn seal(secret: &SecretKey, password: &str) -> Result<Account, AccountsError> {
        if password.chars().count() < MIN_PASSWORD_CHARS {
            return Err(AccountsError::ShortPassword);
        }
        let random = messages::random_bytes().map_err(|source| AccountsError::Io {
            file: "/dev/urandom".into(),
            source,
        })?;
        let salt = &random[..16];
        let out = derive(password, salt, MEMORY_KIB, PASSES)?;
        let sealed: Vec<u8> = secret
            .as_bytes()
            .iter()
            .zip(&out[32..])
            .map(|(k, p)| k ^ p)
            .collect();
        Ok(Account {
            kdf: "argon2id".into(),
            memory_kib: MEMORY_KIB,
            passes: PASSES,
            salt: messages::to_hex(salt),
            check: messages::to_hex(&out[..32]),
            sealed: messages::to_hex(&sealed),
        })
    }

    /// The key, if `password` is this account's. Takes Argon2id's time (tens of ms): call
    /// it off an async runtime's threads.
    pub fn open(&self, password: &str) -> Option<SecretKey> {
        let (salt, check, sealed) = (
            hex_bytes(&self.salt)?,
            hex_bytes(&self.check)?,
            hex_bytes(&self.sealed)?,
        );
        // A file's settings bounded: an edited one must not make a sign-in take gigabytes.
        let bounded = (8..=1 << 20).contains(&self.memory_kib) && (1..=16).contains(&self.passes);
        if self.kdf != "argon2id" || !bounded || salt.len() < 8 || sealed.len() != 32 {
            return None;
        }
        let out = derive(password, &salt, self.memory_kib, self.passes).ok()?;
        if !same(&out[..32], &check) {
            return None;
        }
        let mut key = [0u8; 32];
        for (k, (s, p)) in key.iter_mut().zip(sealed.iter().zip(&out[32..])) {
            *k = s ^ p;
        }
        Some(SecretKey::from_bytes(key))
    }
}

impl Accounts {
    /// Reads an accounts file, refusing one that others can read or that is not one.
    pub fn load(path: &Path) -> Result<Accounts, AccountsError> {
        use std::os::unix::fs::PermissionsExt;
        let file = path.display().to_string();
        let io = |source| AccountsError::Io {
            file: file.clone(),
            source,
        };
        let meta = std::fs::metadata(path).map_err(io)?;
        let mode = meta.permissions().mode();
        if mode & 0o077 != 0 {
            return Err(AccountsError::Exposed {
                file,
                mode: mode & 0o777,
            });
        }
        if meta.len() > MAX_FILE_BYTES {
            return Err(AccountsError::TooLarge { file });
        }
        let text = std::fs::read_to_string(path).map_err(io)?;
        toml::from_str(&text).map_err(|e| AccountsError::Format {
            file,
            detail: e.to_string(),
        })
    }

    /// Writes the file with mode 600, replacing it whole (a new file renamed over the old,
    /// so a reader never sees half of one).
    pub fn save(&self, path: &Path) -> Result<(), AccountsError> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let file = path.display().to_string();
        let io = |source| AccountsError::Io {
            file: file.clone(),
            source,
        };
        let text = toml::to_string(self).map_err(|e| AccountsError::Format {
            file: file.clone(),
            detail: e.to_string(),
        })?;
        let partial = path.with_extension("toml.partial");
        let _ = std::fs::remove_file(&partial);
        let mut out = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&partial)
            .map_err(io)?;
        writeln!(
            out,
            "# Operators' accounts of the monitor's sign-in: each key sealed under its \
             operator's password\n# (Argon2id). Made by `eyegate keys account NAME`; keep it \
             mode 600."
        )
        .map_err(io)?;
        out.write_all(text.as_bytes()).map_err(io)?;
        out.sync_all().map_err(io)?;
        std::fs::rename(&partial, path).map_err(io)
    }

    /// The key of `name`, if `password` is theirs.
    pub fn open(&self, name: &str, password: &str) -> Option<SecretKey> {
        self.operator.get(name)?.open(password)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_right_password_opens_the_key_and_no_other_does() {
        let key = SecretKey::from_bytes([7; 32]);
        let account = Account::seal(&key, "correct horse battery").unwrap();
        assert_eq!(
            account.open("correct horse battery").unwrap().as_bytes(),
            key.as_bytes()
        );
        assert!(account.open("correct horse batterz").is_none());
        assert!(account.open("").is_none());
        // Nothing of the key in the file.
        assert!(!account.sealed.contains(&key.to_hex()));
        // A fresh salt each time: the same key and password seal differently.
        let again = Account::seal(&key, "correct horse battery").unwrap();
        assert_ne!(again.salt, account.salt);
        assert_ne!(again.sealed, account.sealed);
    }

    #[test]
    fn an_altered_account_opens_nothing() {
        let key = SecretKey::from_bytes([9; 32]);
        let account = Account::seal(&key, "a long enough password").unwrap();
        let mut tampered = account.clone();
        tampered.check.replace_range(0..2, "00");
        if tampered.check == account.check {
            tampered.check.replace_range(0..2, "ff");
        }
        assert!(tampered.open("a long enough password").is_none());
        let mut cheap = account.clone();
        cheap.memory_kib = 8;
        assert!(cheap.open("a long enough password").is_none());
        let mut short = account;
        short.sealed.truncate(10);
        assert!(short.open("a long enough password").is_none());
    }

    #[test]
    fn short_passwords_are_refused() {
        let key = SecretKey::from_bytes([1; 32]);
        assert!(matches!(
            Account::seal(&key, "short"),
            Err(AccountsError::ShortPassword)
        ));
    }

    #[test]
    fn the_file_round_trips_and_an_exposed_one_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("eyegate-accounts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("accounts.toml");
        let key = SecretKey::from_bytes([3; 32]);
        let mut accounts = Accounts::default();
        accounts.operator.insert(
            "alice".into(),
            Account::seal(&key, "alice's long password").unwrap(),
        );
        accounts.save(&path).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        let read = Accounts::load(&path).unwrap();
        assert!(read.open("alice", "alice's long password").is_some());
        assert!(read.open("bob", "alice's long password").is_none());
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(matches!(
            Accounts::load(&path),
            Err(AccountsError::Exposed { .. })
        ));
        std::fs::write(dir.join("bad.toml"), "[operator.x]\nkdf = 1\n").unwrap();
        std::fs::set_permissions(dir.join("bad.toml"), std::fs::Permissions::from_mode(0o600))
            .unwrap();
        assert!(matches!(
            Accounts::load(&dir.join("bad.toml")),
            Err(AccountsError::Format { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
