//! `eyegate session`: a treatment fraction as the therapist runs it, against the room's running
//! graph: pre-treatment QA, the subject calibration on fixation targets, the reference at the
//! planned gaze, treatment (armed and gated) and close. Each step and its result is an event
//! signed with the operator's key, so the recording holds the session and `eyegate report`
//! shows it. A failed step stops the session with what failed and what to do.

mod qa;
mod watch;

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;

use calibration::Calibration;
use calibration::subject::Targets;
use messages::{Command, Event, EventKind};
use transport::Publisher;

use super::command::Console;
use crate::launchfile::{self, Checked};

#[derive(Args, Debug)]
pub struct SessionArgs {
    /// The room's launch file; its graph runs (`eyegate launch FILE`, or `cargo xtask demo`
    /// for launch/sim.toml).
    pub launch: PathBuf,
    /// Who runs the session: an operator of the room's trust file, whose key signs its
    /// commands and steps.
    #[arg(long, default_value = crate::keys::DEFAULT_OPERATOR)]
    pub operator: String,
    /// Answer yes to every question (a scripted session).
    #[arg(long)]
    pub yes: bool,
    /// The subject's fixation images (left/, right/ and targets.toml, as `calibrate subject
    /// --images`). On the synthetic rig the session renders the rig's nine targets itself.
    #[arg(long, value_name = "DIR")]
    pub subject: Option<PathBuf>,
    /// Stereo images per target when the session renders the rig's fixations.
    #[arg(long, default_value_t = 40)]
    pub subject_frames: usize,
    /// Leave out the subject calibration (gating never needs it).
    #[arg(long, conflicts_with = "subject")]
    pub no_subject: bool,
    /// Stereo pairs of the detectors' live features for the calibration check (one frame in
    /// ten).
    #[arg(long, default_value_t = 20)]
    pub check_frames: usize,
    /// Treatment time, seconds: armed and gated, then the session closes.
    #[arg(long, default_value_t = 60.0)]
    pub treatment_s: f64,
    /// A folder for what the session makes (the rendered fixations), default a new one in
    /// the system's temporary folder.
    #[arg(long, value_name = "DIR")]
    pub work: Option<PathBuf>,
    /// Driven by a program (the monitor's page): the operator's key is the first line of
    /// stdin (hex, as in keys/operators/<name>.key); each question is a line `ask: ...` on
    /// stdout, answered by the next line of stdin.
    #[arg(long, conflicts_with = "yes")]
    pub driven: bool,
}

/// How a step ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    Passed,
    Failed,
    Done,
    Skipped,
}

impl Outcome {
    fn word(self) -> &'static str {
        match self {
            Outcome::Passed => "PASSED",
            Outcome::Failed => "FAILED",
            Outcome::Done => "DONE",
            Outcome::Skipped => "SKIPPED",
        }
    }
}

/// A step that failed: what, and what to do about it.
#[derive(Debug)]
pub struct Failure {
    pub detail: String,
    pub remedy: String,
}

impl Failure {
    pub fn new(detail: impl Into<String>, remedy: impl Into<String>) -> Failure {
        Failure {
            detail: detail.into(),
            remedy: remedy.into(),
        }
    }
}

/// A step's result: its detail line(s) when it passed.
pub type StepResult = Result<Vec<String>, Failure>;

/// A QA step: its name and its check.
type Check = (&'static str, fn(&Session) -> StepResult);

/// The session's record: every step printed and published as a signed event.
pub struct Record {
    id: String,
    operator: String,
    events: Publisher<Event>,
}

impl Record {
    /// `session ID: STEP: OUTCOME: DETAIL`, on the terminal and as the operator's event.
    pub fn step(&self, step: &str, outcome: Outcome, detail: &str) -> anyhow::Result<()> {
        let text = format!("session {}: {step}: {}: {detail}", self.id, outcome.word());
        println!("{step:<22} {:<7} {detail}", outcome.word());
        let mut action = text.clone();
        // The event's own bound (messages::MAX_TEXT_BYTES), cut on a character.
        while action.len() > messages::MAX_TEXT_BYTES {
            action.pop();
        }
        self.events
            .put(&Event::new(
                &self.operator,
                nodekit::realtime_ns(),
                EventKind::OperatorAction {
                    operator: self.operator.clone(),
                    action: action.clone(),
                },
                action,
            ))
            .context("publishing the session's step")?;
        Ok(())
    }
}

/// What the steps share: the room, its launch file and calibration, the operator's console.
pub struct Session<'a> {
    pub args: &'a SessionArgs,
    pub launch: Checked,
    pub calibration: Calibration,
    pub calibration_path: PathBuf,
    pub console: Console,
    pub record: Record,
    /// Every event of the room from the session's start (the arbiter's answers).
    pub room_events: mpsc::Receiver<Event>,
    _room_events: transport::Subscription,
}

impl Session<'_> {
    /// Asks `question`; yes with `--yes`. A no stops the session there.
    fn confirm(&self, question: &str) -> anyhow::Result<bool> {
        if self.args.yes {
            println!("{question} [y/N] yes (--yes)");
            return Ok(true);
        }
        if self.args.driven {
            println!("ask: {question}");
        } else {
            print!("{question} [y/N] ");
        }
        std::io::stdout().flush()?;
        let mut line = String::new();
        std::io::stdin().lock().read_line(&mut line)?;
        let yes = matches!(line.trim(), "y" | "Y" | "yes" | "Yes");
        if self.args.driven {
            println!("answered: {}", if yes { "yes" } else { "no" });
        }
        Ok(yes)
    }

    /// Sends `command` and waits for the arbiter's acceptance.
    fn command(&self, command: Command) -> Result<String, Failure> {
        let what = format!("{command:?}");
        match self.console.command(command, Duration::from_secs(5)) {
            Ok(Some(event)) => match event.kind {
                EventKind::CommandAccepted { .. } => Ok(event.text),
                _ => Err(Failure::new(
                    format!("the arbiter refused {what}: {}", event.text),
                    "read the arbiter's reason on the monitor's page or in its log",
                )),
            },
            Ok(None) => Err(Failure::new(
                format!("no answer from the arbiter to {what} within 5 s"),
                "is the arbiter running? (`eyegate launch` prints its state)",
            )),
            Err(e) => Err(Failure::new(
                format!("{what} could not be sent: {e:#}"),
                "check the room's router and the operator's key",
            )),
        }
    }

    /// Every message of `topic` from now on, on a channel, while the subscription is held.
    fn listen<M: messages::Message + Send + 'static>(
        &self,
        topic: &messages::Topic<M>,
    ) -> Result<(transport::Subscription, mpsc::Receiver<M>), Failure> {
        let (tx, rx) = mpsc::channel();
        let subscription = self
            .console
            .bus
            .subscribe(topic, move |_, message| {
                if let Ok(message) = message {
                    let _ = tx.send(message);
                }
            })
            .map_err(|e| Failure::new(format!("{e}"), "check the room's router"))?;
        Ok((subscription, rx))
    }

    /// The next room event that `wanted` picks, within `wait`.
    fn next_event(&self, wait: Duration, wanted: impl Fn(&Event) -> bool) -> Option<Event> {
        let deadline = Instant::now() + wait;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.room_events.recv_timeout(left) {
                Ok(event) if wanted(&event) => return Some(event),
                Ok(_) => {}
                Err(_) => return None,
            }
        }
        None
    }
}

pub fn run(args: &SessionArgs) -> anyhow::Result<ExitCode> {
    let launch = launchfile::load(&args.launch).map_err(|e| anyhow::anyhow!("{e}"))?;
    let calibration_path = launch
        .file
        .calibration
        .as_ref()
        .map(|c| launch.relative(c.get_ref()))
        .with_context(|| format!("{}: no `calibration`", args.launch.display()))?;
    let calibration = Calibration::load(&calibration_path)?;
    anyhow::ensure!(
        args.treatment_s > 0.0 && args.check_frames > 0 && args.subject_frames > 0,
        "--treatment-s, --check-frames and --subject-frames must be above 0"
    );
    let secret = if args.driven {
        let mut line = String::new();
        std::io::stdin()
            .lock()
            .read_line(&mut line)
            .context("--driven: reading the operator's key from stdin")?;
        Some(
            messages::SecretKey::from_hex(line.trim())
                .context("--driven: the first line of stdin is not a key (64 hex digits)")?,
        )
    } else {
        None
    };
    let console = Console::open_as(Some(&args.launch), None, &[], None, &args.operator, secret)
        .with_context(|| {
            format!(
                "joining room {}: is its graph running? (`eyegate launch {}`)",
                launch.room,
                args.launch.display()
            )
        })?;
    let events = console
        .bus
        .publisher(&console.bus.names().events())
        .context("the events publisher")?;
    let (tx, room_events) = mpsc::channel();
    let subscription = console
        .bus
        .subscribe(&console.bus.names().events(), move |_, event| {
            if let Ok(event) = event {
                let _ = tx.send(event);
            }
        })?;
    // Zenoh declares a new session's routes asynchronously: the first step's event must not
    // be put before the recorder's subscription reaches this session.
    std::thread::sleep(Duration::from_millis(500));
    let id = format!("{:08x}", (nodekit::realtime_ns() as u64 >> 20) as u32);
    let session = Session {
        args,
        calibration_path,
        calibration,
        record: Record {
            id: id.clone(),
            operator: args.operator.clone(),
            events,
        },
        console,
        room_events,
        _room_events: subscription,
        launch,
    };
    println!(
        "session {id} in room {} by {} (calibration {}, id {})",
        session.console.room,
        args.operator,
        session.calibration_path.display(),
        session.calibration.id()
    );
    session.record.step(
        "open",
        Outcome::Done,
        &format!("operator {}", args.operator),
    )?;
    let outcome = steps(&session)?;
    match outcome {
        Ok(()) => Ok(ExitCode::SUCCESS),
        Err((step, failure)) => {
            session
                .record
                .step(step, Outcome::Failed, &failure.detail)?;
            eprintln!(
                "eyegate: the session stopped at {step}: {}\nwhat to do: {}",
                failure.detail, failure.remedy
            );
            // Never leave a room armed by a session that stopped.
            let _ = session.command(Command::Disarm);
            session
                .record
                .step("close", Outcome::Done, &format!("stopped at {step}"))?;
            Ok(ExitCode::FAILURE)
        }
    }
}

/// Every step in order; the first failure with its step's name.
fn steps(s: &Session) -> anyhow::Result<Result<(), (&'static str, Failure)>> {
    let qa: [Check; 6] = [
        ("QA keys", qa::keys),
        ("QA cameras", qa::cameras),
        // The LEDs shine on the patient's eye from the start: their safety first.
        ("QA eye safety", qa::eye_safety),
        ("QA arbiter", qa::arbiter),
        ("QA calibration check", qa::calibration_check),
        ("QA beam interface", qa::beam_interface),
    ];
    for (step, check) in qa {
        match check(s) {
            Ok(lines) => {
                for line in &lines {
                    s.record.step(step, Outcome::Passed, line)?;
                }
            }
            Err(failure) => return Ok(Err((step, failure))),
        }
    }
    if let Err(failure) = subject(s)? {
        return Ok(Err(("subject calibration", failure)));
    }
    if let Err(failure) = reference(s)? {
        return Ok(Err(("reference", failure)));
    }
    if let Err(failure) = treatment(s)? {
        return Ok(Err(("treatment", failure)));
    }
    let disarmed = match s.command(Command::Disarm) {
        Ok(_) => "disarmed",
        Err(failure) => return Ok(Err(("close", failure))),
    };
    s.record.step(
        "close",
        Outcome::Done,
        &format!(
            "{disarmed}; the fraction's report: eyegate report <the room's recordings> -o report.html"
        ),
    )?;
    Ok(Ok(()))
}

/// The subject calibration: the visual axis from fixations on the nine targets, with the
/// accuracy per target (the thesis's Table 5-2). Never required for gating.
fn subject(s: &Session) -> anyhow::Result<Result<(), Failure>> {
    const STEP: &str = "subject calibration";
    if s.args.no_subject {
        s.record.step(
            STEP,
            Outcome::Skipped,
            "--no-subject (gating never needs it)",
        )?;
        return Ok(Ok(()));
    }
    let images = match &s.args.subject {
        Some(dir) => dir.clone(),
        None => match render_fixations(s) {
            Ok(dir) => dir,
            Err(failure) => return Ok(Err(failure)),
        },
    };
    if !s.confirm("The patient fixates each target in turn: measure the visual axis?")? {
        return Ok(Err(Failure::new(
            "the operator declined the subject calibration",
            "run the session again, or with --no-subject",
        )));
    }
    let targets = match Targets::load(&images.join("targets.toml")) {
        Ok(t) => t,
        Err(e) => {
            return Ok(Err(Failure::new(
                format!("{}: {e}", images.display()),
                "give --subject a folder as `calibrate subject --images` takes",
            )));
        }
    };
    let measured = match super::calibrate::subject::measure(&s.calibration, &images, &targets) {
        Ok(m) => m,
        Err(e) => {
            return Ok(Err(Failure::new(
                format!("{e:#}"),
                "check that the eye is in view of both cameras on every target",
            )));
        }
    };
    let result = &measured.result;
    print!(
        "{}",
        super::calibrate::subject::accuracy_table(&result.targets)
    );
    use super::calibrate::subject::{THESIS_MEAN, THESIS_TABLE_5_2, mean_std_planes};
    for (i, t) in result.targets.iter().enumerate() {
        // The thesis's Table 5-2 for the same target number (nine directions).
        let thesis = THESIS_TABLE_5_2
            .get(i)
            .map(|r| format!(" (thesis {:.4}, {:.4}, {:.4})", r[0], r[1], r[2]))
            .unwrap_or_default();
        s.record.step(
            STEP,
            Outcome::Done,
            &format!(
                "target {} ({} samples): mean error h {:+.4}, v {:+.4} deg; std y-z {:.4}, z-x {:.4}, x-y {:.4} deg{thesis}",
                t.target,
                t.samples,
                t.mean_error_deg[0],
                t.mean_error_deg[1],
                t.std_plane_deg[0],
                t.std_plane_deg[1],
                t.std_plane_deg[2]
            ),
        )?;
    }
    let mean = mean_std_planes(&result.targets);
    s.record.step(
        STEP,
        Outcome::Done,
        &format!(
            "mean std y-z {:.4}, z-x {:.4}, x-y {:.4} deg (thesis {:.4}, {:.4}, {:.4})",
            mean[0], mean[1], mean[2], THESIS_MEAN[0], THESIS_MEAN[1], THESIS_MEAN[2]
        ),
    )?;
    let [a, b] = result.axis.offset_deg;
    s.record.step(
        STEP,
        Outcome::Done,
        &format!(
            "visual axis alpha {a:+.3} ± {:.3}, beta {b:+.3} ± {:.3} deg from {} targets",
            result.sigma_deg[0],
            result.sigma_deg[1],
            result.targets.len()
        ),
    )?;
    Ok(Ok(()))
}

/// The rig's nine fixation targets rendered for a synthetic-rig room; on real cameras the
/// fixations are the patient's, given with `--subject`.
fn render_fixations(s: &Session) -> Result<PathBuf, Failure> {
    let sim = s
        .launch
        .file
        .nodes
        .iter()
        .filter(|n| n.run.get_ref() == "camera")
        .all(|n| n.arg("backend").and_then(toml::Value::as_str) == Some("sim"));
    if !sim {
        return Err(Failure::new(
            "no fixation images: the room's cameras are real",
            "record the patient on the targets and give the folder with --subject DIR \
             (or leave the step out with --no-subject)",
        ));
    }
    let work =
        s.args.work.clone().unwrap_or_else(|| {
            std::env::temp_dir().join(format!("eyegate-session-{}", s.record.id))
        });
    let dir = work.join("subject");
    println!(
        "the synthetic rig's nine targets, {} stereo images each, into {}",
        s.args.subject_frames,
        dir.display()
    );
    let args = super::rig::subject::SubjectArgs {
        layout: "default".to_owned(),
        alpha_deg: 5.0,
        beta_deg: 1.5,
        cornea_radius_mm: 7.8,
        pupil_to_cornea_centre_mm: 4.2,
        frames: s.args.subject_frames,
        seed: 1,
        out: dir.clone(),
    };
    super::rig::subject::run(&args).map_err(|e| {
        Failure::new(
            format!("rendering the rig's fixations: {e:#}"),
            "give a writable --work folder",
        )
    })?;
    Ok(dir)
}

/// The reference at the planned gaze: the arbiter's mean of the next stable samples.
fn reference(s: &Session) -> anyhow::Result<Result<(), Failure>> {
    const STEP: &str = "reference";
    if !s.confirm("The patient is positioned and fixates the planned gaze: take the reference?")? {
        return Ok(Err(Failure::new(
            "the operator declined the reference",
            "position the patient and run the session again",
        )));
    }
    while s.room_events.try_recv().is_ok() {}
    if let Err(failure) = s.command(Command::SetReference) {
        return Ok(Err(failure));
    }
    let Some(event) = s.next_event(Duration::from_secs(20), |e| {
        matches!(e.kind, EventKind::ReferenceSet { .. })
    }) else {
        let inhibits = qa::newest_gate(s)
            .map(|g| format!("; the arbiter inhibits for {}", g.reasons))
            .unwrap_or_default();
        return Ok(Err(Failure::new(
            format!("no reference within 20 s of set-reference{inhibits}"),
            "the eye must hold still and be seen by both cameras: check the monitor's page",
        )));
    };
    s.record.step(STEP, Outcome::Done, &event.text)?;
    Ok(Ok(()))
}

/// Treatment: armed, the gate watched for `--treatment-s`, then the figures.
fn treatment(s: &Session) -> anyhow::Result<Result<(), Failure>> {
    const STEP: &str = "treatment";
    if !s.confirm(&format!(
        "Arm the gate and treat for {} s?",
        s.args.treatment_s
    ))? {
        return Ok(Err(Failure::new(
            "the operator declined the treatment",
            "run the session again when ready",
        )));
    }
    if let Some(url) = monitor_url(&s.launch) {
        println!("the live view: {url}");
    }
    if let Err(failure) = s.command(Command::Arm) {
        return Ok(Err(failure));
    }
    s.record.step(STEP, Outcome::Done, "armed")?;
    let watched = match watch::gate(s, Duration::from_secs_f64(s.args.treatment_s)) {
        Ok(w) => w,
        Err(failure) => return Ok(Err(failure)),
    };
    s.record.step(STEP, Outcome::Done, &watched.summary())?;
    Ok(Ok(()))
}

/// The monitor's address, when the launch file runs one with `http`.
fn monitor_url(launch: &Checked) -> Option<String> {
    launch
        .file
        .nodes
        .iter()
        .filter(|n| n.run.get_ref() == "monitor")
        .find_map(|n| n.arg("http")?.as_str().map(|a| format!("http://{a}/")))
}

/// A path shown relative to the working folder where it is inside it.
pub fn shown(path: &Path) -> String {
    std::env::current_dir()
        .ok()
        .and_then(|d| path.strip_prefix(d).ok().map(|p| p.display().to_string()))
        .unwrap_or_else(|| path.display().to_string())
}
