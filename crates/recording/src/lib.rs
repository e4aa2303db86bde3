//! eyegate's recordings (docs/design.md §8): the MCAP layout, the writer the recorder uses, a reader
//! that survives a killed recorder and reports damage by offset, `info` and `recover`.

pub mod frames;
pub mod image;
mod inspect;
pub mod layout;
mod read;
pub mod remote;
mod write;

pub use image::ImageCodec;
pub use inspect::{Info, RecoverError, Recovered, TopicInfo, info, recover};
pub use layout::{Deletion, FrameKind, FrameRecord, RecorderStats};
pub use read::{Ahead, ChannelInfo, Damage, Entries, Entry, OpenError, Recording};
pub use write::{Compressor, RecordingWriter, Session, SyncCost, WriteError, WriterOptions};
