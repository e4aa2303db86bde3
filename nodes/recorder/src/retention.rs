//! Retention: the room's recordings in `--dir` kept within `--keep-gb` and `--keep-days` by
//! deleting the oldest closed file first, never the open one; and the free space left on
//! the disk, which the recorder's health reports before the disk fills.

use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

#[derive(Clone, Copy, Debug, Default)]
pub struct Policy {
    /// The room's recordings, the open file included, take at most this much.
    pub keep_bytes: Option<u64>,
    /// A closed file older than this (by its last write) goes.
    pub keep_age: Option<Duration>,
}

impl Policy {
    pub fn is_active(&self) -> bool {
        self.keep_bytes.is_some() || self.keep_age.is_some()
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Deleted {
    pub path: PathBuf,
    pub bytes: u64,
    pub why: String,
}

struct Closed {
    path: PathBuf,
    bytes: u64,
    modified: SystemTime,
}

/// This room's recordings (`<room>-<UTC>-<NNN>.mcap`) in `dir`: the closed ones oldest first,
/// and the bytes of all of them.
fn recordings(dir: &Path, room: &str, open: &Path) -> std::io::Result<(Vec<Closed>, u64)> {
    let mut closed = Vec::new();
    let mut total = 0;
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        // `.recovered.mcap` and other files are a person's, not the recorder's to delete.
        if !recording::remote::is_rooms_recording(&name, room) {
            continue;
        }
        let meta = entry.metadata()?;
        total += meta.len();
        let path = entry.path();
        if path == open {
            continue;
        }
        closed.push(Closed {
            path,
            bytes: meta.len(),
            modified: meta.modified()?,
        });
    }
    closed.sort_by(|a, b| a.modified.cmp(&b.modified).then(a.path.cmp(&b.path)));
    Ok((closed, total))
}

/// Deletes what the policy no longer keeps, oldest first; what was deleted, in order.
pub fn enforce(
    dir: &Path,
    room: &str,
    open: &Path,
    policy: &Policy,
    now: SystemTime,
) -> std::io::Result<Vec<Deleted>> {
    if !policy.is_active() {
        return Ok(Vec::new());
    }
    let (closed, mut total) = recordings(dir, room, open)?;
    let mut deleted = Vec::new();
    for file in closed {
        let age = now.duration_since(file.modified).unwrap_or_default();
        let why = match (policy.keep_age, policy.keep_bytes) {
            (Some(keep), _) if age > keep => format!(
                "older than {:.1} days ({:.1} days)",
                keep.as_secs_f64() / 86_400.0,
                age.as_secs_f64() / 86_400.0
            ),
            (_, Some(keep)) if total > keep => format!(
                "the room's recordings over {:.2} GB ({:.2} GB)",
                keep as f64 / 1e9,
                total as f64 / 1e9
            ),
            _ => continue,
        };
        std::fs::remove_file(&file.path)?;
        total -= file.bytes;
        deleted.push(Deleted {
            path: file.path,
            bytes: file.bytes,
            why,
        });
    }
    Ok(deleted)
}

/// Bytes free to an unprivileged writer on the file system of `dir`.
pub fn free_bytes(dir: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let path = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    // SAFETY: a NUL-terminated path and a zeroed out-struct that statvfs fills.
    let mut stat: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: as above; the pointers live across the call.
    if unsafe { libc::statvfs(path.as_ptr(), &mut stat) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(stat.f_bavail as u64 * stat.f_frsize as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scratch folder with files of `sizes`, the first the oldest (a minute apart).
    fn folder(tag: &str, names: &[(&str, usize)]) -> (PathBuf, SystemTime) {
        let dir = std::env::temp_dir().join(format!("retention-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let start = SystemTime::now() - Duration::from_secs(3600);
        for (i, (name, size)) in names.iter().enumerate() {
            let path = dir.join(name);
            std::fs::write(&path, vec![0u8; *size]).unwrap();
            let file = std::fs::File::options().write(true).open(&path).unwrap();
            file.set_modified(start + Duration::from_secs(60 * i as u64))
                .unwrap();
        }
        (dir, start)
    }

    fn left(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    const A: &str = "room1-20261221T100000Z-000.mcap";
    const B: &str = "room1-20261221T100100Z-001.mcap";
    const C: &str = "room1-20261221T100200Z-002.mcap";

    #[test]
    fn over_the_size_the_oldest_closed_files_go_first_never_the_open_one() {
        let (dir, _) = folder(
            "size",
            &[
                (A, 1000),
                ("room2-20261221T100000Z-000.mcap", 5000),
                ("room1-notes.mcap", 5000),
                (B, 1000),
                (C, 3000),
            ],
        );
        let policy = Policy {
            keep_bytes: Some(3500),
            keep_age: None,
        };
        // C is open and alone is within the bound after A and B go.
        let gone = enforce(&dir, "room1", &dir.join(C), &policy, SystemTime::now()).unwrap();
        let names: Vec<&str> = gone
            .iter()
            .map(|d| d.path.file_name().unwrap().to_str().unwrap())
            .collect();
        assert_eq!(names, [A, B]);
        assert_eq!(gone[0].bytes, 1000);
        assert!(gone[0].why.contains("over"), "{}", gone[0].why);
        // Another room's files and a person's are not the recorder's to delete.
        assert_eq!(
            left(&dir),
            [
                "room1-20261221T100200Z-002.mcap",
                "room1-notes.mcap",
                "room2-20261221T100000Z-000.mcap"
            ]
        );
        // Even over the bound the open file stays.
        let tight = Policy {
            keep_bytes: Some(10),
            keep_age: None,
        };
        assert!(
            enforce(&dir, "room1", &dir.join(C), &tight, SystemTime::now())
                .unwrap()
                .is_empty()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn past_the_age_closed_files_go() {
        let (dir, start) = folder("age", &[(A, 10), (B, 10), (C, 10)]);
        let policy = Policy {
            keep_bytes: None,
            keep_age: Some(Duration::from_secs(90)),
        };
        // Two minutes after A was written: A is 120 s old, B 60 s.
        let now = start + Duration::from_secs(120);
        let gone = enforce(&dir, "room1", &dir.join(C), &policy, now).unwrap();
        assert_eq!(gone.len(), 1);
        assert!(gone[0].path.ends_with(A));
        assert!(gone[0].why.contains("older than"), "{}", gone[0].why);
        assert_eq!(left(&dir), [B, C]);
        // No policy, nothing deleted.
        let none = enforce(&dir, "room1", &dir.join(C), &Policy::default(), now).unwrap();
        assert!(none.is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_free_space_of_a_folder_is_read() {
        assert!(free_bytes(&std::env::temp_dir()).unwrap() > 0);
        assert!(free_bytes(Path::new("/no/such/folder")).is_err());
    }
}
