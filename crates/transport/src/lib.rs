//! The two transports of eyegate (docs/design.md §2): frames over iceoryx2 shared memory on one host,
//! everything else as typed messages over Zenoh.

mod bus;
mod frames;
mod geometry;

pub use bus::{
    AliveToken, Bus, BusConfig, BusError, Credentials, Identity, OBSERVER_RECEIVE_BUFFER,
    Publisher, Queryable, RawPayload, Request, RouterPolicy, Subscription, TlsFiles, ZenohMode,
};
pub use frames::{
    ARCHIVE_BUFFER, Frame, FrameError, FramePublisher, FrameSubscriber, FrameWait, IpcNode,
    open_ipc_node,
};
pub use geometry::{Aoi, FrameGeometry};

/// Zenoh's own log lines on standard output (`RUST_LOG`, default warnings and errors): for
/// the router, whose links' failures are otherwise silent, and for any process started with
/// `RUST_LOG` set (see [`Bus::open`]).
pub fn zenoh_log() {
    zenoh::init_log_from_env_or("warn");
}
