//! The detector's method (docs/design.md §1–§4): per camera frame, the pupil ellipse with its sub-pixel
//! boundary, the glints by LED, and iris torsion against a reference; every missing value
//! with its reason.
//!
//! The pipeline: [`coarse`] finds dark pupil-like regions on 4x4 cells with a threshold
//! from the histogram, [`boundary`] locates the edge along rays to sub-pixel precision,
//! [`fit`] rejects lid and glint points and fits the ellipse, [`glints`] finds and locates
//! the corneal reflections, [`leds`] tells which LED made which, and [`torsion`] correlates
//! the unwrapped iris with the reference. [`Detector`] ties them together with tracking.

pub mod boundary;
pub mod coarse;
pub mod detect;
pub mod fit;
pub mod glints;
pub mod image;
pub mod leds;
pub mod offline;
pub mod torsion;

pub use detect::{Detection, Detector, Mode, Origin, Settings, features};
pub use image::Image;
