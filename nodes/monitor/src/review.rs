//! Review of a recording on the same page: one pass over the file with the player's reader
//! (`recording`) indexes every result by the time it was recorded and makes a preview of
//! each camera ten times a second of recorded time (crops put over the newest whole frame,
//! as the player rebuilds frames); the page then scrubs through it. A recording of the
//! recorder's host is first fetched over the bus into the folder (its SHA-256 checked
//! against the recorder's sealed index) and then reviewed as one of the folder's.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use serde_json::{Value, json};

use std::time::Duration;

use messages::{CameraId, Event, Features, FrameStamp, Gate, Gaze, Motion, Names, TopicKind};
use recording::layout::{self, Channels, FrameKind, FrameRecord};
use recording::remote::{self, Index};
use recording::{Entry, Recording};
use transport::Bus;

use crate::feed;

/// Recorded time between two previews of one camera.
const PREVIEW_EVERY_NS: i64 = 100_000_000;
/// The gaze samples before the moment that the page plots, thinned to one per 16 ms.
const PLOT_WINDOW_NS: i64 = 10_000_000_000;
const PLOT_EVERY_NS: i64 = 16_000_000;

pub struct Reviews {
    dir: PathBuf,
    state: Arc<Mutex<State>>,
    remote: Option<Remote>,
    /// The recorder's index as last asked.
    listed: Mutex<Option<Index>>,
}

/// The room's recorder, asked over the bus.
#[derive(Clone)]
pub struct Remote {
    pub bus: Bus,
    pub names: Names,
}

/// The recorder's index or a chunk: each answer within this.
const ANSWER: Duration = Duration::from_secs(3);

impl Remote {
    fn ask(&self, key: &str) -> Result<Vec<u8>, String> {
        self.bus.fetch(key, ANSWER).map_err(|e| e.to_string())
    }
}

enum State {
    Closed,
    Fetching {
        name: String,
        from: String,
        progress: f64,
    },
    Indexing {
        name: String,
        progress: f64,
    },
    Ready(Arc<Review>),
    Failed {
        name: String,
        error: String,
    },
}

/// One series of JSON texts in recorded-time order.
#[derive(Default)]
struct Series(Vec<(i64, String)>);

impl Series {
    fn push(&mut self, t: i64, value: Value) {
        self.0.push((t, value.to_string()));
    }

    /// The newest entry at or before `t`.
    fn at(&self, t: i64) -> Value {
        let i = self.0.partition_point(|(at, _)| *at <= t);
        i.checked_sub(1)
            .and_then(|i| serde_json::from_str(&self.0[i].1).ok())
            .unwrap_or(Value::Null)
    }

    fn window(&self, from: i64, to: i64, every: i64) -> Vec<Value> {
        let start = self.0.partition_point(|(at, _)| *at < from);
        let mut last: Option<i64> = None;
        let mut out = Vec::new();
        for (at, text) in self.0[start..].iter().take_while(|(at, _)| *at <= to) {
            if last.is_none_or(|last| at - last >= every)
                && let Ok(value) = serde_json::from_str(text)
            {
                out.push(value);
                last = Some(*at);
            }
        }
        out
    }
}

#[derive(Default)]
struct Review {
    name: String,
    start_ns: i64,
    end_ns: i64,
    /// [from_ns, to_ns, state, reasons] of each run of the same verdict.
    segments: Vec<Value>,
    gates: Series,
    gazes: Series,
    motions: [Series; 2],
    features: [Series; 2],
    images: [Series; 2],
    events: Series,
    damage: Vec<String>,
    closed_cleanly: bool,
}

impl Reviews {
    pub fn new(dir: PathBuf, remote: Option<Remote>) -> Reviews {
        Reviews {
            dir,
            state: Arc::new(Mutex::new(State::Closed)),
            remote,
            listed: Mutex::new(None),
        }
    }

    pub fn dir_text(&self) -> String {
        self.dir.display().to_string()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The recordings of the folder and the recorder's closed ones not fetched yet, newest
    /// name first; and what the recorder answered (blocks up to [`ANSWER`]).
    pub fn list(&self) -> anyhow::Result<Value> {
        let mut list: Vec<(String, u64, Value)> = match std::fs::read_dir(&self.dir) {
            Ok(entries) => entries
                .flatten()
                .filter_map(|e| {
                    let name = e.file_name().into_string().ok()?;
                    let meta = e.metadata().ok()?;
                    (name.ends_with(".mcap") && !name.starts_with('.') && meta.is_file())
                        .then_some((name, meta.len(), json!("here")))
                })
                .collect(),
            // The folder is made by the first fetch.
            Err(_) if self.remote.is_some() => Vec::new(),
            Err(e) => {
                return Err(e).with_context(|| format!("recordings folder {}", self.dir.display()));
            }
        };
        let remote = match &self.remote {
            None => Value::Null,
            Some(remote) => match self.ask_index(remote) {
                Ok(index) => {
                    for file in &index.files {
                        if !list.iter().any(|(name, _, _)| *name == file.name) {
                            list.push((file.name.clone(), file.bytes, json!(index.host)));
                        }
                    }
                    json!({"host": index.host, "files": index.files.len()})
                }
                Err(e) => json!({"error": format!("{e:#}")}),
            },
        };
        list.sort_by(|a, b| b.0.cmp(&a.0));
        let recordings: Vec<Value> = list
            .into_iter()
            .map(|(name, bytes, at)| json!({"name": name, "mb": bytes as f64 / 1e6, "at": at}))
            .collect();
        Ok(json!({"recordings": recordings, "remote": remote}))
    }

    fn ask_index(&self, remote: &Remote) -> anyhow::Result<Index> {
        let trust = remote
            .bus
            .trust()
            .context("no trust file: the recorder's index cannot be checked")?;
        let index = remote::ask_index(|key| remote.ask(key), trust, &remote.names)?;
        *self.listed.lock().unwrap_or_else(|e| e.into_inner()) = Some(index.clone());
        Ok(index)
    }

    /// Starts indexing `name` (a file of the folder) in the background.
    pub fn open(&self, name: &str) -> anyhow::Result<()> {
        anyhow::ensure!(
            name.ends_with(".mcap") && !name.contains('/') && !name.starts_with('.'),
            "{name:?}: not a recording of the folder"
        );
        let path = self.dir.join(name);
        // Not here: the recorder's, fetched first.
        let fetch = if path.is_file() {
            None
        } else {
            let listed = self
                .listed
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .clone();
            let (Some(remote), Some(index)) = (&self.remote, listed) else {
                anyhow::bail!("{}: no such recording", path.display());
            };
            let file = index
                .files
                .iter()
                .find(|f| f.name == name)
                .cloned()
                .with_context(|| format!("{name}: neither here nor the recorder's"))?;
            Some((remote.clone(), index.host, file))
        };
        if let State::Indexing { name: busy, .. } | State::Fetching { name: busy, .. } =
            &*self.lock()
        {
            anyhow::bail!("still opening {busy}");
        }
        *self.lock() = match &fetch {
            Some((_, from, _)) => State::Fetching {
                name: name.to_owned(),
                from: from.clone(),
                progress: 0.0,
            },
            None => State::Indexing {
                name: name.to_owned(),
                progress: 0.0,
            },
        };
        let state = self.state.clone();
        let name = name.to_owned();
        let dir = self.dir.clone();
        std::thread::Builder::new()
            .name("review".into())
            .spawn(move || {
                let _ = nodekit::sched::this_thread(None);
                let set = |new: State| *state.lock().unwrap_or_else(|e| e.into_inner()) = new;
                if let Some((remote, from, file)) = fetch {
                    let fetched = std::fs::create_dir_all(&dir)
                        .with_context(|| format!("recordings folder {}", dir.display()))
                        .and_then(|()| {
                            Ok(remote::download(
                                |key| remote.ask(key),
                                &remote.names,
                                &file,
                                &dir,
                                |done, total| {
                                    set(State::Fetching {
                                        name: name.clone(),
                                        from: from.clone(),
                                        progress: done as f64 / total.max(1) as f64,
                                    })
                                },
                            )?)
                        });
                    match fetched {
                        Ok(fetched) => eprintln!(
                            "monitor: fetched {} from {from}, SHA-256 {} as the recorder's \
                             ({} chunks asked again)",
                            fetched.path.display(),
                            file.sha256.as_deref().unwrap_or_default(),
                            fetched.retried
                        ),
                        Err(e) => {
                            eprintln!("monitor: fetching {name} from {from}: {e:#}");
                            set(State::Failed {
                                name,
                                error: format!("{e:#}"),
                            });
                            return;
                        }
                    }
                    set(State::Indexing {
                        name: name.clone(),
                        progress: 0.0,
                    });
                }
                let progress_state = state.clone();
                let progress_name = name.clone();
                let result = index(&path, &name, &move |progress| {
                    *progress_state.lock().unwrap_or_else(|e| e.into_inner()) = State::Indexing {
                        name: progress_name.clone(),
                        progress,
                    };
                });
                *state.lock().unwrap_or_else(|e| e.into_inner()) = match result {
                    Ok(review) => State::Ready(Arc::new(review)),
                    Err(e) => State::Failed {
                        name,
                        error: format!("{e:#}"),
                    },
                };
            })?;
        Ok(())
    }

    pub fn status(&self) -> Value {
        match &*self.lock() {
            State::Closed => json!({"state": "closed"}),
            State::Fetching {
                name,
                from,
                progress,
            } => json!({"state": "fetching", "name": name, "from": from, "progress": progress}),
            State::Indexing { name, progress } => {
                json!({"state": "indexing", "name": name, "progress": progress})
            }
            State::Failed { name, error } => {
                json!({"state": "failed", "name": name, "error": error})
            }
            State::Ready(review) => json!({
                "state": "ready",
                "name": review.name,
                "start_ns": review.start_ns,
                "end_ns": review.end_ns,
                "segments": review.segments,
                "events": review.events.window(i64::MIN, i64::MAX, 0),
                "damage": review.damage,
                "closed_cleanly": review.closed_cleanly,
            }),
        }
    }

    /// Everything at recorded time `t`: the verdict, the pose, each camera's motion,
    /// features and image, and the gaze of the seconds before for the plots.
    pub fn at(&self, t: i64) -> Option<Value> {
        let review = match &*self.lock() {
            State::Ready(review) => review.clone(),
            _ => return None,
        };
        let camera = |i: usize| {
            json!({
                "camera": CameraId::BOTH[i].as_str(),
                "motion": review.motions[i].at(t),
                "image": review.images[i].at(t),
                "features": review.features[i].at(t),
            })
        };
        let motion_window = [0, 1].map(|i| review.motions[i].window(t - PLOT_WINDOW_NS, t, 0));
        Some(json!({
            "t": t,
            "gate": review.gates.at(t),
            "gaze": review.gazes.at(t),
            "cameras": [camera(0), camera(1)],
            "gaze_window": review.gazes.window(t - PLOT_WINDOW_NS, t, PLOT_EVERY_NS),
            "motion_window": motion_window,
        }))
    }
}

/// A camera's frame rebuilt from the recorded images.
struct Canvas {
    pixels: Vec<u8>,
    width: usize,
    height: usize,
    next_preview_ns: i64,
}

fn index(path: &Path, name: &str, progress: &dyn Fn(f64)) -> anyhow::Result<Review> {
    let recording = Recording::open(path)?;
    let names = recording.names().clone();
    let channels = Channels::new(&names);
    let image_topics = CameraId::BOTH.map(|c| {
        (
            channels.frame_header(c),
            channels.frame_image(c, FrameKind::Crop),
            channels.frame_image(c, FrameKind::Full),
        )
    });
    let mut review = Review {
        name: name.to_owned(),
        start_ns: i64::MAX,
        end_ns: i64::MIN,
        ..Review::default()
    };
    let mut headers: [Option<FrameRecord>; 2] = [None, None];
    let mut canvases: [Option<Canvas>; 2] = [None, None];
    let mut entries = recording.entries();
    let total = recording.len().max(1) as f64;
    let mut shown = 0.0;
    let mut segment: Option<(i64, i64, String, Value)> = None;
    while let Some(entry) = entries.next() {
        let at = entries.offset() as f64 / total;
        if at - shown >= 0.01 {
            progress(at);
            shown = at;
        }
        let (channel, log_ns, data) = match entry {
            Ok(Entry::Message {
                channel,
                log_ns,
                data,
                ..
            }) => (channel, log_ns, data),
            Ok(_) => continue,
            Err(damage) => {
                review
                    .damage
                    .push(format!("offset {}: {}", damage.offset, damage.what));
                continue;
            }
        };
        review.start_ns = review.start_ns.min(log_ns);
        review.end_ns = review.end_ns.max(log_ns);
        if let Some(kind) = &channel.kind {
            bus_message(&mut review, &mut segment, kind, log_ns, &data);
            continue;
        }
        for (i, (header, crop, full)) in image_topics.iter().enumerate() {
            if channel.topic == *header {
                headers[i] = layout::json_to(&data).ok();
            } else if channel.topic == *crop || channel.topic == *full {
                let Some(record) = headers[i].take() else {
                    continue;
                };
                if let Some(image) = paste(&mut canvases[i], &record, &data, log_ns) {
                    review.images[i].push(log_ns, image);
                }
            }
        }
    }
    if let Some((from, to, state, reasons)) = segment {
        review.segments.push(json!([from, to, state, reasons]));
    }
    review.closed_cleanly = entries.finished();
    anyhow::ensure!(
        review.start_ns <= review.end_ns,
        "{}: no messages in the recording",
        path.display()
    );
    Ok(review)
}

fn bus_message(
    review: &mut Review,
    segment: &mut Option<(i64, i64, String, Value)>,
    kind: &TopicKind,
    t: i64,
    data: &[u8],
) {
    match kind {
        TopicKind::Gate => {
            let Ok(gate) = layout::json_to::<Gate>(data) else {
                return;
            };
            let value = feed::gate_json(&gate);
            let (state, reasons) = (value["state"].to_string(), value["reasons"].clone());
            match segment {
                Some((_, to, s, r)) if *s == state && *r == reasons => *to = t,
                _ => {
                    if let Some((from, to, s, r)) = segment.take() {
                        review
                            .segments
                            .push(json!([from, to, s.trim_matches('"'), r]));
                    }
                    *segment = Some((t, t, state, reasons));
                }
            }
            review.gates.push(t, value);
        }
        TopicKind::Gaze => {
            if let Ok(gaze) = layout::json_to::<Gaze>(data) {
                review.gazes.push(t, feed::gaze_json(&gaze));
            }
        }
        TopicKind::Motion => {
            if let Ok(motion) = layout::json_to::<Motion>(data) {
                review.motions[motion.camera.index()].push(t, feed::motion_json(&motion));
            }
        }
        TopicKind::Features(camera) => {
            if let Ok(features) = layout::json_to::<Features>(data) {
                review.features[camera.index()].push(t, feed::features_json(&features));
            }
        }
        TopicKind::Events => {
            if let Ok(event) = layout::json_to::<Event>(data) {
                let mut value = feed::event_json(&event);
                value["log_ns"] = json!(t);
                review.events.push(t, value);
            }
        }
        _ => {}
    }
}

/// Puts a recorded image into its camera's canvas; a preview of the canvas when one is due.
fn paste(canvas: &mut Option<Canvas>, record: &FrameRecord, data: &[u8], t: i64) -> Option<Value> {
    let image = recording::image::Pixels::decode(data).ok()?;
    let (width, height) = (
        record.frame_width_px as usize,
        record.frame_height_px as usize,
    );
    let canvas = canvas.get_or_insert_with(|| Canvas {
        pixels: vec![128; width * height],
        width,
        height,
        next_preview_ns: i64::MIN,
    });
    if canvas.width != width || canvas.height != height {
        *canvas = Canvas {
            pixels: vec![128; width * height],
            width,
            height,
            next_preview_ns: i64::MIN,
        };
    }
    let [x, y, w, h] = record.window_px.map(|v| v as usize);
    if x + w > width || y + h > height || image.width as usize != w {
        return None;
    }
    for row in 0..h {
        let src = image.data.get(row * image.step as usize..)?.get(..w)?;
        let start = (y + row) * width + x;
        canvas.pixels[start..start + w].copy_from_slice(src);
    }
    if t < canvas.next_preview_ns {
        return None;
    }
    canvas.next_preview_ns = t + PREVIEW_EVERY_NS;
    let stamp = FrameStamp {
        frame_id: record.frame_id,
        capture_ns: record.capture_ns,
        frame_published_ns: record.published_ns,
    };
    let preview = nodekit::preview::make(
        record.camera,
        stamp,
        [record.offset_x_px, record.offset_y_px],
        &canvas.pixels,
        (width, height, width),
        4,
    )
    .ok()?;
    Some(feed::preview_json(&preview))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_series_answers_the_newest_entry_at_or_before() {
        let mut series = Series::default();
        series.push(10, json!(1));
        series.push(20, json!(2));
        series.push(30, json!(3));
        assert_eq!(series.at(5), Value::Null);
        assert_eq!(series.at(10), json!(1));
        assert_eq!(series.at(29), json!(2));
        assert_eq!(series.at(100), json!(3));
        assert_eq!(series.window(10, 30, 15), vec![json!(1), json!(3)]);
    }
}
