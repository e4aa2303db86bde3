//! Grey images of a calibration and their pairing into stereo views.

use std::path::{Path, PathBuf};

use crate::CalibrateError;

/// An 8-bit grey image.
#[derive(Clone, Debug)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

impl Gray {
    pub fn read(path: &Path) -> Result<Gray, CalibrateError> {
        let image = imaging::read_pgm(path)?;
        Ok(Gray {
            width: image.width,
            height: image.height,
            pixels: image.pixels,
        })
    }

    pub fn at(&self, x: f64, y: f64) -> Option<u8> {
        let (xi, yi) = (x.round(), y.round());
        if xi < 0.0 || yi < 0.0 || xi >= self.width as f64 || yi >= self.height as f64 {
            return None;
        }
        Some(self.pixels[yi as usize * self.width + xi as usize])
    }

    /// Mean over a (2r+1)² window, `None` if any of it is outside the image.
    pub fn mean(&self, x: f64, y: f64, r: i64) -> Option<f64> {
        let mut sum = 0.0;
        for dy in -r..=r {
            for dx in -r..=r {
                sum += f64::from(self.at(x + dx as f64, y + dy as f64)?);
            }
        }
        Some(sum / ((2 * r + 1) * (2 * r + 1)) as f64)
    }
}

/// One stereo view: the same name in the left and the right folder.
#[derive(Clone, Debug)]
pub struct PairPaths {
    pub name: String,
    pub left: PathBuf,
    pub right: PathBuf,
}

fn pgm_names(dir: &Path) -> Result<Vec<String>, CalibrateError> {
    let entries = std::fs::read_dir(dir).map_err(|e| {
        CalibrateError::Input(format!("{}: cannot list the folder: {e}", dir.display()))
    })?;
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "pgm"))
        .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    names.sort();
    Ok(names)
}

/// Pairs the `.pgm` images of two folders by file name; an image without its partner is an
/// error that names it (a stereo view needs both).
pub fn pair_folders(left: &Path, right: &Path) -> Result<Vec<PairPaths>, CalibrateError> {
    let (l, r) = (pgm_names(left)?, pgm_names(right)?);
    if l.is_empty() {
        return Err(CalibrateError::Input(format!(
            "{}: no .pgm images in the folder",
            left.display()
        )));
    }
    let unpaired: Vec<String> = l
        .iter()
        .filter(|n| !r.contains(n))
        .map(|n| left.join(n).display().to_string())
        .chain(
            r.iter()
                .filter(|n| !l.contains(n))
                .map(|n| right.join(n).display().to_string()),
        )
        .collect();
    if !unpaired.is_empty() {
        return Err(CalibrateError::Input(format!(
            "images without a partner of the same name in the other folder: {}",
            unpaired.join(", ")
        )));
    }
    Ok(l.into_iter()
        .map(|name| PairPaths {
            left: left.join(&name),
            right: right.join(&name),
            name,
        })
        .collect())
}
