//! Following a job: the event stream shown as progress bars per stage (indicatif) when stderr
//! is a terminal, as plain lines when it is not, or as JSON lines on stdout (`watch --json`).

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use myomesh_client::{Client, ClientError};
use myomesh_proto::api::{EventKind, JobEvent, JobInfo, JobState};
use std::collections::HashMap;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// How events are shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Progress bars on stderr (a terminal).
    Bars,
    /// One line per event on stderr, progress throttled to one line a second per stage.
    Lines,
    /// Every event as one JSON line on stdout; nothing on stderr but warnings.
    Json,
}

impl Mode {
    /// Bars on a terminal, plain lines elsewhere.
    pub fn for_stderr() -> Mode {
        if std::io::stderr().is_terminal() { Mode::Bars } else { Mode::Lines }
    }
}

#[derive(Debug)]
pub struct Display {
    mode: Mode,
    mp: MultiProgress,
    overall: Option<ProgressBar>,
    stages: HashMap<String, ProgressBar>,
    last_line: HashMap<String, Instant>,
    percent: f64,
}

impl Display {
    pub fn new(mode: Mode) -> Display {
        let target = if mode == Mode::Bars {
            ProgressDrawTarget::stderr_with_hz(10)
        } else {
            ProgressDrawTarget::hidden()
        };
        Display {
            mode,
            mp: MultiProgress::with_draw_target(target),
            overall: None,
            stages: HashMap::new(),
            last_line: HashMap::new(),
            percent: 0.0,
        }
    }

    /// A line for the user on stderr (above the bars), unless quiet or JSON.
    pub fn note(&self, msg: &str) {
        match self.mode {
            Mode::Bars => self.mp.suspend(|| eprintln!("{msg}")),
            Mode::Lines => eprintln!("{msg}"),
            Mode::Json => {}
        }
    }

    pub fn event(&mut self, ev: &JobEvent) {
        if self.mode == Mode::Json {
            println!("{}", serde_json::to_string(ev).expect("events serialize"));
            if let EventKind::Warning { message } = &ev.kind {
                eprintln!("warning: {message}");
            }
            return;
        }
        match &ev.kind {
            EventKind::State { state, reason } => {
                match state {
                    JobState::Queued => self.percent = 0.0, // requeued: the next attempt starts over
                    JobState::Succeeded => {
                        self.percent = 100.0;
                        if let Some(b) = &self.overall {
                            b.set_position(100);
                        }
                    }
                    _ => {}
                }
                let why = reason.as_deref().map(|r| format!(" ({r})")).unwrap_or_default();
                self.note(&format!("{} job {} {}{why}", self.tag(), ev.job_id, state.name()));
            }
            EventKind::StageStart { stage, level } => {
                let key = stage_key(stage, *level);
                if self.mode == Mode::Bars {
                    self.stage_bar(&key);
                } else {
                    self.note(&format!("{} {key} started", self.tag()));
                }
            }
            EventKind::Progress { stage, level, done, total, percent } => {
                self.percent = *percent;
                let key = stage_key(stage, *level);
                if self.mode == Mode::Bars {
                    let bar = self.stage_bar(&key);
                    bar.set_length((*total).max(1));
                    bar.set_position(*done);
                    self.overall_bar().set_position(percent.round() as u64);
                } else if self.due(&key) || done == total {
                    self.note(&format!("{} {key} {done}/{total}", self.tag()));
                }
            }
            EventKind::StageEnd { stage, level, seconds } => {
                let key = stage_key(stage, *level);
                if let Some(bar) = self.stages.get(&key) {
                    bar.set_position(bar.length().unwrap_or(1));
                    bar.finish_with_message(format!("{seconds:.2} s"));
                } else {
                    self.note(&format!("{} {key} done in {seconds:.2} s", self.tag()));
                }
            }
            EventKind::Warning { message } => self.note(&format!("warning: {message}")),
            EventKind::Artifact { name, bytes, .. } => {
                self.note(&format!("{} artifact {name} ({})", self.tag(), human_bytes(*bytes)))
            }
        }
    }

    /// Ends the bars (leaves them on screen).
    pub fn finish(&mut self) {
        let Some(overall) = self.overall.take() else { return };
        overall.finish();
        for b in self.stages.values() {
            if !b.is_finished() {
                b.abandon();
            }
        }
        // indicatif leaves the cursor at the end of the last bar: what follows starts below.
        eprintln!();
    }

    fn tag(&self) -> String {
        format!("[{:>3.0}%]", self.percent)
    }

    fn due(&mut self, key: &str) -> bool {
        let now = Instant::now();
        match self.last_line.get(key) {
            Some(t) if now.duration_since(*t) < Duration::from_secs(1) => false,
            _ => {
                self.last_line.insert(key.to_string(), now);
                true
            }
        }
    }

    fn overall_bar(&mut self) -> &ProgressBar {
        self.overall.get_or_insert_with(|| {
            let b = self.mp.insert(0, ProgressBar::new(100));
            b.set_style(
                ProgressStyle::with_template("{prefix:>16} [{bar:32.green}] {pos:>3}%  {elapsed}")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            b.set_prefix("job");
            b
        })
    }

    fn stage_bar(&mut self, key: &str) -> ProgressBar {
        self.overall_bar();
        if let Some(b) = self.stages.get(key) {
            return b.clone();
        }
        let b = self.mp.add(ProgressBar::new(1));
        b.set_style(
            ProgressStyle::with_template("{prefix:>16} [{bar:32.cyan}] {pos}/{len} {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        b.set_prefix(key.to_string());
        self.stages.insert(key.to_string(), b.clone());
        b
    }
}

fn stage_key(stage: &str, level: Option<usize>) -> String {
    match level {
        Some(l) => format!("{stage} ℓ={l}"),
        None => stage.to_string(),
    }
}

pub fn human_bytes(b: u64) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 { format!("{b} B") } else { format!("{v:.1} {}", UNITS[u]) }
}

/// Follows the job's events to its end and returns the job as it ended. Events that do not
/// parse are shown as warnings; the stream reconnects by itself.
pub async fn follow(
    client: &Client,
    job_id: &str,
    display: &mut Display,
) -> Result<JobInfo, ClientError> {
    let mut stream = client.events(job_id, None);
    let mut reconnects = 0;
    while let Some(item) = stream.next().await {
        if stream.reconnects() != reconnects {
            reconnects = stream.reconnects();
            let after = stream.last_event_id().map(|i| i.to_string()).unwrap_or("-".into());
            display.note(&format!("reconnected to the event stream (Last-Event-ID {after})"));
        }
        match item {
            Ok(ev) => display.event(&ev),
            Err(e @ ClientError::Protocol { status: 200, .. }) => {
                display.note(&format!("warning: {e}"))
            }
            Err(e) => {
                display.finish();
                return Err(e);
            }
        }
    }
    display.finish();
    client.get_job(job_id).await
}
