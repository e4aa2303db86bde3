//! The recorder's threads: the bus callback queues every message, a thread per camera copies
//! each frame's eye crop (and whole frames at `--full-hz`), the writer compresses and writes,
//! rotating files by size and time.

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;

use messages::{
    CameraId, Features, Gate, HealthState, Motion, MotionFlags, Names, TopicKind, Trust,
};
use nodekit::{HealthReporter, NodeContext, Shutdown, realtime_ns};
use recording::{
    Deletion, FrameKind, FrameRecord, RecorderStats, RecordingWriter, Session, WriterOptions,
};
use transport::{FrameGeometry, FrameSubscriber, FrameWait};

use crate::Cli;
use crate::crop::CropWindow;
use crate::retention::{self, Policy};

/// A frame's copy on its way to the disk.
struct FrameCopy {
    record: FrameRecord,
    pixels: Vec<u8>,
    received_ns: i64,
    /// Where the writer hands the buffer back once written (its camera thread's spares).
    back: mpsc::SyncSender<Vec<u8>>,
}

/// A camera thread's buffers, written and handed back by the writer: the thread neither
/// allocates nor frees while it streams. A fresh page is a page fault, which takes the
/// process's memory-map lock, and a lower-priority thread that holds it for writing (the
/// writer freeing a buffer, its compressors growing theirs) and is preempted would stall
/// the frame thread with it. With a new buffer per frame each thread faulted ~300 pages a
/// second at 112 fps; with these, a few in a whole run.
struct Spares {
    crops: (mpsc::SyncSender<Vec<u8>>, mpsc::Receiver<Vec<u8>>),
    full: (mpsc::SyncSender<Vec<u8>>, mpsc::Receiver<Vec<u8>>),
}

/// Buffers a camera thread starts with, each written once: more than the writer holds in
/// flight when it keeps up. Past them the thread allocates, and keeps what it allocated.
const SPARE_CROPS: usize = 32;
const SPARE_FULL: usize = 4;

impl Spares {
    /// Spares for crops of `crop_bytes` and whole frames of `full_bytes`; each queue holds
    /// as many as the frame queue can, so a buffer handed back is never freed.
    fn new(crop_bytes: usize, full_bytes: usize, queue_frames: usize, full: bool) -> Spares {
        let spares = Spares {
            crops: mpsc::sync_channel(queue_frames + SPARE_CROPS),
            full: mpsc::sync_channel(queue_frames + SPARE_FULL),
        };
        let touched = |bytes: usize| {
            // Written, not only reserved: its pages are faulted in here, before streaming.
            let mut buffer = vec![1u8; bytes];
            buffer.clear();
            buffer
        };
        for _ in 0..SPARE_CROPS {
            let _ = spares.crops.0.try_send(touched(crop_bytes));
        }
        for _ in 0..if full { SPARE_FULL } else { 0 } {
            let _ = spares.full.0.try_send(touched(full_bytes));
        }
        spares
    }

    fn crop(&self) -> Vec<u8> {
        self.crops.1.try_recv().unwrap_or_default()
    }

    fn full(&self) -> Vec<u8> {
        self.full.1.try_recv().unwrap_or_default()
    }
}

/// A pupil's centre (sensor pixels) and semi-major axis.
type PupilSeen = ([f64; 2], f64);

/// What the frame threads and the bus callback share with the writer.
struct Shared {
    /// The newest pupil of each camera, for the crop.
    pupils: [Mutex<Option<PupilSeen>>; 2],
    /// The window of each camera's frames the watchdog last said it read (frame pixels):
    /// kept in every crop, so that re-processing reads what the watchdog read.
    watched: [Mutex<Option<[u32; 4]>>; 2],
    /// Triggers of which the file holds no frame: gaps in the trigger counter (the camera's
    /// own skipped triggers, or frames overwritten in shared memory before their thread took
    /// them) and frames that found the writer's queue full, which `queue_full` counts apart.
    dropped: [AtomicU64; 2],
    queue_full: [AtomicU64; 2],
    /// Bus messages the full queue refused.
    bus_dropped: AtomicU64,
    stop: AtomicBool,
    /// The files the writer holds (the closed ones are served to other hosts).
    busy: crate::serve::Busy,
}

/// Bus messages queued for the writer at most: about ten seconds of the demo's ~1,500 a
/// second, tens of MB.
const BUS_QUEUE: usize = 16_384;

pub fn run(context: &NodeContext, cli: &Cli, shutdown: Shutdown) -> anyhow::Result<()> {
    std::fs::create_dir_all(&cli.dir)
        .with_context(|| format!("recorder: creating {}", cli.dir.display()))?;
    let session = session(context, cli);
    let shared = Arc::new(Shared {
        pupils: [Mutex::new(None), Mutex::new(None)],
        watched: [Mutex::new(None), Mutex::new(None)],
        dropped: [AtomicU64::new(0), AtomicU64::new(0)],
        queue_full: [AtomicU64::new(0), AtomicU64::new(0)],
        bus_dropped: AtomicU64::new(0),
        stop: AtomicBool::new(false),
        busy: Arc::default(),
    });
    let _serving = crate::serve::start(context, cli.dir.clone(), shared.busy.clone(), shutdown)
        .context("recorder: serving the closed recordings")?;

    let (bus_tx, bus_rx) = mpsc::sync_channel::<(String, Vec<u8>, i64)>(BUS_QUEUE);
    let names = context.names.clone();
    let pupils = shared.clone();
    let trust = context.bus.trust().cloned();
    let _subscription = context
        .bus
        .subscribe_raw(&names.everything(), move |key, bytes| {
            let received_ns = realtime_ns();
            // Only where to crop: signatures are checked by the writer, off this thread, and
            // here only where the crop could grow (rarely).
            let body = messages::open(bytes).map(|o| o.body).unwrap_or(bytes);
            match names.classify(key) {
                Some(TopicKind::Features(camera)) => {
                    if let Ok(features) = messages::decode::<Features>(body)
                        && let Some(pupil) = features.pupil.found()
                        && let Ok(mut slot) = pupils.pupils[camera.index()].lock()
                        && let Some(seen) = pupil_seen(
                            *slot,
                            (pupil.ellipse.centre_px, pupil.ellipse.semi_axes_px[0]),
                            key,
                            bytes,
                            trust.as_deref(),
                        )
                    {
                        *slot = Some(seen);
                    }
                }
                Some(TopicKind::Motion) => {
                    if let Ok(motion) = messages::decode::<Motion>(body)
                        && let Ok(mut slot) = pupils.watched[motion.camera.index()].lock()
                        && let Some(window) =
                            watched_window(*slot, &motion, key, bytes, trust.as_deref())
                    {
                        *slot = Some(window);
                    }
                }
                _ => {}
            }
            // Never blocks the bus's thread: a writer this far behind loses messages, counted.
            if let Err(TrySendError::Full(_)) =
                bus_tx.try_send((key.to_owned(), bytes.to_vec(), received_ns))
            {
                pupils.bus_dropped.fetch_add(1, Ordering::Relaxed);
            }
        })?;

    // The frames are taken (and the cameras, which wait for their subscribers, start) a
    // heartbeat period after the bus is heard: by the first frame the file holds a heartbeat
    // of every running node, as the arbiter had heard them, and re-processing knows who was
    // there (docs/recording.md).
    let frames_from = Instant::now() + nodekit::HEALTH_PERIOD + Duration::from_millis(200);
    let (frame_tx, frame_rx) = mpsc::sync_channel::<FrameCopy>(cli.queue_frames);
    // Under a real-time launch the node starts at the gating path's priority, which its
    // Zenoh threads (opened above) keep: they only queue each message, and a recorder slow to
    // read its socket would hold up the router that feeds the gate. Frames and the writer
    // run below.
    let realtime = current_policy_is_realtime();
    let geometry = cli.aoi.geometry();
    std::thread::scope(|scope| {
        let cameras = if cli.no_frames {
            Vec::new()
        } else {
            CameraId::BOTH.to_vec()
        };
        let workers: Vec<_> = cameras
            .into_iter()
            .map(|camera| {
                let frame_tx = frame_tx.clone();
                let shared = &shared;
                scope.spawn(move || {
                    if realtime {
                        lower_to(Some(cli.frames_priority));
                    }
                    while Instant::now() < frames_from && !shutdown.requested() {
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    let result =
                        take_frames(context, camera, geometry, cli, shared, &frame_tx, shutdown);
                    if result.is_err() {
                        shared.stop.store(true, Ordering::SeqCst);
                    }
                    result
                })
            })
            .collect();
        drop(frame_tx);
        // Compressing and writing runs below the frame threads (each must take its frame
        // within two frame periods), real-time only if the node is.
        lower_to(realtime.then_some(cli.writer_priority));
        let written = write(
            context, cli, &session, &shared, &bus_rx, &frame_rx, shutdown,
        );
        shared.stop.store(true, Ordering::SeqCst);
        for worker in workers {
            match worker.join() {
                Ok(result) => result?,
                Err(_) => anyhow::bail!("recorder: a camera thread panicked"),
            }
        }
        written
    })
}

fn current_policy_is_realtime() -> bool {
    nodekit::sched::policy_of_this_thread() != 0
}

fn lower_to(priority: Option<u8>) {
    if let Err(e) = nodekit::sched::this_thread(priority) {
        eprintln!("recorder: cannot set the thread's scheduling to {priority:?}: {e}");
    }
}

/// The files the graph runs with, from the launcher's queryables (none when run alone).
fn session(context: &NodeContext, cli: &Cli) -> Session {
    let fetch = |key: String, what: &str| match context.bus.fetch(&key, Duration::from_secs(2)) {
        Ok(bytes) => Some(bytes),
        Err(e) => {
            eprintln!("recorder: no {what} to attach ({e})");
            None
        }
    };
    let names = &context.names;
    Session {
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
        started_ns: realtime_ns(),
        calibration: fetch(names.calibration(), "calibration"),
        plan: fetch(names.plan(), "plan"),
        launch: fetch(names.launch_file(), "launch file"),
        extra: vec![
            ("crop_px".into(), cli.crop_px.to_string()),
            (
                "crop_holds_watchdog".into(),
                (!cli.crop_without_watchdog).to_string(),
            ),
            ("images".into(), format!("{:?}", cli.images).to_lowercase()),
            ("full_hz".into(), cli.full_hz.to_string()),
            ("compression".into(), format!("{:?}", cli.compression)),
            ("host".into(), hostname()),
        ],
    }
}

pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_default()
}

/// `room-YYYYMMDDTHHMMSSZ-NNN.mcap`, UTC.
fn file_name(names: &Names, started_ns: i64, index: u32) -> String {
    format!(
        "{}-{}-{index:03}.mcap",
        names.room(),
        nodekit::utc_stamp(started_ns)
    )
}

/// The pupil `seen` in a features message (sealed as `sealed` on `key`) for the crop: a
/// pupil that changes the size of a pupil-sized crop can grow it to the whole frame, so it
/// is taken only if its detector signed it (rarely checked: the size moves in 32 px steps);
/// one that only moves the crop is taken as it comes.
fn pupil_seen(
    current: Option<PupilSeen>,
    seen: PupilSeen,
    key: &str,
    sealed: &[u8],
    trust: Option<&Trust>,
) -> Option<PupilSeen> {
    let resizes =
        current.is_none_or(|(_, a)| crate::crop::pupil_side(a) != crate::crop::pupil_side(seen.1));
    (!resizes || trust.is_none_or(|t| t.verify(key, sealed).is_ok())).then_some(seen)
}

/// The watchdog's window in `motion` (sealed as `sealed` on `key`) for the crop, if it is
/// another than `current` and the watchdog's own: a window can grow the crop to the whole
/// frame, so a forged one is refused. It rarely changes, so the signature is rarely checked.
/// Stall reports name no window.
fn watched_window(
    current: Option<[u32; 4]>,
    motion: &Motion,
    key: &str,
    sealed: &[u8],
    trust: Option<&Trust>,
) -> Option<[u32; 4]> {
    let new =
        !motion.flags.contains(MotionFlags::CAMERA_STALLED) && current != Some(motion.watched_px);
    (new && trust.is_none_or(|t| t.verify(key, sealed).is_ok())).then_some(motion.watched_px)
}

fn take_frames(
    context: &NodeContext,
    camera: CameraId,
    geometry: FrameGeometry,
    cli: &Cli,
    shared: &Shared,
    out: &mpsc::SyncSender<FrameCopy>,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let mut frames =
        FrameSubscriber::open_archiving(context.ipc_node()?, &context.names, camera, geometry)
            .with_context(|| format!("recorder {camera}: frame channel"))?;
    let mut window = CropWindow::new(cli.crop_px, geometry.width_px, geometry.height_px);
    let [_, _, crop_w, crop_h] = window.window();
    let spares = Spares::new(
        crop_w as usize * crop_h as usize,
        geometry.width_px as usize * geometry.height_px as usize,
        cli.queue_frames,
        cli.full_hz > 0.0,
    );
    let full_period_ns = if cli.full_hz > 0.0 {
        (1e9 / cli.full_hz) as i64
    } else {
        i64::MAX
    };
    // Whole frames on a grid of the shared capture clock: both cameras keep the same frames
    // (the first of each period), so whole frames come in stereo pairs.
    let mut last_full_period: Option<i64> = None;
    let mut last_frame_id: Option<u64> = None;
    let dropped = &shared.dropped[camera.index()];
    let queue_full = &shared.queue_full[camera.index()];
    let send = |copy: FrameCopy| match out.try_send(copy) {
        Ok(()) => Ok(()),
        Err(TrySendError::Full(copy)) => {
            dropped.fetch_add(1, Ordering::Relaxed);
            queue_full.fetch_add(1, Ordering::Relaxed);
            // Kept for the next frame rather than freed here.
            let _ = copy.back.try_send(copy.pixels);
            Ok(())
        }
        Err(TrySendError::Disconnected(_)) => Err(()),
    };
    while !shutdown.requested() && !shared.stop.load(Ordering::SeqCst) {
        let FrameWait::Frame { frame, .. } = frames.wait_next(Duration::from_millis(100))? else {
            continue;
        };
        let received_ns = realtime_ns();
        let header = *frame.header();
        // A gap in the trigger counter: frames overwritten in shared memory before this
        // thread took them (it fell more than the buffer behind), or triggers the camera
        // skipped itself (its health counts those). Either way the file lacks them;
        // re-processing tells which the nodes saw (results without their frame).
        if let Some(last) = last_frame_id
            && header.frame_id > last + 1
        {
            dropped.fetch_add(header.frame_id - last - 1, Ordering::Relaxed);
        }
        last_frame_id = Some(header.frame_id);
        let pupil = shared.pupils[camera.index()]
            .lock()
            .ok()
            .and_then(|p| *p)
            .map(|(centre, semi_major)| {
                (
                    [
                        centre[0] - f64::from(header.offset_x_px),
                        centre[1] - f64::from(header.offset_y_px),
                    ],
                    semi_major,
                )
            });
        window.follow(pupil);
        if !cli.crop_without_watchdog {
            let watched = shared.watched[camera.index()].lock().ok().and_then(|w| *w);
            window.keep(watched);
        }
        let record = |kind: FrameKind, window_px: [u32; 4]| FrameRecord {
            camera,
            kind,
            frame_id: header.frame_id,
            capture_ns: header.capture_ns,
            published_ns: header.published_ns,
            calibration_id: header.calibration_id,
            exposure_us: header.exposure_us,
            gain_cdb: header.gain_cdb,
            flags: header.flags,
            frame_width_px: header.width_px,
            frame_height_px: header.height_px,
            offset_x_px: header.offset_x_px,
            offset_y_px: header.offset_y_px,
            window_px,
        };
        let mut pixels = spares.crop();
        window.copy(frame.pixels(), header.stride_bytes as usize, &mut pixels);
        let period = header.capture_ns.div_euclid(full_period_ns);
        let full = cli.full_hz > 0.0 && last_full_period != Some(period);
        let full_pixels = full.then(|| {
            let mut whole = spares.full();
            whole.clear();
            whole.extend_from_slice(frame.pixels());
            whole
        });
        drop(frame);
        // Copies only: the writer encodes them, behind the frame queue, whose slack takes up
        // the moments the gating path holds the CPUs (shared memory keeps
        // `transport::ARCHIVE_BUFFER` frames).
        let copy = |record: FrameRecord, pixels: Vec<u8>| FrameCopy {
            back: match record.kind {
                FrameKind::Crop => spares.crops.0.clone(),
                FrameKind::Full => spares.full.0.clone(),
            },
            record,
            pixels,
            received_ns,
        };
        // The whole frame first: the player lays each crop over the newest whole frame.
        if let Some(pixels) = full_pixels {
            last_full_period = Some(period);
            let whole = [0, 0, header.width_px, header.height_px];
            if send(copy(record(FrameKind::Full, whole), pixels)).is_err() {
                break;
            }
        }
        let crop = copy(record(FrameKind::Crop, window.window()), pixels);
        if send(crop).is_err() {
            break;
        }
    }
    Ok(())
}

/// The writer: every bus message first, then frames; rotates files; writes the counts and
/// closes the chunk every `--flush-ms`.
fn write(
    context: &NodeContext,
    cli: &Cli,
    session: &Session,
    shared: &Shared,
    bus: &mpsc::Receiver<(String, Vec<u8>, i64)>,
    frames: &mpsc::Receiver<FrameCopy>,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let names = &context.names;
    let trust = context.bus.trust().cloned();
    let options = WriterOptions {
        compression: cli.compression,
        sync: !cli.no_fsync,
        images: cli.images,
        ..WriterOptions::default()
    };
    let open = |index: u32| -> anyhow::Result<(RecordingWriter, Instant)> {
        let path = cli.dir.join(file_name(names, realtime_ns(), index));
        let writer = RecordingWriter::create(&path, names, &options, session)?;
        eprintln!("recorder: writing {}", path.display());
        Ok((writer, Instant::now()))
    };
    let mut stats = RecorderStats::default();
    let (mut writer, mut opened) = open(0)?;
    let hold = |paths: &[&Path]| {
        *shared.busy.lock().unwrap_or_else(|e| e.into_inner()) =
            paths.iter().map(|p| p.to_path_buf()).collect();
    };
    hold(&[writer.path()]);
    let policy = Policy {
        keep_bytes: cli.keep_gb.map(|gb| (gb * 1e9) as u64),
        keep_age: cli
            .keep_days
            .map(|days| Duration::from_secs_f64(days * 86_400.0)),
    };
    let room = names.room().to_string();
    let mut last_retention: Option<Instant> = None;
    let min_free = (cli.min_free_gb * 1e9) as u64;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let flush_every = Duration::from_millis(cli.flush_ms.max(10));
    let rotate_after = Duration::from_secs_f64(cli.rotate_min * 60.0);
    let mut last_flush = Instant::now();
    let mut bytes_before = 0u64;
    let mut frames_open = true;
    let mut last_gate_seq: Option<u64> = None;
    loop {
        while let Ok((key, sealed, received_ns)) = bus.try_recv() {
            stats.bus_messages += 1;
            // What its producer signed is recorded as that message; anything else as the
            // bytes that came (kept, counted as undecodable).
            let bytes = match trust.as_ref().map(|t| t.verify(&key, &sealed)) {
                Some(Ok(opened)) => opened.body.to_vec(),
                _ => sealed,
            };
            if !writer.write_bus(&key, &bytes, received_ns)? {
                stats.undecodable += 1;
            }
            // The gate numbers its messages: a gap is a result lost on the way here (Zenoh
            // drops under congestion), which the recorder itself never does.
            if names.classify(&key) == Some(TopicKind::Gate)
                && let Ok(gate) = messages::decode::<Gate>(&bytes)
            {
                if let Some(last) = last_gate_seq
                    && gate.seq > last + 1
                {
                    stats.results_dropped += gate.seq - last - 1;
                }
                last_gate_seq = Some(gate.seq);
            }
        }
        let stopping = shutdown.requested() || shared.stop.load(Ordering::SeqCst);
        let mut wrote_frame = false;
        if frames_open {
            let wait = if stopping {
                Duration::ZERO
            } else {
                Duration::from_millis(2)
            };
            match frames.recv_timeout(wait) {
                Ok(copy) => {
                    writer.write_frame(&copy.record, &copy.pixels, copy.received_ns)?;
                    health.handled(realtime_ns() - copy.record.published_ns);
                    // Back to its camera thread; a full queue (its thread gone) frees it here.
                    let _ = copy.back.try_send(copy.pixels);
                    match copy.record.kind {
                        FrameKind::Crop => stats.crops_written += 1,
                        FrameKind::Full => stats.full_frames_written += 1,
                    }
                    wrote_frame = true;
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => frames_open = false,
            }
        } else if !stopping {
            // The bus alone (--no-frames): its queue is looked at as often as with frames.
            std::thread::sleep(Duration::from_millis(2));
        }
        if stopping && !frames_open {
            // Both camera threads ended and their queue is empty; the bus queue was drained
            // just above.
            break;
        }
        if stopping && frames_open && !wrote_frame && shared.stop.load(Ordering::SeqCst) {
            // Wait for the camera threads to notice and drop their queue ends.
            std::thread::sleep(Duration::from_millis(1));
        }
        // Flushing, counts, health, retention and rotation on their clock, whether or not
        // frames are waiting: a writer behind still rotates and says so.
        if last_flush.elapsed() >= flush_every {
            last_flush = Instant::now();
            write_counts(&mut stats, shared, bytes_before, &mut writer)?;
            writer.flush()?;
            // Every 10 s (the open file grows) and after each rotation (below).
            if last_retention.is_none_or(|t| t.elapsed() >= RETENTION_EVERY) {
                last_retention = Some(Instant::now());
                apply_retention(&cli.dir, &room, &policy, &mut writer)?;
            }
            let free = retention::free_bytes(&cli.dir).ok();
            let low_disk = free.is_some_and(|f| f < min_free);
            let state = HealthState::degraded_if(
                low_disk || stats.frames_dropped.iter().any(|d| *d > 0) || stats.bus_dropped > 0,
            );
            let path = writer.path().to_owned();
            let synced = sync_text(writer.sync_cost())
                .map(|s| format!("; {s}"))
                .unwrap_or_default();
            health.skipped_frames = stats.frames_dropped.iter().sum();
            health.maybe_report(stats.produced_ns, state, || {
                let disk = match free {
                    Some(f) if f < min_free => format!(
                        "; DISK LOW: {:.1} GB free (below {:.1} GB)",
                        f as f64 / 1e9,
                        cli.min_free_gb
                    ),
                    Some(f) => format!("; {:.1} GB free", f as f64 / 1e9),
                    None => "; free space unknown".to_owned(),
                };
                format!(
                    "{}: {:.1} MB; frames dropped left {} right {}; bus messages dropped {}; \
                     results lost on the way {}{disk}{synced}",
                    file_label(&path),
                    stats.bytes_written as f64 / 1e6,
                    stats.frames_dropped[0],
                    stats.frames_dropped[1],
                    stats.bus_dropped,
                    stats.results_dropped
                )
            })?;
            if writer.payload_bytes() >= cli.rotate_mb << 20 || opened.elapsed() >= rotate_after {
                bytes_before += writer.payload_bytes();
                stats.file_index += 1;
                let (next, at) = open(stats.file_index)?;
                let done = std::mem::replace(&mut writer, next);
                hold(&[writer.path(), done.path()]);
                opened = at;
                let synced = sync_text(done.sync_cost())
                    .map(|s| format!(" ({s})"))
                    .unwrap_or_default();
                let path = done.finish(&stats)?;
                hold(&[writer.path()]);
                eprintln!("recorder: closed {}{synced}", path.display());
                last_retention = Some(Instant::now());
                apply_retention(&cli.dir, &room, &policy, &mut writer)?;
            }
        }
    }
    write_counts(&mut stats, shared, bytes_before, &mut writer)?;
    let synced = sync_text(writer.sync_cost())
        .map(|s| format!(", {s}"))
        .unwrap_or_default();
    let path = writer.finish(&stats)?;
    let queue_full = |c: usize| shared.queue_full[c].load(Ordering::Relaxed);
    eprintln!(
        "recorder: closed {} ({} bus messages, {} crops, {} full frames, frames dropped left {} \
         right {} (of which the writer's queue was full for left {} right {}; the rest are \
         gaps in the trigger counter: skipped by the camera or overwritten before taken), bus \
         messages dropped {}{synced})",
        path.display(),
        stats.bus_messages,
        stats.crops_written,
        stats.full_frames_written,
        stats.frames_dropped[0],
        stats.frames_dropped[1],
        queue_full(0),
        queue_full(1),
        stats.bus_dropped
    );
    Ok(())
}

/// How often the retention looks at the folder between rotations.
const RETENTION_EVERY: Duration = Duration::from_secs(10);

/// Deletes what the retention no longer keeps; each deletion logged and written into the
/// open file. A folder that cannot be read is reported, not fatal: recording goes on.
fn apply_retention(
    dir: &Path,
    room: &str,
    policy: &Policy,
    writer: &mut RecordingWriter,
) -> anyhow::Result<()> {
    let open = writer.path().to_owned();
    let deleted = match retention::enforce(dir, room, &open, policy, std::time::SystemTime::now()) {
        Ok(deleted) => deleted,
        Err(e) => {
            eprintln!("recorder: retention in {}: {e}", dir.display());
            return Ok(());
        }
    };
    for d in deleted {
        eprintln!(
            "recorder: retention deleted {} ({:.1} MB): {}",
            d.path.display(),
            d.bytes as f64 / 1e6,
            d.why
        );
        writer.write_deletion(&Deletion {
            produced_ns: realtime_ns(),
            file: file_label(&d.path),
            bytes: d.bytes,
            why: d.why,
        })?;
    }
    Ok(())
}

/// Brings the counts up to date (drops from the camera threads, bytes of every file so far)
/// and writes them into the file.
fn write_counts(
    stats: &mut RecorderStats,
    shared: &Shared,
    bytes_before: u64,
    writer: &mut RecordingWriter,
) -> anyhow::Result<()> {
    stats.produced_ns = realtime_ns();
    stats.frames_dropped = [
        shared.dropped[0].load(Ordering::Relaxed),
        shared.dropped[1].load(Ordering::Relaxed),
    ];
    stats.bytes_written = bytes_before + writer.payload_bytes();
    stats.bus_dropped = shared.bus_dropped.load(Ordering::Relaxed);
    writer.write_stats(stats)?;
    Ok(())
}

/// The cost of the open file's syncs so far, for the health and the log.
fn sync_text(cost: Option<recording::SyncCost>) -> Option<String> {
    cost.map(|c| {
        let failed = if c.failed > 0 {
            format!(", {} FAILED", c.failed)
        } else {
            String::new()
        };
        format!(
            "fsync {} times{failed}, mean {:.1} ms, max {:.1} ms",
            c.syncs, c.mean_ms, c.max_ms
        )
    })
}

fn file_label(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_names_carry_room_utc_time_and_index() {
        let names = Names::new(messages::Room::new("room1").unwrap());
        // 2026-12-14 02:04:02 UTC
        let ns = 1_797_213_842_i64 * 1_000_000_000;
        assert_eq!(file_name(&names, ns, 7), "room1-20261214T020402Z-007.mcap");
        assert_eq!(file_name(&names, 0, 0), "room1-19700101T000000Z-000.mcap");
    }

    /// A signer for `node` in room1 from `seed`, and a trust file that knows `node` by the
    /// key of seed 1, for `topic`.
    fn signed_as(node: &str, topic: &str) -> (impl Fn(u8) -> messages::Signer, Trust) {
        use messages::{Role, SecretKey, Signer};
        let room = messages::Room::new("room1").unwrap();
        let name = node.to_owned();
        let signer = {
            let room = room.clone();
            move |seed: u8| Signer::new(&name, room.clone(), &SecretKey::from_bytes([seed; 32]), 1)
        };
        let mut trust = Trust::new(room);
        trust.add(node, Role::Node, signer(1).public_key(), vec![topic.into()]);
        (signer, trust)
    }

    #[test]
    fn only_the_detectors_own_pupil_resizes_the_crop() {
        let names = Names::new(messages::Room::new("room1").unwrap());
        let key = names.features(CameraId::Left).key().to_owned();
        let (signer, trust) = signed_as("detector-left", "features/left");
        let genuine = signer(1).seal(&key, 1, 0, b"features");
        let forged = signer(2).seal(&key, 1, 0, b"features");
        let trust = Some(&trust);
        let pupil = ([600.0, 500.0], 58.0);
        assert_eq!(pupil_seen(None, pupil, &key, &genuine, trust), Some(pupil));
        assert_eq!(pupil_seen(None, pupil, &key, &forged, trust), None);
        // Moved, the same size: taken whoever sent it (it cannot grow the crop).
        let moved = ([640.0, 480.0], 57.0);
        assert_eq!(
            pupil_seen(Some(pupil), moved, &key, &forged, trust),
            Some(moved)
        );
        // A huge pupil: only the detector's own.
        let huge = ([640.0, 512.0], 900.0);
        assert_eq!(pupil_seen(Some(pupil), huge, &key, &forged, trust), None);
        assert_eq!(
            pupil_seen(Some(pupil), huge, &key, &genuine, trust),
            Some(huge)
        );
        // A room without a trust file (a bare test graph): taken as it comes.
        assert_eq!(
            pupil_seen(Some(pupil), huge, &key, &forged, None),
            Some(huge)
        );
    }

    #[test]
    fn only_the_watchdogs_own_new_window_grows_the_crop() {
        use messages::EyeState;
        let names = Names::new(messages::Room::new("room1").unwrap());
        let key = names.motion().key().to_owned();
        let (signer, trust) = signed_as("watchdog", "motion");
        let motion = Motion {
            camera: CameraId::Left,
            stamp: Default::default(),
            produced_ns: 0,
            calibration_id: messages::CalibrationId(7),
            eye_state: EyeState::Open,
            flags: MotionFlags::default(),
            angular_speed_deg_s: 0.0,
            lid_aperture: 1.0,
            frames_dropped: 0,
            confidence: 1.0,
            watched_px: [384, 288, 512, 448],
        };
        let sealed = |seed: u8, m: &Motion| signer(seed).seal(&key, 1, 0, &messages::encode(m));
        let genuine = sealed(1, &motion);
        let window = Some(motion.watched_px);
        assert_eq!(
            watched_window(None, &motion, &key, &genuine, Some(&trust)),
            window
        );
        // Forged: another key under the watchdog's name. The window it names is not taken.
        let whole = Motion {
            watched_px: [0, 0, 1280, 1024],
            ..motion.clone()
        };
        let forged = sealed(2, &whole);
        assert_eq!(
            watched_window(window, &whole, &key, &forged, Some(&trust)),
            None
        );
        // The same window again: nothing new. A stall report names none.
        assert_eq!(
            watched_window(window, &motion, &key, &genuine, Some(&trust)),
            None
        );
        let stalled = Motion {
            flags: MotionFlags(MotionFlags::CAMERA_STALLED),
            watched_px: [0; 4],
            ..motion.clone()
        };
        let stall = sealed(1, &stalled);
        assert_eq!(
            watched_window(window, &stalled, &key, &stall, Some(&trust)),
            None
        );
        // A room without a trust file (a bare test graph): taken as it comes.
        assert_eq!(
            watched_window(None, &whole, &key, &forged, None),
            Some(whole.watched_px)
        );
    }
}
