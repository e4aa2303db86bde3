//! What every eyegate node shares: one set of command-line arguments (room, Zenoh endpoints,
//! shared-memory prefix), the clock, the shutdown flag, and health reporting.

mod args;
mod clock;
mod command;
mod health;
mod inbox;
pub mod preview;
mod reference;
pub mod sched;
mod secret;
mod shutdown;
mod throttle;

pub use args::{NodeArgs, NodeContext, Seat};
pub use clock::{monotonic_ns, realtime_ns, thread_cpu_ns, utc_stamp};
pub use command::issue_command;
pub use health::{HEALTH_PERIOD, HealthReporter, LatencyWindow};
pub use inbox::{Inbox, InboxSender, Next};
pub use reference::ReferenceWatch;
pub use secret::read_private;
pub use shutdown::Shutdown;
pub use throttle::Throttle;
