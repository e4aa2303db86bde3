//! Camera frames in iceoryx2 shared memory: a [`FrameHeader`] user header in front of the pixels.
//!
//! Each camera has a publish-subscribe service for the frames and an event service whose
//! notification wakes the subscribers (a subscriber has no file descriptor to wait on). Both
//! sides open the services through [`open_services`], so their settings cannot drift apart.
//! The frame size is a service attribute and the header's type name carries its version, so
//! a peer with another size or layout fails to open instead of misreading.

use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::attribute::{
    AttributeKey, AttributeSpecifier, AttributeValue, AttributeVerifier,
};
use iceoryx2::service::builder::publish_subscribe::{
    self as publish_subscribe_builder, PublishSubscribeOpenError,
};
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe};

use messages::{CameraId, FRAME_HEADER_TYPE, FrameHeader, Names, PixelFormat};

use crate::geometry::FrameGeometry;

pub type IpcNode = Node<ipc::Service>;
type FrameService = publish_subscribe::PortFactory<ipc::Service, [u8], ShmHeader>;
type EventService = event_factory::PortFactory<ipc::Service>;

/// Subscribers per camera: detector, watchdog, recorder, player checks, tests.
const MAX_SUBSCRIBERS: usize = 6;
/// Frames a gating consumer may hold queued; it always takes the newest, so two is enough.
const SUBSCRIBER_BUFFER: usize = 2;
/// Frames an archiving consumer (the recorder) may hold queued: it takes every frame in
/// order and runs below the gating path, so it needs slack. 64 periods (286 ms at 224 fps,
/// 571 ms at 112): with 32 the recorder's frame threads on a loaded 2-core CI machine once
/// took a frame 302 ms after its capture at 112 fps, and 5 frames the detectors had used
/// were overwritten before it. Costs shared memory: about 6 x 66 frames per camera (520 MB
/// at 1280x1024), of which only the frames in use are ever written (BENCHMARKS.md).
pub const ARCHIVE_BUFFER: usize = 64;
const FRAME_READY: EventId = EventId::new(1);
const PUBLISHER_DEAD: EventId = EventId::new(2);

#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("iceoryx2 node {name:?}")]
    Node {
        name: String,
        #[source]
        source: Source,
    },
    #[error("frame service {service:?}")]
    Service {
        service: String,
        #[source]
        source: Source,
    },
    #[error(
        "frame service {service:?} exists with another frame size or header version than \
         {width_px}x{height_px} Mono8 / {header}: is a peer from another build or launch file \
         still running?"
    )]
    Incompatible {
        service: String,
        width_px: u32,
        height_px: u32,
        header: &'static str,
    },
    #[error("frame service {service:?}: {what}")]
    Port {
        service: String,
        what: &'static str,
        #[source]
        source: Source,
    },
    #[error(
        "{service:?}: sample of {got} bytes with header {width_px}x{height_px}/{stride} (camera {camera})"
    )]
    BadFrame {
        service: String,
        got: usize,
        width_px: u32,
        height_px: u32,
        stride: u32,
        camera: u8,
    },
}

/// What iceoryx2 (or the kernel) said.
pub type Source = Box<dyn std::error::Error + Send + Sync>;

/// Creates this process's iceoryx2 node. `prefix` isolates one launch's shared-memory files
/// (tests and the launcher use it to prove nothing is left behind).
pub fn open_ipc_node(name: &str, prefix: Option<&str>) -> Result<IpcNode, FrameError> {
    let node_error = |source: Source| FrameError::Node {
        name: name.to_owned(),
        source,
    };
    let mut config = iceoryx2::config::Config::default();
    if let Some(prefix) = prefix {
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| {
            node_error(format!("prefix {prefix:?} is not a file name: {e:?}").into())
        })?;
    }
    let node_name = NodeName::new(name).map_err(|e| node_error(Box::new(e)))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        // Our own signal handling decides when to stop; iceoryx2 must not swallow SIGTERM.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| node_error(Box::new(e)))
}

fn attribute_key() -> Result<AttributeKey, String> {
    AttributeKey::try_from("eyegate.frame").map_err(|e| format!("{e:?}"))
}

fn open_services(
    node: &IpcNode,
    names: &Names,
    camera: CameraId,
    geometry: FrameGeometry,
) -> Result<(FrameService, EventService, String), FrameError> {
    let service = names.frames_service(camera);
    let service_error = |source: Source| FrameError::Service {
        service: service.clone(),
        source,
    };
    // Frees the ports of peers that died without closing them, so a restarted camera can
    // take the single publisher slot again. It scans every node of the machine (milliseconds):
    // only here and when a peer is reported dead, never periodically in a frame loop.
    node.try_cleanup_dead_nodes();

    let name = ServiceName::new(&service).map_err(|e| service_error(Box::new(e)))?;
    let key = attribute_key().map_err(|e| service_error(e.into()))?;
    let value = AttributeValue::try_from(geometry.attribute().as_str())
        .map_err(|e| service_error(Box::new(e)))?;
    let verifier = AttributeVerifier::new()
        .require(&key, &value)
        .map_err(|e| service_error(Box::new(e)))?;
    let frames = match frame_service_builder(node, &name).open_with_attributes(&verifier) {
        Ok(frames) => frames,
        Err(PublishSubscribeOpenError::DoesNotExist) => {
            let specifier = AttributeSpecifier::new()
                .define(&key, &value)
                .map_err(|e| service_error(Box::new(e)))?;
            frame_service_builder(node, &name)
                .create_with_attributes(&specifier)
                // Another process may have created it in between: then open it as usual.
                .or_else(|_| frame_service_builder(node, &name).open_with_attributes(&verifier))
                .map_err(|e| map_open_error(&service, geometry, e))?
        }
        Err(e) => return Err(map_open_error(&service, geometry, e)),
    };

    let event_name = names.frames_event_service(camera);
    let event_service = ServiceName::new(&event_name).map_err(|e| service_error(Box::new(e)))?;
    let events = node
        .service_builder(&event_service)
        .event()
        .max_notifiers(2)
        .max_listeners(MAX_SUBSCRIBERS)
        .notifier_dead_event(PUBLISHER_DEAD)
        .open_or_create()
        .map_err(|e| FrameError::Service {
            service: event_name.clone(),
            source: Box::new(e),
        })?;
    Ok((frames, events, service))
}

/// The one definition of a frame service's settings, shared by every publisher and subscriber.
fn frame_service_builder(
    node: &IpcNode,
    name: &ServiceName,
) -> publish_subscribe_builder::Builder<[u8], ShmHeader, ipc::Service> {
    node.service_builder(name)
        .publish_subscribe::<[u8]>()
        .user_header::<ShmHeader>()
        .max_publishers(1)
        .max_subscribers(MAX_SUBSCRIBERS)
        .history_size(0)
        .subscriber_max_buffer_size(ARCHIVE_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
}

fn map_open_error(
    service: &str,
    geometry: FrameGeometry,
    error: PublishSubscribeOpenError,
) -> FrameError {
    match error {
        PublishSubscribeOpenError::IncompatibleAttributes
        | PublishSubscribeOpenError::IncompatibleTypes => FrameError::Incompatible {
            service: service.to_owned(),
            width_px: geometry.width_px,
            height_px: geometry.height_px,
            header: FRAME_HEADER_TYPE,
        },
        other => FrameError::Service {
            service: service.to_owned(),
            source: Box::new(other),
        },
    }
}

/// The frame header as iceoryx2 sees it: the same bytes, named [`FRAME_HEADER_TYPE`].
#[derive(Clone, Copy, Debug, Default)]
#[repr(transparent)]
struct ShmHeader(FrameHeader);

// SAFETY: `FrameHeader` is `#[repr(C)]` and holds only fixed-size integers (no pointers, no
// references; its layout is pinned by a test in `messages`), so it means the same in every
// process that maps it; `repr(transparent)` gives the wrapper the same layout.
unsafe impl ZeroCopySend for ShmHeader {
    unsafe fn type_name() -> &'static str {
        FRAME_HEADER_TYPE
    }
}

/// One camera's side of the channel.
pub struct FramePublisher {
    publisher: IoxPublisher<ipc::Service, [u8], ShmHeader>,
    notifier: Notifier<ipc::Service>,
    geometry: FrameGeometry,
    camera: CameraId,
    service: String,
    _frames: FrameService,
    _events: EventService,
}

impl FramePublisher {
    pub fn create(
        node: &IpcNode,
        names: &Names,
        camera: CameraId,
        geometry: FrameGeometry,
    ) -> Result<FramePublisher, FrameError> {
        let (frames, events, service) = open_services(node, names, camera, geometry)?;
        let port_error = |what: &'static str, source: Source| FrameError::Port {
            service: service.clone(),
            what,
            source,
        };
        let publisher = frames
            .publisher_builder()
            .initial_max_slice_len(geometry.frame_bytes())
            .max_loaned_samples(2)
            .create()
            .map_err(|e| port_error("publisher", Box::new(e)))?;
        let notifier = events
            .notifier_builder()
            .default_event_id(FRAME_READY)
            .create()
            .map_err(|e| port_error("notifier", Box::new(e)))?;
        Ok(FramePublisher {
            publisher,
            notifier,
            geometry,
            camera,
            service,
            _frames: frames,
            _events: events,
        })
    }

    pub fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    /// Subscribers connected to this camera's frames now.
    pub fn subscribers(&self) -> usize {
        self._frames.dynamic_config().number_of_subscribers()
    }

    /// Loans a frame in shared memory, lets `fill` write every pixel in place, stamps the
    /// header (sizes, format, camera and `published_ns` are set here) and wakes subscribers.
    pub fn publish(
        &self,
        mut header: FrameHeader,
        published_ns: impl FnOnce() -> i64,
        fill: impl FnOnce(&mut [u8]),
    ) -> Result<(), FrameError> {
        let len = self.geometry.frame_bytes();
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| FrameError::Port {
                service: self.service.clone(),
                what: "loan",
                source: Box::new(e),
            })?;
        let pixels: &mut [MaybeUninit<u8>] = sample.payload_mut();
        // SAFETY: the slice lies in a shared-memory segment that the kernel zero-filled when it
        // was mapped and that only ever holds bytes afterwards, so every byte is initialised;
        // `fill` overwrites all of them before the sample is sent.
        let pixels = unsafe { &mut *(pixels as *mut [MaybeUninit<u8>] as *mut [u8]) };
        fill(pixels);
        header.width_px = self.geometry.width_px;
        header.height_px = self.geometry.height_px;
        header.stride_bytes = self.geometry.width_px;
        header.pixel_format = PixelFormat::Mono8 as u32;
        header.camera = self.camera.index() as u8;
        header.published_ns = published_ns();
        *sample.user_header_mut() = ShmHeader(header);
        // SAFETY: see above; all bytes are initialised.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| FrameError::Port {
            service: self.service.clone(),
            what: "send",
            source: Box::new(e),
        })?;
        self.notifier.notify().map_err(|e| FrameError::Port {
            service: self.service.clone(),
            what: "notify",
            source: Box::new(e),
        })?;
        Ok(())
    }
}

/// A received frame; the pixels stay in shared memory until it is dropped.
pub struct Frame {
    sample: Sample<ipc::Service, [u8], ShmHeader>,
}

impl Frame {
    pub fn header(&self) -> &FrameHeader {
        &self.sample.user_header().0
    }

    pub fn pixels(&self) -> &[u8] {
        self.sample.payload()
    }
}

/// One consumer's side of a camera's channel.
pub struct FrameSubscriber {
    subscriber: IoxSubscriber<ipc::Service, [u8], ShmHeader>,
    listener: Listener<ipc::Service>,
    node: IpcNode,
    geometry: FrameGeometry,
    camera: CameraId,
    service: String,
    _frames: FrameService,
    _events: EventService,
}

/// What a wait produced.
pub enum FrameWait {
    /// The newest frame, and how many older queued frames were skipped to reach it.
    Frame { frame: Frame, skipped: u64 },
    /// The whole timeout passed without a frame.
    Timeout,
    /// A signal (e.g. SIGTERM) ended the wait early: the caller's loop checks for shutdown.
    Interrupted,
}

impl FrameSubscriber {
    /// Opens the channel; `node` is kept to clean up after dead publishers while waiting.
    pub fn open(
        node: IpcNode,
        names: &Names,
        camera: CameraId,
        geometry: FrameGeometry,
    ) -> Result<FrameSubscriber, FrameError> {
        Self::open_with_buffer(node, names, camera, geometry, SUBSCRIBER_BUFFER)
    }

    /// Like [`FrameSubscriber::open`] for a consumer that takes every frame in order
    /// ([`FrameSubscriber::wait_next`]) and may fall up to [`ARCHIVE_BUFFER`] frames behind.
    pub fn open_archiving(
        node: IpcNode,
        names: &Names,
        camera: CameraId,
        geometry: FrameGeometry,
    ) -> Result<FrameSubscriber, FrameError> {
        Self::open_with_buffer(node, names, camera, geometry, ARCHIVE_BUFFER)
    }

    fn open_with_buffer(
        node: IpcNode,
        names: &Names,
        camera: CameraId,
        geometry: FrameGeometry,
        buffer: usize,
    ) -> Result<FrameSubscriber, FrameError> {
        let (frames, events, service) = open_services(&node, names, camera, geometry)?;
        let port_error = |what: &'static str, source: Source| FrameError::Port {
            service: service.clone(),
            what,
            source,
        };
        let subscriber = frames
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| port_error("subscriber", Box::new(e)))?;
        let listener = events
            .listener_builder()
            .create()
            .map_err(|e| port_error("listener", Box::new(e)))?;
        Ok(FrameSubscriber {
            subscriber,
            listener,
            node,
            geometry,
            camera,
            service,
            _frames: frames,
            _events: events,
        })
    }

    /// Blocks until a frame arrives or `timeout` passes without one (woken by the publisher's
    /// event, never by polling) and returns the newest queued frame.
    pub fn wait_newest(&mut self, timeout: Duration) -> Result<FrameWait, FrameError> {
        // A wake-up without a new frame (the notification of a frame already taken, a dead
        // publisher) is not the end of the wait: a stall is silence for the whole timeout.
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(received) = self.take_newest()? {
                return Ok(received);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(FrameWait::Timeout);
            }
            if !self.await_event(left)? {
                return Ok(FrameWait::Interrupted);
            }
        }
    }

    /// Like [`FrameSubscriber::wait_newest`], but returns the oldest queued frame: every frame
    /// in order, as long as the consumer keeps within the buffer (`skipped` is then 0; frames
    /// lost to an overflow show as gaps in `frame_id`).
    pub fn wait_next(&mut self, timeout: Duration) -> Result<FrameWait, FrameError> {
        let deadline = Instant::now() + timeout;
        loop {
            let received = self.subscriber.receive().map_err(|e| FrameError::Port {
                service: self.service.clone(),
                what: "receive",
                source: Box::new(e),
            })?;
            if let Some(sample) = received {
                self.check(&sample)?;
                return Ok(FrameWait::Frame {
                    frame: Frame { sample },
                    skipped: 0,
                });
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(FrameWait::Timeout);
            }
            if !self.await_event(left)? {
                return Ok(FrameWait::Interrupted);
            }
        }
    }

    /// Sleeps until the publisher's event (or `left` passes) and consumes the events; false
    /// when a signal ended the wait.
    fn await_event(&mut self, left: Duration) -> Result<bool, FrameError> {
        if !self.poll_listener(left)? {
            return Ok(false);
        }
        let mut publisher_died = false;
        self.listener
            .try_wait(|activation| publisher_died |= activation.id == PUBLISHER_DEAD)
            .map_err(|e| FrameError::Port {
                service: self.service.clone(),
                what: "wait",
                source: Box::new(e),
            })?;
        if publisher_died {
            self.node.try_cleanup_dead_nodes();
        }
        Ok(true)
    }

    /// Waits until the listener has an event or `timeout` passes; false when a signal ended
    /// the wait. ppoll rather than the listener's own timed wait: that sets SO_RCVTIMEO, which
    /// the kernel counts in whole jiffies (an 8.9 ms wait returned after 13 to 16 ms here); a
    /// stall must be reported after two frame periods, not four.
    fn poll_listener(&self, timeout: Duration) -> Result<bool, FrameError> {
        // SAFETY: the descriptor stays open as long as the listener, which outlives this call.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let mut poll = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let timeout = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: libc::c_long::from(timeout.subsec_nanos()),
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        let ready = unsafe { libc::ppoll(&mut poll, 1, &timeout, std::ptr::null()) };
        if ready >= 0 {
            return Ok(true);
        }
        let error = std::io::Error::last_os_error();
        if error.kind() == std::io::ErrorKind::Interrupted {
            return Ok(false);
        }
        Err(FrameError::Port {
            service: self.service.clone(),
            what: "poll",
            source: Box::new(error),
        })
    }

    fn take_newest(&mut self) -> Result<Option<FrameWait>, FrameError> {
        let mut newest: Option<Sample<ipc::Service, [u8], ShmHeader>> = None;
        let mut skipped = 0u64;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    if newest.replace(sample).is_some() {
                        skipped += 1;
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    return Err(FrameError::Port {
                        service: self.service.clone(),
                        what: "receive",
                        source: Box::new(e),
                    });
                }
            }
        }
        let Some(sample) = newest else {
            return Ok(None);
        };
        self.check(&sample)?;
        Ok(Some(FrameWait::Frame {
            frame: Frame { sample },
            skipped,
        }))
    }

    fn check(&self, sample: &Sample<ipc::Service, [u8], ShmHeader>) -> Result<(), FrameError> {
        let header = &sample.user_header().0;
        let got = sample.payload().len();
        let consistent = header.width_px == self.geometry.width_px
            && header.height_px == self.geometry.height_px
            && header.stride_bytes >= header.width_px
            && header.payload_len() == got
            && header.camera() == Some(self.camera)
            && PixelFormat::from_raw(header.pixel_format).is_some();
        if consistent {
            Ok(())
        } else {
            Err(FrameError::BadFrame {
                service: self.service.clone(),
                got,
                width_px: header.width_px,
                height_px: header.height_px,
                stride: header.stride_bytes,
                camera: header.camera,
            })
        }
    }
}
