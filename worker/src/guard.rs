//! Resource guards: refuse, before any work, a job that will not fit.
//!
//! Every command turns its options into an [`Estimate`] (memory, output bytes, seconds; see
//! [`myomesh_proto::estimate`]) and calls [`check`] before it reads a byte. The limit is the
//! smaller of the memory the machine has available now (`MemAvailable` in `/proc/meminfo`)
//! and `MYOMESH_MAX_MEMORY` (bytes, or with a suffix K, M, G, T: `8G`), and the free space
//! of the output's file system (from `df -Pk`; skipped where `df` is missing). A refusal
//! says what was asked, what it needs, the limit, and — through [`largest_fitting`] — the
//! largest value of each option that would fit.
//!
//! The guard does no arithmetic of its own about the pipeline: the estimate is the model,
//! this module only compares it with the machine.

use myomesh_proto::estimate::Estimate;
use std::fmt;
use std::path::Path;

/// The environment variable that caps the memory a job may use.
pub const MAX_MEMORY_VAR: &str = "MYOMESH_MAX_MEMORY";

/// The environment variable that caps the estimated wall time of a job, seconds (unset: no
/// limit; long stages report progress at least every second instead).
pub const MAX_SECONDS_VAR: &str = "MYOMESH_MAX_SECONDS";

fn max_seconds() -> Result<Option<f64>, Refusal> {
    match std::env::var(MAX_SECONDS_VAR) {
        Err(_) => Ok(None),
        Ok(v) => match v.trim().parse::<f64>() {
            Ok(s) if s > 0.0 => Ok(Some(s)),
            _ => Err(Refusal {
                message: format!("{MAX_SECONDS_VAR}=\"{v}\" is not a positive number of seconds"),
            }),
        },
    }
}

/// Fraction of the available memory a job may plan to use: the estimate is a model, and the
/// rest of the machine keeps running (measured peaks lie within 0.5–1.0× the estimate).
pub const MEMORY_HEADROOM: f64 = 0.8;

/// What a job may use.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Bytes of memory a job may plan to use.
    pub memory_bytes: u64,
    /// Where the memory limit comes from, for the message.
    pub memory_source: String,
}

impl Limits {
    /// The machine's available memory (times [`MEMORY_HEADROOM`]), capped by
    /// `MYOMESH_MAX_MEMORY`.
    pub fn from_environment() -> Result<Limits, Refusal> {
        let machine = available_memory().map(|b| (b as f64 * MEMORY_HEADROOM) as u64);
        let configured = match std::env::var(MAX_MEMORY_VAR) {
            Ok(v) => Some(parse_bytes(&v).ok_or_else(|| Refusal {
                message: format!(
                    "{MAX_MEMORY_VAR}=\"{v}\" is not a size; write bytes or a number with K, M, G \
                     or T (e.g. 8G)"
                ),
            })?),
            Err(_) => None,
        };
        Ok(match (machine, configured) {
            (Some(m), Some(c)) if m < c => Limits {
                memory_bytes: m,
                memory_source: format!("{:.0} % of the available memory", MEMORY_HEADROOM * 100.0),
            },
            (_, Some(c)) => Limits { memory_bytes: c, memory_source: MAX_MEMORY_VAR.to_string() },
            (Some(m), None) => Limits {
                memory_bytes: m,
                memory_source: format!("{:.0} % of the available memory", MEMORY_HEADROOM * 100.0),
            },
            (None, None) => Limits { memory_bytes: u64::MAX, memory_source: "no limit".into() },
        })
    }

    /// Whether `e` fits the memory limit.
    pub fn fits(&self, e: &Estimate) -> bool {
        e.memory_bytes <= self.memory_bytes
    }
}

/// A job refused before any work.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct Refusal {
    pub message: String,
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

/// An option the user may lower, for the "what would fit" part of a refusal.
pub struct Knob<'a, S> {
    /// The option's name in messages (a job-spec field path, or a flag).
    pub name: &'a str,
    /// Its current value.
    pub value: usize,
    /// The smallest value it can take.
    pub min: usize,
    /// Only values with this property (e.g. odd fiber counts).
    pub valid: &'a dyn Fn(usize) -> bool,
    /// The job with this option set to a value.
    pub with: &'a dyn Fn(&S, usize) -> S,
}

impl<S> fmt::Debug for Knob<'_, S> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Knob({} = {})", self.name, self.value)
    }
}

/// The largest value `v` ≤ `knob.value` of the knob with `fits(with(job, v))`, by bisection
/// (the estimates grow with every option); `None` if not even the smallest fits.
pub fn largest_fitting<S>(job: &S, knob: &Knob<'_, S>, fits: &dyn Fn(&S) -> bool) -> Option<usize> {
    let ok = |v: usize| fits(&(knob.with)(job, v));
    let (mut lo, mut hi) = (knob.min, knob.value);
    if !ok(lo) {
        return None;
    }
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if ok(mid) { lo = mid } else { hi = mid }
    }
    let mut v = if ok(hi) { hi } else { lo };
    while v > knob.min && !(knob.valid)(v) {
        v -= 1;
    }
    Some(v)
}

/// Refuses `job` if its estimate does not fit the memory limit or the free space at `out`.
/// `what` names the job ("fibers --fibers 4097"), `estimate` is the model, and `knobs` are
/// the options to suggest smaller values of.
pub fn check<S>(
    what: &str,
    job: &S,
    estimate: &dyn Fn(&S) -> Estimate,
    knobs: &[Knob<'_, S>],
    out: Option<&Path>,
) -> Result<Estimate, Refusal> {
    let limits = Limits::from_environment()?;
    let e = estimate(job);
    if !limits.fits(&e) {
        let fits = |s: &S| limits.fits(&estimate(s));
        let hints = suggestions(job, knobs, &fits);
        return Err(Refusal {
            message: format!(
                "{what} would need about {} of memory, more than the {} allowed ({}); refused \
                 before any work. {hints}",
                human(e.memory_bytes),
                human(limits.memory_bytes),
                limits.memory_source
            ),
        });
    }
    if let Some(max) = max_seconds()? {
        if e.seconds > max {
            let fits = |s: &S| estimate(s).seconds <= max;
            let hints = suggestions(job, knobs, &fits);
            return Err(Refusal {
                message: format!(
                    "{what} would take about {:.0} s, more than {MAX_SECONDS_VAR}={max}; refused \
                     before any work. {hints}",
                    e.seconds
                ),
            });
        }
    }
    if let Some(dir) = out {
        if let Some(free) = free_disk(dir) {
            if e.output_bytes > free {
                let fits = |s: &S| estimate(s).output_bytes <= free;
                let hints = suggestions(job, knobs, &fits);
                return Err(Refusal {
                    message: format!(
                        "{what} would write about {}, but only {} are free at {}; refused before \
                         any work. {hints}",
                        human(e.output_bytes),
                        human(free),
                        dir.display()
                    ),
                });
            }
        }
    }
    Ok(e)
}

fn suggestions<S>(job: &S, knobs: &[Knob<'_, S>], fits: &dyn Fn(&S) -> bool) -> String {
    let parts: Vec<String> = knobs
        .iter()
        .filter_map(|k| {
            largest_fitting(job, k, fits)
                .filter(|&v| v < k.value)
                .map(|v| format!("{} ≤ {v} (now {})", k.name, k.value))
        })
        .collect();
    if parts.is_empty() {
        "Lower the sizes of the job.".to_string()
    } else {
        format!("What would fit, each alone: {}.", parts.join(", or "))
    }
}

/// `MemAvailable` from `/proc/meminfo`, bytes (`MemTotal` on kernels without it).
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let field = |name: &str| {
        text.lines().find_map(|l| {
            let rest = l.strip_prefix(name)?.trim();
            let kb: u64 = rest.trim_end_matches("kB").trim().parse().ok()?;
            Some(kb * 1024)
        })
    };
    field("MemAvailable:").or_else(|| field("MemTotal:"))
}

/// Free bytes of the file system that holds `path` (or its nearest existing ancestor), from
/// `df -Pk`; `None` where that is not available.
pub fn free_disk(path: &Path) -> Option<u64> {
    let mut dir = if path.as_os_str().is_empty() { Path::new(".") } else { path };
    while !dir.exists() {
        dir = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    }
    let out = std::process::Command::new("df").arg("-Pk").arg(dir).output().ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().nth(1)?;
    let kb: u64 = line.split_whitespace().nth(3)?.parse().ok()?;
    Some(kb * 1024)
}

/// Parses `8G`, `512M`, `1.5T`, `1000000` (bytes; K = 1024).
pub fn parse_bytes(s: &str) -> Option<u64> {
    let s = s.trim();
    let (num, mult) = match s.char_indices().last()? {
        (i, 'K' | 'k') => (&s[..i], 1u64 << 10),
        (i, 'M' | 'm') => (&s[..i], 1 << 20),
        (i, 'G' | 'g') => (&s[..i], 1 << 30),
        (i, 'T' | 't') => (&s[..i], 1 << 40),
        _ => (s, 1),
    };
    let v: f64 = num.trim().parse().ok()?;
    (v.is_finite() && v >= 0.0).then_some((v * mult as f64) as u64)
}

/// Bytes for people: `37.3 GB`.
pub fn human(bytes: u64) -> String {
    let b = bytes as f64;
    match b {
        _ if b >= 1e12 => format!("{:.1} TB", b / 1e12),
        _ if b >= 1e9 => format!("{:.1} GB", b / 1e9),
        _ if b >= 1e6 => format!("{:.1} MB", b / 1e6),
        _ if b >= 1e3 => format!("{:.1} kB", b / 1e3),
        _ => format!("{bytes} bytes"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse() {
        assert_eq!(parse_bytes("8G"), Some(8 << 30));
        assert_eq!(parse_bytes("512m"), Some(512 << 20));
        assert_eq!(parse_bytes("1000"), Some(1000));
        assert_eq!(parse_bytes("lots"), None);
        assert_eq!(parse_bytes("-1G"), None);
        assert_eq!(human(37_343_415_000), "37.3 GB");
    }

    #[test]
    fn the_machine_has_memory_and_disk() {
        assert!(available_memory().unwrap() > 1 << 20);
        assert!(free_disk(Path::new("/no/such/dir/below/root")).is_some());
    }

    #[test]
    fn bisection_finds_the_largest_odd_value() {
        let est = |n: &usize| Estimate { memory_bytes: (*n as u64).pow(2), ..Estimate::default() };
        let knob = Knob { name: "n", value: 4097, min: 3, valid: &|v| v % 2 == 1, with: &|_, v| v };
        let fits = |n: &usize| est(n).memory_bytes <= 1_000_000;
        assert_eq!(largest_fitting(&4097, &knob, &fits), Some(999));
        let none = |_: &usize| false;
        assert_eq!(largest_fitting(&4097, &knob, &none), None);
    }
}
