//! The arbiter's reference epoch as a node sees it: the newest epoch announced on
//! `reference` (signed by the arbiter alone; the bus refuses any other).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::NodeContext;

/// Keeps the newest announced epoch; dropping it unsubscribes.
pub struct ReferenceWatch {
    latest: Arc<AtomicU64>,
    _subscription: transport::Subscription,
}

impl ReferenceWatch {
    pub fn open(context: &NodeContext) -> Result<ReferenceWatch, transport::BusError> {
        let latest = Arc::new(AtomicU64::new(0));
        let store = latest.clone();
        let node = context.name.to_string();
        let subscription = context.bus.subscribe(
            &context.names.reference(),
            move |key, reference| match reference {
                Ok(r) => store.store(r.epoch, Ordering::Relaxed),
                Err(e) => eprintln!("{node}: refused a reference epoch on {key}: {e}"),
            },
        )?;
        Ok(ReferenceWatch {
            latest,
            _subscription: subscription,
        })
    }

    /// The newest announced epoch (0: none yet).
    pub fn epoch(&self) -> u64 {
        self.latest.load(Ordering::Relaxed)
    }
}
