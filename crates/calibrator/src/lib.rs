//! The calibration procedures behind `eyegate calibrate` (issue: cameras, LEDs, subject,
//! check). Each takes images or frames and returns numbers with their uncertainty; the
//! command-line front end lives in the launcher.

pub mod board;
pub mod cameras;
pub mod check;
pub mod geometry;
pub mod image;
pub mod leds;
mod noise;
pub mod subject;

/// What went wrong, in the words a physicist at the rig needs.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error(transparent)]
    Image(#[from] imaging::PgmError),
    #[error("{0}")]
    Input(String),
    #[error("degenerate poses: {0}")]
    Degenerate(String),
    #[error("{0}")]
    Failed(String),
}
