//! Images as the offline tools and the control room handle them: 8-bit binary PGM files and
//! folders of them ([`pgm`]), and small pictures of a frame ([`downsample`], [`jpeg`]).
//! A leaf crate: the algorithm crates and the calibrator read images through it, with no
//! transport in their dependencies.

pub mod pgm;
mod small;

pub use pgm::{Gray, PgmError, expand, read_pgm, write_pgm};
pub use small::{JpegError, downsample, jpeg};
