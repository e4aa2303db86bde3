//! The authentication keys of a room (messages' auth): `operator.key` for operator commands
//! (the operators' consoles and the arbiter), `gate.key` for gate messages (the arbiter and
//! the beam interface). Each is 32 random bytes in hex, mode 600.

use std::path::Path;

use anyhow::Context;
use messages::AuthKey;

pub const ROLES: [&str; 2] = ["operator", "gate"];

/// Creates the directory (mode 700) and whichever keys are missing; returns the names made.
pub fn ensure(dir: &Path) -> anyhow::Result<Vec<String>> {
    use std::os::unix::fs::DirBuilderExt;
    if !dir.is_dir() {
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(dir)
            .with_context(|| format!("{}", dir.display()))?;
    }
    let mut made = Vec::new();
    for role in ROLES {
        let path = dir.join(format!("{role}.key"));
        if !path.exists() {
            AuthKey::generate(&path)?;
            made.push(format!("{role}.key"));
        }
        AuthKey::load(&path)?;
    }
    Ok(made)
}

/// `eyegate keys generate DIR`: refuses to replace an existing key.
pub fn generate(dir: &Path) -> anyhow::Result<()> {
    for role in ROLES {
        let path = dir.join(format!("{role}.key"));
        anyhow::ensure!(
            !path.exists(),
            "{} exists: keys are never overwritten (remove it to replace it)",
            path.display()
        );
    }
    let made = ensure(dir)?;
    println!("{}: {}", dir.display(), made.join(", "));
    println!(
        "give operator.key to the operators' consoles and the arbiter, gate.key to the arbiter and the beam interface only"
    );
    Ok(())
}
