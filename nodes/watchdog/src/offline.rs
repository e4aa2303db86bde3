//! Offline watching: a folder of frames in, the watchdog's events out as JSON lines.

use std::io::Write;
use std::path::PathBuf;

use serde::Serialize;

use nodekit::images::read_pgm;

use crate::eyewatch::{EyeWatch, Verdict};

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
) -> anyhow::Result<usize> {
    let mut state = None;
    let mut lines = 0;
    for (n, path) in images.iter().enumerate() {
        let (w, h, pixels) = read_pgm(path)?;
        if (w, h) != watch.size() {
            anyhow::bail!(
                "{}: {w}x{h}, but the sequence started with {}x{}",
                path.display(),
                watch.size().0,
                watch.size().1
            );
        }
        let verdict = watch.step(n as u64, &pixels);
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
