//! The offline tools: each algorithm's method over files, outside the graph.

pub mod detect;
pub mod sensitivity;
pub mod solve;
pub mod watch;
