//! The gaze solver (docs/design.md §1, §4–§6): both cameras' features of a frame to the eye's pose,
//! the tumour's position and the uncertainty of both.

pub mod offline;
pub mod pairing;
pub mod pose;
pub mod refine;
pub mod sigma;
pub mod solve;
pub mod stereo;
