//! GenICam cameras through aravis (GigE Vision, USB3 Vision): the devices visible
//! ([`list`]), one camera opened and configured by standard feature names with what it
//! actually accepted read back ([`Session`]), its buffers streamed, its clock mapped to the
//! host's ([`ClockMap`]), and an in-process fake GigE Vision camera serving any pixels
//! ([`FakeCamera`]) for tests.
//!
//! aravis objects are not shared between threads: a [`Session`] lives on the thread that
//! opened it.

mod clock;
mod devices;
mod fake;
mod session;

pub use clock::ClockMap;
pub use devices::{DeviceInfo, find, list};
pub use fake::FakeCamera;
pub use session::{
    Configuration, Frame, FrameWait, Session, Setting, SettingOutcome, Strobe, Trigger,
};

#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error("no GenICam camera matches {wanted:?} (visible: {visible})")]
    NotFound { wanted: String, visible: String },
    /// aravis' (GLib's) error, or what went wrong, is the source.
    #[error("camera {device}: {what}")]
    Device {
        device: String,
        what: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}
