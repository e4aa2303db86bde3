//! The camera node's loop and its sources, shared by its binaries: `camera` (the node) and
//! `fake-gv-camera` (the synthetic rig served as GigE Vision cameras, for tests and demos of
//! the aravis path without hardware).

pub mod aravis_backend;
pub mod node;
pub mod pacing;
pub mod sim;
