//! The two transports of eyegate (DESIGN §2): frames over iceoryx2 shared memory on one host,
//! everything else as typed messages over Zenoh.

mod bus;
mod frames;

pub use bus::{
    AliveToken, Bus, BusConfig, BusError, Publisher, Queryable, Subscription, ZenohMode,
};
pub use frames::{
    Aoi, Frame, FrameError, FrameGeometry, FramePublisher, FrameSubscriber, FrameWait, IpcNode,
    open_ipc_node,
};
