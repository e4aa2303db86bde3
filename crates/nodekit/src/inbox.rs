//! A node's inputs as one typed stream: every subscription delivers into the same bounded
//! queue, a message that failed verification or decoding arrives as garbage naming its key,
//! and the loop sees a tick when nothing came and a stop when shutdown was requested.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::time::Duration;

use messages::{Accepted, Message, NodeName, Topic};
use transport::{Bus, BusError, Subscription};

use crate::Shutdown;

/// What a node's loop handles next.
#[derive(Debug)]
pub enum Next<T> {
    Input(T),
    /// Refused on arrival (forged, replayed, oversized, undecodable): what, and on which key.
    Garbage(String),
    /// Nothing arrived within the tick.
    Tick,
    Stop,
}

enum Item<T> {
    Input(T),
    Garbage(String),
}

/// The queue every input of a node goes through.
pub struct Inbox<T> {
    tx: SyncSender<Item<T>>,
    rx: Receiver<Item<T>>,
    tick: Duration,
    shutdown: Shutdown,
}

/// Puts inputs into an [`Inbox`] from another thread (a test, a callback).
pub struct InboxSender<T>(SyncSender<Item<T>>);

impl<T> Clone for InboxSender<T> {
    fn clone(&self) -> Self {
        InboxSender(self.0.clone())
    }
}

impl<T> InboxSender<T> {
    /// Never blocks: a full inbox means the node is far behind, and its consumers' deadlines
    /// say so.
    pub fn offer(&self, input: T) {
        let _ = self.0.try_send(Item::Input(input));
    }

    /// Blocks while the inbox is full: for rare inputs that must not be lost.
    pub fn send(&self, input: T) {
        let _ = self.0.send(Item::Input(input));
    }

    pub fn garbage(&self, what: String) {
        let _ = self.0.try_send(Item::Garbage(what));
    }
}

impl<T: Send + 'static> Inbox<T> {
    pub fn new(capacity: usize, tick: Duration, shutdown: Shutdown) -> Inbox<T> {
        let (tx, rx) = mpsc::sync_channel(capacity);
        Inbox {
            tx,
            rx,
            tick,
            shutdown,
        }
    }

    pub fn sender(&self) -> InboxSender<T> {
        InboxSender(self.tx.clone())
    }

    /// Every accepted message of `topic` as `wrap(message)`, everything refused as garbage.
    pub fn subscribe<M>(
        &self,
        bus: &Bus,
        topic: &Topic<M>,
        wrap: impl Fn(M) -> T + Send + Sync + 'static,
    ) -> Result<Subscription, BusError>
    where
        M: Message + Send + 'static,
    {
        let tx = self.sender();
        bus.subscribe(topic, move |key, message| match message {
            Ok(message) => tx.offer(wrap(message)),
            Err(error) => tx.garbage(format!("{key}: {error}")),
        })
    }

    /// [`Inbox::subscribe`] with the producer and its run id of each accepted message.
    pub fn subscribe_accepted<M>(
        &self,
        bus: &Bus,
        topic: &Topic<M>,
        wrap: impl Fn(Accepted<M>) -> T + Send + Sync + 'static,
    ) -> Result<Subscription, BusError>
    where
        M: Message + Send + 'static,
    {
        let tx = self.sender();
        bus.subscribe_accepted(topic, move |key, message| match message {
            Ok(message) => tx.offer(wrap(message)),
            Err(error) => tx.garbage(format!("{key}: {error}")),
        })
    }

    /// Liveliness changes of the room's nodes as `wrap(node, alive)`; never dropped.
    pub fn watch_alive(
        &self,
        bus: &Bus,
        wrap: impl Fn(NodeName, bool) -> T + Send + Sync + 'static,
    ) -> Result<Subscription, BusError> {
        let tx = self.sender();
        bus.watch_alive(move |node, alive| tx.send(wrap(node, alive)))
    }

    /// The next input, or a tick after the tick's time without one, or the stop.
    pub fn next(&self) -> Next<T> {
        self.next_within(self.tick)
    }

    /// [`Inbox::next`] with a tick of `timeout` this once (a deadline the loop knows).
    pub fn next_within(&self, timeout: Duration) -> Next<T> {
        if self.shutdown.requested() {
            return Next::Stop;
        }
        match self.rx.recv_timeout(timeout) {
            Ok(Item::Input(input)) => Next::Input(input),
            Ok(Item::Garbage(what)) => Next::Garbage(what),
            Err(RecvTimeoutError::Timeout) => Next::Tick,
            Err(RecvTimeoutError::Disconnected) => Next::Stop,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_garbage_ticks_and_the_stop_arrive_in_order() {
        let shutdown = Shutdown::manual();
        let inbox = Inbox::<u32>::new(4, Duration::from_millis(1), shutdown);
        let tx = inbox.sender();
        tx.offer(7);
        tx.garbage("features/left: bad signature".into());
        assert!(matches!(inbox.next(), Next::Input(7)));
        assert!(matches!(inbox.next(), Next::Garbage(ref w) if w.contains("signature")));
        assert!(matches!(inbox.next(), Next::Tick));
        shutdown.request();
        assert!(matches!(inbox.next(), Next::Stop));
    }

    #[test]
    fn a_full_inbox_drops_rather_than_blocks() {
        let inbox = Inbox::<u32>::new(1, Duration::from_millis(1), Shutdown::manual());
        let tx = inbox.sender();
        tx.offer(1);
        tx.offer(2);
        assert!(matches!(inbox.next(), Next::Input(1)));
        assert!(matches!(inbox.next(), Next::Tick));
    }
}
