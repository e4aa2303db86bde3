//! Calibration scenes (placeholder module; filled in below).
