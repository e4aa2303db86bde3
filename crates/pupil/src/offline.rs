//! Offline detection: images in, one JSON line per image out, so results can be checked
//! outside the pipeline.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use imaging::{PgmError, read_pgm};

use messages::{Glint, Missing, MissingReason, Pupil, TorsionSample};

use crate::detect::{Detection, Detector, Mode};
use crate::image::Image;

#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    #[error(transparent)]
    Image(#[from] PgmError),
    #[error("{}: image too small to detect in", .0.display())]
    TooSmall(PathBuf),
    #[error("{}: no fully visible pupil to take the torsion reference from", .0.display())]
    NoReference(PathBuf),
    #[error("writing the results")]
    Write(#[from] std::io::Error),
    #[error("writing the results")]
    Json(#[from] serde_json::Error),
}

/// Takes the torsion reference from the image at `path`.
pub fn take_reference(
    detector: &mut Detector,
    path: &Path,
    offset: [f64; 2],
) -> Result<(), OfflineError> {
    let gray = read_pgm(path)?;
    let image = Image::new(&gray.pixels, gray.width, gray.height)
        .ok_or_else(|| OfflineError::TooSmall(path.to_owned()))?;
    detector.set_reference();
    detector.detect(&image, offset);
    if detector.has_reference() {
        Ok(())
    } else {
        Err(OfflineError::NoReference(path.to_owned()))
    }
}

/// One output line.
#[derive(Serialize)]
pub struct Record<'a> {
    pub image: &'a str,
    pub mode: Mode,
    pub processing_us: f64,
    pub pupil: &'a Missing<Pupil>,
    pub glints: &'a [Glint],
    pub glints_missing: Option<MissingReason>,
    pub torsion: &'a Missing<TorsionSample>,
}

/// Runs the detector over `images` in order (a sequence: tracking and the torsion
/// reference carry over), writing a JSON line per image to `out` and telling `progress`
/// (images done, images) after each.
pub fn run(
    detector: &mut Detector,
    images: &[PathBuf],
    offset: [f64; 2],
    out: &mut dyn Write,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(), OfflineError> {
    for (n, path) in images.iter().enumerate() {
        let gray = read_pgm(path)?;
        let image = Image::new(&gray.pixels, gray.width, gray.height)
            .ok_or_else(|| OfflineError::TooSmall(path.to_owned()))?;
        let started = std::time::Instant::now();
        let d: Detection = detector.detect(&image, offset);
        let processing_us = started.elapsed().as_secs_f64() * 1e6;
        let name = path.display().to_string();
        let record = Record {
            image: &name,
            mode: d.mode,
            processing_us: (processing_us * 10.0).round() / 10.0,
            pupil: &d.pupil,
            glints: &d.glints,
            glints_missing: d.glints_missing,
            torsion: &d.torsion,
        };
        serde_json::to_writer(&mut *out, &record)?;
        out.write_all(b"\n")?;
        progress(n + 1, images.len());
    }
    out.flush()?;
    Ok(())
}
