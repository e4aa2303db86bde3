//! Closed recordings taken from another host over the bus (docs/recording.md, "From another
//! host"). The recorder answers an index of its closed files, each with its SHA-256, sealed
//! with its own key around the asker's nonce (a replayed or forged index is refused); the
//! asker then takes a file in chunks and keeps it only when what arrived hashes to the
//! index's SHA-256. Nothing here knows Zenoh: the asking is a closure.

use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use messages::{Names, Signer, Trust};

/// Bytes of one chunk at most. The recorder's loopback link is a low-latency one, which
/// does not fragment: an answer of 49,100 bytes never arrived and broke the link
/// (crates/transport/tests/bus.rs); 32 KiB keeps well below.
pub const CHUNK_BYTES: u64 = 32 * 1024;
/// Files one index lists at most, newest first.
pub const MAX_LISTED: usize = 400;
/// Bytes of an index's body at most, as of a chunk (the oldest files are left off to fit).
pub const MAX_INDEX_BYTES: usize = CHUNK_BYTES as usize;
/// Tries of one chunk before the download fails: a lossy link loses a reply now and then.
const CHUNK_TRIES: u32 = 3;

/// One closed recording as the recorder lists it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Listed {
    pub name: String,
    pub bytes: u64,
    /// Hex; `None` while the recorder is still hashing the file.
    pub sha256: Option<String>,
    /// Its last write, ns since the Unix epoch.
    pub modified_ns: i64,
}

/// The recorder's answer to one asker.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Index {
    /// The asker's, echoed inside the seal.
    pub nonce: String,
    /// The recorder's host, for the page.
    pub host: String,
    pub files: Vec<Listed>,
}

#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("asking the recorder for {key}: {error}")]
    Ask { key: String, error: String },
    #[error("the recorder's index refused: {0}")]
    Index(String),
    #[error("{0:?} is not the name of a recording")]
    BadName(String),
    #[error("{0}: the recorder lists no such closed recording")]
    NotListed(String),
    #[error("{0}: the recorder is still computing its SHA-256; ask again shortly")]
    NotHashed(String),
    #[error("{name}: {got} bytes arrived for offset {offset}, {want} expected")]
    BadChunk {
        name: String,
        offset: u64,
        got: usize,
        want: u64,
    },
    #[error(
        "{name}: what arrived has SHA-256 {got}, the recorder's is {want}: altered on the way, \
         not kept"
    )]
    Altered {
        name: String,
        got: String,
        want: String,
    },
    #[error(
        "{path}: already here and not the recorder's file (SHA-256 {got}, listed {want}); not overwritten"
    )]
    Differs {
        path: PathBuf,
        got: String,
        want: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RemoteError + '_ {
    move |source| RemoteError::Io {
        path: path.to_owned(),
        source,
    }
}

/// A recording's file name as the recorder writes it, and nothing that could leave its
/// folder or mean more than one key on the bus.
pub fn is_recording_name(name: &str) -> bool {
    name.len() <= 160
        && name.ends_with(".mcap")
        && !name.starts_with('.')
        && !name.contains("..")
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

/// The recorder's own files of `room` (`<room>-<UTC>-<NNN>.mcap`), not a person's.
pub fn is_rooms_recording(name: &str, room: &str) -> bool {
    let Some(stamp) = name
        .strip_prefix(room)
        .and_then(|n| n.strip_prefix('-'))
        .and_then(|n| n.strip_suffix(".mcap"))
    else {
        return false;
    };
    stamp
        .chars()
        .all(|c| c.is_ascii_digit() || c == 'T' || c == 'Z' || c == '-')
}

/// A fresh nonce for one index query.
pub fn new_nonce() -> std::io::Result<String> {
    Ok(messages::to_hex(&messages::random_bytes()?[..16]))
}

/// The index sealed, its oldest files left off until it fits [`MAX_INDEX_BYTES`].
pub fn seal_index(
    signer: &Signer,
    names: &Names,
    seq: u64,
    sent_ns: i64,
    index: &Index,
) -> Vec<u8> {
    let mut index = index.clone();
    let mut body = serde_json::to_vec(&index).unwrap_or_default();
    while body.len() > MAX_INDEX_BYTES && !index.files.is_empty() {
        let keep = index.files.len() * MAX_INDEX_BYTES / body.len();
        index.files.truncate(keep.min(index.files.len() - 1));
        body = serde_json::to_vec(&index).unwrap_or_default();
    }
    signer.seal(&names.recordings_index_sealed(), seq, sent_ns, &body)
}

/// The index in `payload` if the room's recorder sealed it for `nonce`.
pub fn open_index(
    trust: &Trust,
    names: &Names,
    payload: &[u8],
    nonce: &str,
) -> Result<Index, RemoteError> {
    let opened = trust
        .verify(&names.recordings_index_sealed(), payload)
        .map_err(|e| RemoteError::Index(e.to_string()))?;
    let index: Index = serde_json::from_slice(opened.body)
        .map_err(|e| RemoteError::Index(format!("not an index: {e}")))?;
    if index.nonce != nonce {
        return Err(RemoteError::Index(
            "it answers another question (nonce): a replay".into(),
        ));
    }
    if let Some(bad) = index.files.iter().find(|f| !is_recording_name(&f.name)) {
        return Err(RemoteError::Index(format!("it lists {:?}", bad.name)));
    }
    Ok(index)
}

/// Asks the recorder for its index through `ask`, with a nonce of its own.
pub fn ask_index<A>(mut ask: A, trust: &Trust, names: &Names) -> Result<Index, RemoteError>
where
    A: FnMut(&str) -> Result<Vec<u8>, String>,
{
    let nonce = new_nonce().map_err(|e| RemoteError::Index(format!("no nonce: {e}")))?;
    let key = names.recordings_index(&nonce);
    let payload = ask(&key).map_err(|error| RemoteError::Ask { key, error })?;
    open_index(trust, names, &payload, &nonce)
}

fn hex_of(digest: impl AsRef<[u8]>) -> String {
    messages::to_hex(digest.as_ref())
}

pub fn sha256_file(path: &Path) -> Result<String, RemoteError> {
    let mut file = File::open(path).map_err(io(path))?;
    let mut hasher = Sha256::new();
    let mut buffer = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buffer).map_err(io(path))?;
        if n == 0 {
            break;
        }
        hasher.update(&buffer[..n]);
    }
    Ok(hex_of(hasher.finalize()))
}

/// The recorder's side: its room's closed recordings in `dir` and their hashes, each file
/// hashed once (by name, size and last write).
pub struct Catalogue {
    dir: PathBuf,
    room: String,
    hashed: HashMap<String, (u64, SystemTime, String)>,
}

impl Catalogue {
    pub fn new(dir: &Path, room: &str) -> Catalogue {
        Catalogue {
            dir: dir.to_owned(),
            room: room.to_owned(),
            hashed: HashMap::new(),
        }
    }

    /// The closed recordings (all but those still `open`, or being closed), newest first;
    /// with `hash`, files not hashed yet are hashed now (else listed without their hash).
    pub fn list(&mut self, open: &[PathBuf], hash: bool) -> Result<Vec<Listed>, RemoteError> {
        let mut files = Vec::new();
        for entry in std::fs::read_dir(&self.dir).map_err(io(&self.dir))? {
            let Ok(entry) = entry else { continue };
            let name = entry.file_name().to_string_lossy().into_owned();
            let path = entry.path();
            if !is_rooms_recording(&name, &self.room) || open.contains(&path) {
                continue;
            }
            let Ok(meta) = entry.metadata() else { continue };
            let Ok(modified) = meta.modified() else {
                continue;
            };
            files.push((name, meta.len(), modified));
        }
        self.hashed
            .retain(|name, _| files.iter().any(|(n, _, _)| n == name));
        files.sort_by(|a, b| b.2.cmp(&a.2).then(b.0.cmp(&a.0)));
        files.truncate(MAX_LISTED);
        let mut listed = Vec::with_capacity(files.len());
        for (name, bytes, modified) in files {
            let known = self
                .hashed
                .get(&name)
                .filter(|(b, m, _)| *b == bytes && *m == modified)
                .map(|(_, _, sha)| sha.clone());
            let sha256 = match known {
                Some(sha) => Some(sha),
                None if hash => {
                    let sha = sha256_file(&self.dir.join(&name))?;
                    self.hashed
                        .insert(name.clone(), (bytes, modified, sha.clone()));
                    Some(sha)
                }
                None => None,
            };
            let modified_ns = modified
                .duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as i64);
            listed.push(Listed {
                name,
                bytes,
                sha256,
                modified_ns,
            });
        }
        Ok(listed)
    }

    /// Up to [`CHUNK_BYTES`] of a closed recording from `offset`.
    pub fn chunk(&self, name: &str, offset: u64, open: &[PathBuf]) -> Result<Vec<u8>, String> {
        let path = self.dir.join(name);
        if !is_rooms_recording(name, &self.room) || open.contains(&path) {
            return Err(format!("{name}: not a closed recording of this room"));
        }
        let mut file = File::open(&path).map_err(|e| format!("{name}: {e}"))?;
        let bytes = file.metadata().map_err(|e| format!("{name}: {e}"))?.len();
        if offset >= bytes {
            return Err(format!("{name}: offset {offset} is past its {bytes} bytes"));
        }
        let want = CHUNK_BYTES.min(bytes - offset) as usize;
        let mut chunk = vec![0u8; want];
        file.seek(SeekFrom::Start(offset))
            .and_then(|_| file.read_exact(&mut chunk))
            .map_err(|e| format!("{name}: {e}"))?;
        Ok(chunk)
    }
}

/// What a download did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Fetched {
    pub path: PathBuf,
    /// Already here with the recorder's SHA-256: nothing was fetched.
    pub already_here: bool,
    /// Chunks asked again after a lost or failed answer.
    pub retried: u32,
}

/// Takes `listed` into `dir` chunk by chunk through `ask` (a key to the answer's bytes),
/// through a hidden `.part` file renamed into place only when its SHA-256 is the index's.
/// `progress` hears the bytes so far.
pub fn download<A, P>(
    mut ask: A,
    names: &Names,
    listed: &Listed,
    dir: &Path,
    mut progress: P,
) -> Result<Fetched, RemoteError>
where
    A: FnMut(&str) -> Result<Vec<u8>, String>,
    P: FnMut(u64, u64),
{
    let name = &listed.name;
    if !is_recording_name(name) {
        return Err(RemoteError::BadName(name.clone()));
    }
    let want = listed
        .sha256
        .clone()
        .ok_or_else(|| RemoteError::NotHashed(name.clone()))?;
    let path = dir.join(name);
    if path.exists() {
        let got = sha256_file(&path)?;
        return if got == want {
            Ok(Fetched {
                path,
                already_here: true,
                retried: 0,
            })
        } else {
            Err(RemoteError::Differs { path, got, want })
        };
    }
    let part = dir.join(format!(".{name}.part"));
    let result = (|| {
        let mut file = File::create(&part).map_err(io(&part))?;
        let mut hasher = Sha256::new();
        let mut offset = 0u64;
        let mut retried = 0;
        while offset < listed.bytes {
            let key = names.recording_chunk(name, offset);
            let expected = CHUNK_BYTES.min(listed.bytes - offset);
            let mut tries = 0;
            let chunk = loop {
                tries += 1;
                match ask(&key) {
                    Ok(chunk) => break chunk,
                    Err(error) if tries >= CHUNK_TRIES => {
                        return Err(RemoteError::Ask { key, error });
                    }
                    Err(_) => retried += 1,
                }
            };
            if chunk.len() as u64 != expected {
                return Err(RemoteError::BadChunk {
                    name: name.clone(),
                    offset,
                    got: chunk.len(),
                    want: expected,
                });
            }
            hasher.update(&chunk);
            file.write_all(&chunk).map_err(io(&part))?;
            offset += expected;
            progress(offset, listed.bytes);
        }
        let got = hex_of(hasher.finalize());
        if got != want {
            return Err(RemoteError::Altered {
                name: name.clone(),
                got,
                want,
            });
        }
        file.sync_all().map_err(io(&part))?;
        Ok(retried)
    })();
    match result {
        Ok(retried) => {
            std::fs::rename(&part, &path).map_err(io(&path))?;
            Ok(Fetched {
                path,
                already_here: false,
                retried,
            })
        }
        Err(e) => {
            let _ = std::fs::remove_file(&part);
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use messages::{Role, Room, SecretKey};

    fn names() -> Names {
        Names::new(Room::new("ward").unwrap())
    }

    fn folder(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("eyegate-remote-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A recorder's folder with one closed file of `bytes` and one open.
    fn recorder(tag: &str, bytes: usize) -> (Catalogue, Vec<PathBuf>, Vec<u8>) {
        let dir = folder(tag);
        let data: Vec<u8> = (0..bytes).map(|i| (i * 7 + i / 1000) as u8).collect();
        std::fs::write(dir.join("ward-20261224T010000Z-000.mcap"), &data).unwrap();
        let open = dir.join("ward-20261224T020000Z-001.mcap");
        std::fs::write(&open, b"growing").unwrap();
        std::fs::write(dir.join("notes.mcap"), b"a person's").unwrap();
        (Catalogue::new(&dir, "ward"), vec![open], data)
    }

    #[test]
    fn the_catalogue_lists_closed_files_of_the_room_only_and_hashes_each_once() {
        let (mut catalogue, open, data) = recorder("list", 1000);
        let unhashed = catalogue.list(&open, false).unwrap();
        assert_eq!(unhashed.len(), 1);
        assert_eq!(unhashed[0].sha256, None);
        let listed = catalogue.list(&open, true).unwrap();
        assert_eq!(listed[0].name, "ward-20261224T010000Z-000.mcap");
        assert_eq!(listed[0].bytes, 1000);
        assert_eq!(listed[0].sha256, Some(hex_of(Sha256::digest(&data))));
        // Hashed once: listed again unhashed-allowed, the hash is still there.
        assert_eq!(catalogue.list(&open, false).unwrap(), listed);
        assert!(
            catalogue
                .chunk("ward-20261224T020000Z-001.mcap", 0, &open)
                .is_err()
        );
        assert!(catalogue.chunk("notes.mcap", 0, &open).is_err());
        assert!(
            catalogue
                .chunk("ward-20261224T010000Z-000.mcap", 1000, &open)
                .is_err()
        );
    }

    fn fetch_into(
        tag: &str,
        catalogue: &Catalogue,
        listed: &Listed,
        mut alter: impl FnMut(u64, &mut Vec<u8>) -> Result<(), String>,
    ) -> (PathBuf, Result<Fetched, RemoteError>) {
        let into = folder(&format!("{tag}-into"));
        let names = names();
        let prefix = names.recording_chunk(&listed.name, 0);
        let prefix = prefix.trim_end_matches('0');
        let mut seen = Vec::new();
        let result = download(
            |key| {
                let offset: u64 = key.strip_prefix(prefix).unwrap().parse().unwrap();
                let mut chunk = catalogue.chunk(&listed.name, offset, &[])?;
                alter(offset, &mut chunk)?;
                Ok(chunk)
            },
            &names,
            listed,
            &into,
            |done, total| seen.push((done, total)),
        );
        if result.is_ok() {
            assert_eq!(seen.last(), Some(&(listed.bytes, listed.bytes)));
        }
        (into, result)
    }

    #[test]
    fn a_file_of_several_chunks_arrives_whole_and_hashes_the_same() {
        let bytes = (CHUNK_BYTES * 2 + 12_345) as usize;
        let (mut catalogue, open, data) = recorder("whole", bytes);
        let listed = catalogue.list(&open, true).unwrap().remove(0);
        let (into, result) = fetch_into("whole", &catalogue, &listed, |_, _| Ok(()));
        let fetched = result.unwrap();
        assert!(!fetched.already_here);
        assert_eq!(std::fs::read(&fetched.path).unwrap(), data);
        assert_eq!(
            sha256_file(&fetched.path).unwrap(),
            listed.sha256.clone().unwrap()
        );
        // No part file is left; a second fetch finds it here.
        assert_eq!(std::fs::read_dir(&into).unwrap().count(), 1);
        let again = download(
            |_| Err("not asked".into()),
            &names(),
            &listed,
            &into,
            |_, _| {},
        );
        assert!(again.unwrap().already_here);
    }

    #[test]
    fn an_altered_byte_is_refused_and_nothing_is_kept() {
        let (mut catalogue, open, _) = recorder("altered", (CHUNK_BYTES + 10) as usize);
        let listed = catalogue.list(&open, true).unwrap().remove(0);
        let (into, result) = fetch_into("altered", &catalogue, &listed, |offset, chunk| {
            if offset > 0 {
                chunk[3] ^= 1;
            }
            Ok(())
        });
        assert!(
            matches!(result, Err(RemoteError::Altered { .. })),
            "{result:?}"
        );
        assert_eq!(std::fs::read_dir(&into).unwrap().count(), 0);
        // A short chunk is refused at once.
        let (_, result) = fetch_into("short", &catalogue, &listed, |_, chunk| {
            chunk.pop();
            Ok(())
        });
        assert!(
            matches!(result, Err(RemoteError::BadChunk { .. })),
            "{result:?}"
        );
    }

    #[test]
    fn a_lost_answer_is_asked_again_and_a_link_gone_fails_the_download() {
        let (mut catalogue, open, _) = recorder("lost", (CHUNK_BYTES * 3) as usize);
        let listed = catalogue.list(&open, true).unwrap().remove(0);
        let mut lost = 0;
        let (_, result) = fetch_into("lost", &catalogue, &listed, |offset, _| {
            if offset == CHUNK_BYTES && lost < 2 {
                lost += 1;
                return Err("timed out".into());
            }
            Ok(())
        });
        assert_eq!(result.unwrap().retried, 2);
        let (into, result) = fetch_into("gone", &catalogue, &listed, |offset, _| {
            if offset > 0 {
                return Err("timed out".into());
            }
            Ok(())
        });
        assert!(matches!(result, Err(RemoteError::Ask { .. })), "{result:?}");
        assert_eq!(std::fs::read_dir(&into).unwrap().count(), 0);
    }

    #[test]
    fn only_the_recorders_index_for_this_nonce_is_taken() {
        let names = names();
        let room = names.room().clone();
        let recorder = SecretKey::from_bytes([7; 32]);
        let other = SecretKey::from_bytes([9; 32]);
        let signer = Signer::new("recorder", room.clone(), &recorder, 1);
        let mut trust = Trust::new(room.clone());
        let public = signer.public_key();
        trust.add(
            "recorder",
            Role::Node,
            public,
            vec!["recordings/index".into()],
        );
        let solver = Signer::new("solver", room.clone(), &other, 1);
        trust.add(
            "solver",
            Role::Node,
            solver.public_key(),
            vec!["gaze".into()],
        );
        let index = Index {
            nonce: "abc".into(),
            host: "treatment".into(),
            files: vec![Listed {
                name: "ward-20261224T010000Z-000.mcap".into(),
                bytes: 3,
                sha256: Some("00".into()),
                modified_ns: 0,
            }],
        };
        let sealed = seal_index(&signer, &names, 1, 0, &index);
        assert_eq!(open_index(&trust, &names, &sealed, "abc").unwrap(), index);
        // Replayed to another asker.
        assert!(open_index(&trust, &names, &sealed, "def").is_err());
        // Sealed by a node that may not publish an index.
        let forged = seal_index(&solver, &names, 1, 0, &index);
        assert!(open_index(&trust, &names, &forged, "abc").is_err());
        // Altered after sealing.
        let mut altered = sealed.clone();
        let at = altered.len() - 80;
        altered[at] ^= 1;
        assert!(open_index(&trust, &names, &altered, "abc").is_err());
        // A name that would leave the folder.
        let mut escaping = index.clone();
        escaping.files[0].name = "../../etc/x.mcap".into();
        let sealed = seal_index(&signer, &names, 2, 0, &escaping);
        assert!(open_index(&trust, &names, &sealed, "abc").is_err());
    }

    #[test]
    fn a_long_index_keeps_its_newest_files_within_its_bound() {
        let names = names();
        let secret = SecretKey::from_bytes([7; 32]);
        let signer = Signer::new("recorder", names.room().clone(), &secret, 1);
        let index = Index {
            nonce: "abc".into(),
            host: "treatment".into(),
            files: (0..MAX_LISTED)
                .map(|i| Listed {
                    name: format!("ward-20261224T{i:06}Z-000.mcap"),
                    bytes: 4_000_000_000,
                    sha256: Some("f".repeat(64)),
                    modified_ns: 1_800_000_000_000_000_000,
                })
                .collect(),
        };
        let sealed = seal_index(&signer, &names, 1, 0, &index);
        let body = messages::open(&sealed).unwrap().body;
        assert!(body.len() <= MAX_INDEX_BYTES, "{}", body.len());
        let kept: Index = serde_json::from_slice(body).unwrap();
        assert!(kept.files.len() > 100, "{}", kept.files.len());
        assert_eq!(kept.files[..], index.files[..kept.files.len()]);
    }

    #[test]
    fn names_are_the_recorders_own() {
        assert!(is_rooms_recording("ward-20261224T010000Z-003.mcap", "ward"));
        assert!(!is_rooms_recording("ward-x.mcap", "ward"));
        assert!(!is_rooms_recording(
            "ward-20261224T010000Z-003.recovered.mcap",
            "ward"
        ));
        assert!(!is_recording_name("a/b.mcap"));
        assert!(!is_recording_name(".x.mcap"));
        assert!(!is_recording_name("x*.mcap"));
        assert!(is_recording_name(
            "ward-20261224T010000Z-003.recovered.mcap"
        ));
    }
}
