//! 8-bit binary PGM (P5) files, and folders of them.

use std::io::Write;
use std::path::{Path, PathBuf};

/// A grey image read from a file: tightly packed rows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

#[derive(Debug, thiserror::Error)]
pub enum PgmError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not an 8-bit binary PGM ({why})", path.display())]
    Format { path: PathBuf, why: String },
    #[error("{}: no .pgm images in the folder", .0.display())]
    EmptyFolder(PathBuf),
    #[error("no images given")]
    NoImages,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PgmError + '_ {
    move |source| PgmError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Writes a binary PGM (P5, 8-bit).
pub fn write_pgm(path: &Path, width: usize, height: usize, pixels: &[u8]) -> Result<(), PgmError> {
    let mut file = std::io::BufWriter::new(std::fs::File::create(path).map_err(io(path))?);
    write!(file, "P5\n{width} {height}\n255\n").map_err(io(path))?;
    file.write_all(pixels).map_err(io(path))?;
    file.flush().map_err(io(path))
}

/// A binary PGM (P5, 8-bit).
pub fn read_pgm(path: &Path) -> Result<Gray, PgmError> {
    let data = std::fs::read(path).map_err(io(path))?;
    parse(&data).map_err(|why| PgmError::Format {
        path: path.to_owned(),
        why,
    })
}

fn parse(data: &[u8]) -> Result<Gray, String> {
    let mut fields = Vec::with_capacity(4);
    let mut i = 0;
    while fields.len() < 4 {
        while i < data.len() && data[i].is_ascii_whitespace() {
            i += 1;
        }
        if i < data.len() && data[i] == b'#' {
            while i < data.len() && data[i] != b'\n' {
                i += 1;
            }
            continue;
        }
        let start = i;
        while i < data.len() && !data[i].is_ascii_whitespace() {
            i += 1;
        }
        if start == i {
            return Err("truncated header".into());
        }
        fields.push(std::str::from_utf8(&data[start..i]).map_err(|_| "header".to_owned())?);
    }
    if fields[0] != "P5" {
        return Err("magic is not P5".into());
    }
    let number = |s: &str| s.parse::<usize>().map_err(|_| "size".to_owned());
    let (width, height, max) = (number(fields[1])?, number(fields[2])?, number(fields[3])?);
    if max != 255 {
        return Err("maxval is not 255".into());
    }
    let pixels = data.get(i + 1..).ok_or("no pixels")?;
    if pixels.len() != width * height {
        return Err(format!("{} pixel bytes for {width}x{height}", pixels.len()));
    }
    Ok(Gray {
        width,
        height,
        pixels: pixels.to_vec(),
    })
}

/// The images named, with folders expanded to their `.pgm` files in name order.
pub fn expand(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, PgmError> {
    let mut out = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(input)
                .map_err(io(input))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "pgm"))
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(PgmError::EmptyFolder(input.clone()));
            }
            out.extend(files);
        } else {
            out.push(input.clone());
        }
    }
    if out.is_empty() {
        return Err(PgmError::NoImages);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_image_reads_back() -> Result<(), PgmError> {
        let dir = std::env::temp_dir().join(format!("imaging-pgm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        let path = dir.join("a.pgm");
        let pixels: Vec<u8> = (0..12).collect();
        write_pgm(&path, 4, 3, &pixels)?;
        let image = read_pgm(&path)?;
        assert_eq!((image.width, image.height, image.pixels), (4, 3, pixels));
        assert_eq!(expand(std::slice::from_ref(&dir))?, vec![path]);
        let _ = std::fs::remove_dir_all(&dir);
        Ok(())
    }

    #[test]
    fn comments_are_skipped_and_bad_files_are_named() {
        let image = parse(b"P5\n# made by hand\n2 1\n255\n\x01\x02");
        assert_eq!(image.map(|g| g.pixels), Ok(vec![1, 2]));
        assert_eq!(
            parse(b"P2\n2 1\n255\n12").err().as_deref(),
            Some("magic is not P5")
        );
        assert_eq!(
            parse(b"P5\n2 2\n255\n\x01").err().as_deref(),
            Some("1 pixel bytes for 2x2")
        );
        assert_eq!(
            parse(b"P5\n2 2\n65535\n").err().as_deref(),
            Some("maxval is not 255")
        );
    }
}
