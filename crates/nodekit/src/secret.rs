//! Files only their owner may read: a private key, a password.

use std::path::Path;

use anyhow::Context;

/// The text of a file that must be its owner's alone, refusing one that group or others can
/// read.
pub fn read_private(path: &Path) -> anyhow::Result<String> {
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(path)
        .with_context(|| format!("reading {}", path.display()))?
        .permissions()
        .mode();
    anyhow::ensure!(
        mode & 0o077 == 0,
        "{}: readable by group or others (mode {:o}); chmod 600 it",
        path.display(),
        mode & 0o777
    );
    std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))
}
