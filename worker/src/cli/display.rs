//! Progress on stderr: a rewritten line on a terminal, one line per stage otherwise — and a
//! heartbeat, so that no command is silent for more than a second: while a stage runs without
//! reporting (a large Laplace solve, tracing, a big slice, a spline fit), a ticker thread prints
//! the stage, its last count and the elapsed time once a second.

use myomesh_worker::progress::{Progress, Stage};
use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How often the heartbeat looks, and the silence after which it speaks.
const HEARTBEAT: Duration = Duration::from_secs(1);

/// Whether the heartbeat runs (off for `pool`, which serves for hours and reports through the
/// server instead).
pub static HEARTBEAT_ON: AtomicBool = AtomicBool::new(true);

#[derive(Debug)]
struct State {
    /// The stage last reported, its count, and when.
    stage: Option<(Stage, usize, usize)>,
    /// When a line was last printed: the heartbeat speaks after [`HEARTBEAT`] of silence.
    /// (Reports that print nothing do not count: on a log, a stage reporting every slice
    /// would otherwise keep the heartbeat quiet while nothing appears.)
    printed: Instant,
    /// The stage (and parallel level) whose completion line was printed (non-terminal output).
    finished: Option<(Stage, Option<usize>)>,
    /// The parallel algorithm's current level, shown before the stage.
    level: Option<usize>,
}

impl State {
    /// The stage's name as shown: `ℓ1 trace` inside a level of the parallel algorithm.
    fn name(&self, stage: Stage) -> String {
        match self.level {
            Some(l) => format!("ℓ{l} {}", stage.name()),
            None => stage.name().to_string(),
        }
    }
}

/// The binary's [`Progress`].
#[derive(Debug)]
pub struct Display {
    quiet: bool,
    tty: bool,
    start: Instant,
    state: Arc<Mutex<State>>,
    stop: Arc<AtomicBool>,
    ticker: Option<std::thread::JoinHandle<()>>,
}

impl Display {
    pub fn new(quiet: bool) -> Display {
        let start = Instant::now();
        let state = Arc::new(Mutex::new(State {
            stage: None,
            printed: start,
            finished: None,
            level: None,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let tty = std::io::stderr().is_terminal();
        let ticker =
            (!quiet && HEARTBEAT_ON.load(Ordering::Relaxed) && !mpi_follower()).then(|| {
                let (state, stop) = (state.clone(), stop.clone());
                std::thread::spawn(move || heartbeat(&state, &stop, start, tty))
            });
        Display { quiet, tty, start, state, stop, ticker }
    }
}

/// Whether this process is a rank other than 0 of an MPI launch (Open MPI's or a PMI
/// launcher's rank variable): rank 0 prints the progress of all ranks, aggregated, and a
/// heartbeat from each of 64 ranks would bury it (8 687 "working…" lines in a 64-rank run).
fn mpi_follower() -> bool {
    ["OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK"]
        .iter()
        .find_map(|v| std::env::var(v).ok())
        .is_some_and(|r| r.trim() != "0")
}

fn heartbeat(state: &Mutex<State>, stop: &AtomicBool, start: Instant, tty: bool) {
    // Sleep in short steps so that the binary exits promptly when the command ends.
    let step = Duration::from_millis(50);
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(step);
        let Ok(mut s) = state.lock() else { return };
        if s.printed.elapsed() < HEARTBEAT {
            continue;
        }
        let t = start.elapsed().as_secs_f64();
        // Before any report, or a finished stage whose successor has not reported yet.
        let what = match s.stage {
            None => "working…".to_string(),
            Some((stage, done, total)) if done >= total => {
                format!("working… (after {} {done}/{total})", s.name(stage))
            }
            Some((stage, done, total)) => format!("{:>8} working… {done}/{total}", s.name(stage)),
        };
        let mut err = std::io::stderr().lock();
        let _ = if tty {
            write!(err, "\r{what}  {t:6.1} s")
        } else {
            writeln!(err, "{what} at {t:.1} s")
        };
        s.printed = Instant::now();
    }
}

impl Drop for Display {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.ticker.take() {
            let _ = t.join();
        }
    }
}

impl Progress for Display {
    fn level(&self, level: usize, _levels: usize) {
        if let Ok(mut s) = self.state.lock() {
            s.level = Some(level);
        }
    }

    fn report(&self, stage: Stage, done: usize, total: usize) {
        if self.quiet {
            return;
        }
        let Ok(mut s) = self.state.lock() else { return };
        s.stage = Some((stage, done, total));
        let t = self.start.elapsed().as_secs_f64();
        let mut err = std::io::stderr().lock();
        if self.tty {
            let width = 30;
            let filled = (done * width).checked_div(total).unwrap_or(width);
            let bar: String = (0..width).map(|k| if k < filled { '#' } else { '.' }).collect();
            let _ = write!(err, "\r{:>8} [{bar}] {done}/{total}  {t:6.2} s", s.name(stage));
            if done == total {
                let _ = writeln!(err);
            }
        } else if done == total && s.finished != Some((stage, s.level)) {
            let _ = writeln!(err, "{:>8} done ({done}) at {t:.3} s", s.name(stage));
            s.finished = Some((stage, s.level));
        } else if done < total && s.printed.elapsed() >= HEARTBEAT {
            // One line per second at most: a log stays readable, and a stage that reports
            // often is never silent for longer than that.
            let _ = writeln!(err, "{:>8} {done}/{total} at {t:.1} s", s.name(stage));
        } else {
            return;
        }
        s.printed = Instant::now();
    }
}
