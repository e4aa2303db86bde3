//! Shared memory left by nodes that died without closing it.

use std::path::Path;

/// Where iceoryx2 keeps its files on Linux.
const DIRS: [&str; 4] = [
    "/dev/shm",
    "/tmp/iceoryx2",
    "/tmp/iceoryx2/nodes",
    "/tmp/iceoryx2/services",
];

/// Removes the stale resources of dead nodes of this launch (through iceoryx2 itself), then
/// any file still carrying the launch's prefix. Call only once every node has stopped.
/// Returns how many files had to be removed by hand.
pub fn clean(prefix: &str) -> anyhow::Result<usize> {
    let node = transport::open_ipc_node("eyegate-launcher", Some(prefix))?;
    node.try_cleanup_dead_nodes();
    drop(node);
    let mut removed = 0;
    for dir in DIRS {
        removed += remove_prefixed(Path::new(dir), prefix)?;
    }
    Ok(removed)
}

/// Files of this launch still present (for tests and the final report).
pub fn leftovers(prefix: &str) -> Vec<String> {
    let mut found = Vec::new();
    for dir in DIRS {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with(prefix) {
                found.push(format!("{dir}/{name}"));
            }
        }
    }
    found
}

fn remove_prefixed(dir: &Path, prefix: &str) -> anyhow::Result<usize> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(0);
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        if !entry.file_name().to_string_lossy().starts_with(prefix) {
            continue;
        }
        let path = entry.path();
        let result = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        match result {
            Ok(()) => removed += 1,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => anyhow::bail!("removing {}: {e}", path.display()),
        }
    }
    Ok(removed)
}
