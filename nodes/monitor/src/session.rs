//! A treatment session from the page: `eyegate session FILE --driven` run as a child process,
//! as the operator signed in. The key they signed in with goes to it on its stdin (never on
//! its command line, which every user of the host can read); its lines and its questions go
//! to the page, the operator's answers back. The steps are the command line's own, so the
//! two never differ.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::{Arc, Mutex};

use serde::Deserialize;
use serde_json::{Value, json};

use messages::SecretKey;

/// Lines of a session's output the page can show; older ones are dropped (and counted).
const TRANSCRIPT_LINES: usize = 2000;

/// What the operator chose on the page.
#[derive(Clone, Debug, Deserialize)]
pub struct Options {
    /// Treatment time, seconds.
    pub treatment_s: f64,
    /// Leave out the subject calibration.
    #[serde(default)]
    pub no_subject: bool,
}

/// Where sessions come from: the `eyegate` binary and the room's launch file.
pub struct Sessions {
    eyegate: PathBuf,
    launch: Option<PathBuf>,
    run: Mutex<Option<Run>>,
}

struct Run {
    operator: String,
    started_ns: i64,
    options: Options,
    shown: Arc<Mutex<Transcript>>,
    stdin: Option<ChildStdin>,
    child: Child,
    /// The exit status once seen (`None` inside: killed by a signal).
    exit: Option<Option<i32>>,
    stopped_by: Option<String>,
}

#[derive(Default)]
struct Transcript {
    lines: VecDeque<String>,
    dropped: u64,
    /// The question the session waits on, if any.
    question: Option<String>,
}

impl Transcript {
    fn push(&mut self, line: String) {
        if let Some(question) = line.strip_prefix("ask: ") {
            self.question = Some(question.to_owned());
        } else if line.starts_with("answered: ") {
            self.question = None;
        }
        self.lines.push_back(line);
        if self.lines.len() > TRANSCRIPT_LINES {
            self.lines.pop_front();
            self.dropped += 1;
        }
    }
}

/// Every line of `from` into `shown`, until it closes.
fn pump(from: impl Read + Send + 'static, shown: Arc<Mutex<Transcript>>) {
    let spawned = std::thread::Builder::new()
        .name("session-output".into())
        .spawn(move || {
            for line in BufReader::new(from).lines() {
                let Ok(line) = line else { return };
                shown.lock().unwrap_or_else(|e| e.into_inner()).push(line);
            }
        });
    if let Err(e) = spawned {
        eprintln!("monitor: the session's output is not read: {e}");
    }
}

impl Sessions {
    pub fn new(eyegate: PathBuf, launch: Option<PathBuf>) -> Sessions {
        Sessions {
            eyegate,
            launch,
            run: Mutex::new(None),
        }
    }

    /// Why this monitor cannot run a session, if it cannot.
    fn unavailable(&self) -> Option<String> {
        if self.launch.is_none() {
            return Some(
                "this monitor was started without --session-launch (the launcher passes the \
                 room's launch file): run `eyegate session FILE` on the command line"
                    .to_owned(),
            );
        }
        (!self.eyegate.is_file()).then(|| {
            format!(
                "no eyegate command at {} (--eyegate)",
                self.eyegate.display()
            )
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Option<Run>> {
        self.run.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The newest session, as the page shows it.
    pub fn status(&self) -> Value {
        let mut run = self.lock();
        let run = run.as_mut().map(|run| {
            if run.exit.is_none()
                && let Ok(Some(status)) = run.child.try_wait()
            {
                run.exit = Some(status.code());
            }
            let shown = run.shown.lock().unwrap_or_else(|e| e.into_inner());
            json!({
                "operator": run.operator,
                "started_ns": run.started_ns,
                "treatment_s": run.options.treatment_s,
                "no_subject": run.options.no_subject,
                "lines": shown.lines,
                "dropped": shown.dropped,
                "question": if run.exit.is_none() { shown.question.clone() } else { None },
                "running": run.exit.is_none(),
                "exit": run.exit.map(|code| code.map_or_else(|| "killed".to_owned(), |c| c.to_string())),
                "stopped_by": run.stopped_by,
            })
        });
        let why = self.unavailable();
        json!({"ok": true, "available": why.is_none(), "why": why, "run": run})
    }

    /// Starts a session as `operator`, whose key `secret` signs its commands and steps.
    pub fn start(
        &self,
        operator: &str,
        secret: &SecretKey,
        options: Options,
    ) -> Result<(), String> {
        if let Some(why) = self.unavailable() {
            return Err(why);
        }
        if !(options.treatment_s > 0.0 && options.treatment_s <= 4.0 * 3600.0) {
            return Err("the treatment time is above 0 s and at most 4 h".to_owned());
        }
        let mut run = self.lock();
        if let Some(current) = run.as_mut()
            && current.exit.is_none()
            && matches!(current.child.try_wait(), Ok(None))
        {
            return Err(format!(
                "operator {}'s session is running: stop it first",
                current.operator
            ));
        }
        let launch = self.launch.as_ref().ok_or("no launch file")?;
        let mut command = Command::new(&self.eyegate);
        command
            .arg("session")
            .arg(launch)
            .args(["--driven", "--operator", operator])
            .arg("--treatment-s")
            .arg(options.treatment_s.to_string());
        if options.no_subject {
            command.arg("--no-subject");
        }
        let mut child = command
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("cannot run {}: {e}", self.eyegate.display()))?;
        let mut stdin = child.stdin.take();
        let handed = stdin
            .as_mut()
            .map(|s| writeln!(s, "{}", secret.to_hex()).and_then(|()| s.flush()));
        if !matches!(handed, Some(Ok(()))) {
            let _ = child.kill();
            let _ = child.wait();
            return Err("the session did not take the operator's key".to_owned());
        }
        let shown = Arc::new(Mutex::new(Transcript::default()));
        if let Some(out) = child.stdout.take() {
            pump(out, shown.clone());
        }
        if let Some(err) = child.stderr.take() {
            pump(err, shown.clone());
        }
        *run = Some(Run {
            operator: operator.to_owned(),
            started_ns: nodekit::realtime_ns(),
            options,
            shown,
            stdin,
            child,
            exit: None,
            stopped_by: None,
        });
        Ok(())
    }

    /// `operator`'s answer to the question the session waits on: that question.
    pub fn answer(&self, operator: &str, yes: bool) -> Result<String, String> {
        let mut run = self.lock();
        let run = run.as_mut().ok_or("no session")?;
        if run.operator != operator {
            return Err(format!(
                "the session is operator {}'s: they answer its questions",
                run.operator
            ));
        }
        let question = run
            .shown
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .question
            .take()
            .ok_or("the session asks nothing now")?;
        let stdin = run.stdin.as_mut().ok_or("the session has ended")?;
        writeln!(stdin, "{}", if yes { "yes" } else { "no" })
            .and_then(|()| stdin.flush())
            .map_err(|e| format!("the session did not take the answer: {e}"))?;
        Ok(question)
    }

    /// Stops the running session at once: the caller disarms the room, which the session
    /// no longer can.
    pub fn stop(&self, operator: &str) -> Result<(), String> {
        let mut run = self.lock();
        let run = run.as_mut().ok_or("no session")?;
        if run.exit.is_some() || !matches!(run.child.try_wait(), Ok(None)) {
            return Err("the session has ended".to_owned());
        }
        run.child
            .kill()
            .map_err(|e| format!("the session did not stop: {e}"))?;
        run.exit = Some(run.child.wait().ok().and_then(|s| s.code()));
        run.stdin = None;
        run.stopped_by = Some(operator.to_owned());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_question_waits_until_its_answer_and_the_transcript_stays_bounded() {
        let mut t = Transcript::default();
        t.push("QA keys PASSED ...".to_owned());
        t.push("ask: Arm the gate and treat for 5 s?".to_owned());
        assert_eq!(
            t.question.as_deref(),
            Some("Arm the gate and treat for 5 s?")
        );
        t.push("treatment 2/5 s: ENABLE in 80.0 % of 60 verdicts".to_owned());
        assert!(t.question.is_some(), "a progress line is no answer");
        t.push("answered: yes".to_owned());
        assert!(t.question.is_none());
        for i in 0..TRANSCRIPT_LINES + 10 {
            t.push(format!("line {i}"));
        }
        assert_eq!(t.lines.len(), TRANSCRIPT_LINES);
        assert_eq!(t.dropped, 14);
    }

    #[test]
    fn a_monitor_without_the_launch_file_says_where_sessions_run() {
        let sessions = Sessions::new(PathBuf::from("/nonexistent/eyegate"), None);
        let status = sessions.status();
        assert_eq!(status["available"], false);
        assert!(
            status["why"]
                .as_str()
                .unwrap_or_default()
                .contains("--session-launch"),
            "{status}"
        );
        let key = SecretKey::from_bytes([1; 32]);
        let options = Options {
            treatment_s: 5.0,
            no_subject: true,
        };
        assert!(sessions.start("operator", &key, options).is_err());
    }
}
