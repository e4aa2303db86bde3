//! The watchdog's method (DESIGN §2, §6): a second pair of eyes on the same frames, by a
//! method different from the detector's, so a detector bug cannot also blind it. It never
//! reads the detector's output.
//!
//! [`eyewatch`]: per camera, a fixed eye crop halved in resolution; the upper lid margin
//! tracked on a vertical profile (its speed gives a blink's onset, the lid gap the aperture),
//! the eye's motion from normalised cross-correlation of the previous frame's eye patch
//! (coarse to fine, sub-cell peak) turned into an angular speed, and frame quality (focus,
//! exposure).

pub mod eyewatch;
pub mod offline;
