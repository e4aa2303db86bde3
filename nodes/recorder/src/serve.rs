//! The closed recordings for the other hosts (docs/recording.md, "From another host"): an
//! index sealed with the recorder's key around the asker's nonce, each file's SHA-256 in
//! it, and the files in chunks. A thread hashes each file once it is closed; another
//! answers, below the gating path's priority, so that reading the disk holds up neither
//! Zenoh's threads nor the writer.

use std::path::PathBuf;
use std::sync::mpsc::RecvTimeoutError;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use messages::{Names, Signer};
use nodekit::{NodeContext, Shutdown, realtime_ns};
use recording::remote::{self, Catalogue, Index, Listed};
use transport::{Queryable, Request};

/// Questions that may wait for the answering thread.
const WAITING: usize = 64;
/// How often the folder is looked at for newly closed files.
const LOOK_EVERY: Duration = Duration::from_secs(1);

/// The files the writer holds: the open one, and one being closed during a rotation.
pub type Busy = Arc<Mutex<Vec<PathBuf>>>;

pub struct Serving {
    _queryable: Queryable,
}

pub fn start(
    context: &NodeContext,
    dir: PathBuf,
    busy: Busy,
    shutdown: Shutdown,
) -> anyhow::Result<Serving> {
    let names = context.names.clone();
    let room = names.room().to_string();
    let (queryable, requests) = context.bus.serve_queue(&names.recordings_all(), WAITING)?;
    let listed: Arc<Mutex<Vec<Listed>>> = Arc::default();
    {
        let (dir, room, busy, listed) = (dir.clone(), room.clone(), busy.clone(), listed.clone());
        std::thread::Builder::new()
            .name("hash".into())
            .spawn(move || {
                let _ = nodekit::sched::this_thread(None);
                let mut catalogue = Catalogue::new(&dir, &room);
                let mut reported = String::new();
                while !shutdown.requested() {
                    let open = lock(&busy).clone();
                    // A quick look first (a file just closed is listed at once, still
                    // unhashed), then the hashing.
                    for hash in [false, true] {
                        match catalogue.list(&open, hash) {
                            Ok(files) => *lock(&listed) = files,
                            Err(e) if e.to_string() != reported => {
                                eprintln!("recorder: listing the closed recordings: {e}");
                                reported = e.to_string();
                            }
                            Err(_) => {}
                        }
                    }
                    std::thread::sleep(LOOK_EVERY);
                }
            })?;
    }
    let signer = context.bus.identity().signer.clone();
    let host = crate::node::hostname();
    std::thread::Builder::new()
        .name("serve".into())
        .spawn(move || {
            let _ = nodekit::sched::this_thread(None);
            let catalogue = Catalogue::new(&dir, &room);
            let mut seq = 0u64;
            let all = names.recordings_all();
            let prefix = all.trim_end_matches("**").to_owned();
            while !shutdown.requested() {
                let request = match requests.recv_timeout(Duration::from_millis(200)) {
                    Ok(request) => request,
                    Err(RecvTimeoutError::Timeout) => continue,
                    Err(RecvTimeoutError::Disconnected) => break,
                };
                let asked = request.key().strip_prefix(&prefix).unwrap_or("").to_owned();
                let answer = match asked.split('/').collect::<Vec<_>>()[..] {
                    ["index", nonce] => {
                        seq += 1;
                        index(signer.as_deref(), &names, seq, nonce, &host, &listed)
                    }
                    ["chunk", name, offset] => match offset.parse::<u64>() {
                        Ok(offset) => catalogue.chunk(name, offset, &lock(&busy)),
                        Err(_) => Err(format!("{offset:?} is not an offset")),
                    },
                    _ => Err(format!("{asked:?}: not a question the recorder answers")),
                };
                reply(request, answer);
            }
        })?;
    Ok(Serving {
        _queryable: queryable,
    })
}

fn index(
    signer: Option<&Signer>,
    names: &Names,
    seq: u64,
    nonce: &str,
    host: &str,
    listed: &Mutex<Vec<Listed>>,
) -> Result<Vec<u8>, String> {
    let signer = signer.ok_or("this recorder has no signing key: it lists nothing")?;
    if nonce.is_empty() || nonce.len() > 64 || !nonce.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err("a nonce is up to 64 hex digits".into());
    }
    let index = Index {
        nonce: nonce.to_owned(),
        host: host.to_owned(),
        files: lock(listed).clone(),
    };
    Ok(remote::seal_index(
        signer,
        names,
        seq,
        realtime_ns(),
        &index,
    ))
}

fn reply(request: Request, answer: Result<Vec<u8>, String>) {
    match answer {
        Ok(bytes) => request.answer(bytes),
        Err(why) => request.refuse(&why),
    }
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|e| e.into_inner())
}
