//! Offline watching: a folder of frames in, the watchdog's events out as JSON lines.

use std::io::Write;
use std::path::PathBuf;

use serde::Serialize;

use imaging::{PgmError, read_pgm};

use crate::{EyeWatch, Verdict};

#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    #[error(transparent)]
    Image(#[from] PgmError),
    #[error("{}: {got:?} pixels, but the sequence started with {expected:?}", path.display())]
    Size {
        path: PathBuf,
        got: (usize, usize),
        expected: (usize, usize),
    },
    #[error("writing the results")]
    Write(#[from] std::io::Error),
    #[error("writing the results")]
    Json(#[from] serde_json::Error),
}

#[derive(Serialize)]
struct Record<'a> {
    image: &'a str,
    /// Position in the sequence (the frame id for gaps).
    frame: u64,
    events: Vec<&'static str>,
    #[serde(flatten)]
    verdict: &'a Verdict,
}

/// Watches `images` in order as consecutive frames and writes a line per frame with an
/// event or a change of eye state (every frame with `all`).
pub fn run(
    watch: &mut EyeWatch,
    images: &[PathBuf],
    all: bool,
    out: &mut dyn Write,
) -> Result<usize, OfflineError> {
    let mut state = None;
    let mut lines = 0;
    for (n, path) in images.iter().enumerate() {
        let gray = read_pgm(path)?;
        if (gray.width, gray.height) != watch.size() {
            return Err(OfflineError::Size {
                path: path.clone(),
                got: (gray.width, gray.height),
                expected: watch.size(),
            });
        }
        let verdict = watch.step(n as u64, &gray.pixels);
        let changed = state != Some(verdict.eye_state);
        state = Some(verdict.eye_state);
        if all || changed || !verdict.flags.is_empty() {
            let name = path.display().to_string();
            let record = Record {
                image: &name,
                frame: n as u64,
                events: verdict.flags.names().collect(),
                verdict: &verdict,
            };
            serde_json::to_writer(&mut *out, &record)?;
            out.write_all(b"\n")?;
            lines += 1;
        }
    }
    out.flush()?;
    Ok(lines)
}
