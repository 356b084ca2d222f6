//! What every command checks before it starts: its output path, and whether the job fits
//! (through [`myomesh_worker::guard`]); and what a failed command leaves behind: nothing it
//! wrote ([`Snapshot`]).

use super::exit;
use anyhow::Result;
use myomesh_proto::estimate::{self, Estimate};
use myomesh_proto::spec::JobSpec;
use myomesh_worker::guard::{self, Knob};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::SystemTime;

/// Commands whose `--out` is a directory (the others write one file, and its `.json`).
pub const DIR_OUTPUT: [&str; 11] = [
    "run",
    "mesh3d",
    "fibers",
    "study",
    "phantom",
    "layers",
    "fiber-study",
    "demo",
    "study-levels",
    "study-options",
    "study-sizes",
];

fn file_output(command: &str) -> bool {
    !DIR_OUTPUT.contains(&command)
}

/// Checks `--out` of `command` before any work: a directory command refuses an existing
/// file, a file command refuses an existing directory and gets its parent folder created.
pub fn out_path(command: &str, out: &Path) -> Result<()> {
    if file_output(command) {
        if out.is_dir() {
            return Err(exit::input(format!(
                "--out {} is an existing directory; name the output file (e.g. {}/out.stl)",
                out.display(),
                out.display()
            )));
        }
        let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|e| {
            exit::output(format!(
                "--out {}: cannot create the folder {}: {e}",
                out.display(),
                parent.display()
            ))
        })?;
        writable(out, parent)?;
    } else if out.exists() && !out.is_dir() {
        return Err(exit::input(format!(
            "--out {} is an existing file; name a directory (it is created if missing)",
            out.display()
        )));
    } else {
        // Created now, so that a path that cannot be a directory (below a file, on a
        // read-only file system) is reported before any work; a failed run removes it again
        // (see [`Snapshot`]).
        std::fs::create_dir_all(out).map_err(|e| {
            exit::output(format!("--out {}: cannot create this directory: {e}", out.display()))
        })?;
        writable(out, out)?;
    }
    Ok(())
}

/// Whether a file can be created in `dir` (permissions, a read-only file system): a probe
/// file is written and removed.
fn writable(out: &Path, dir: &Path) -> Result<()> {
    let probe = dir.join(format!(".myomesh-write-test-{}", std::process::id()));
    match std::fs::write(&probe, b"") {
        Ok(()) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(exit::output(format!(
            "--out {}: cannot write into {}: {e}",
            out.display(),
            dir.display()
        ))),
    }
}

/// Validates `spec` and refuses it if its estimate does not fit the machine; `base` resolves
/// the surface path (its size enters the estimate). Speaks field paths; the binary's
/// renderer turns them into the command's flags.
pub fn job(spec: &JobSpec, base: &Path, out: Option<&Path>) -> Result<Estimate> {
    spec.validate()?;
    let triangles = surface_triangles(&base.join(&spec.surface));
    let est = |s: &JobSpec| estimate::with_surface(s, triangles);
    let odd = |v: usize| v % 2 == 1;
    let any = |_: usize| true;
    let mut knobs: Vec<Knob<'_, JobSpec>> = Vec::new();
    let with_fibers = |s: &JobSpec, v: usize| {
        let mut s = s.clone();
        if let Some(f) = s.fibers.as_mut() {
            f.fibers = v;
            f.fine = 0;
        }
        s
    };
    let with_refinement = |s: &JobSpec, v: usize| {
        let mut s = s.clone();
        if let Some(f) = s.fibers.as_mut() {
            f.refinement = v;
        }
        s
    };
    if let Some(f) = &spec.fibers {
        knobs.push(Knob {
            name: "fibers.fibers",
            value: f.fibers,
            min: 3,
            valid: &odd,
            with: &with_fibers,
        });
        knobs.push(Knob {
            name: "fibers.refinement",
            value: f.refinement,
            min: 1,
            valid: &any,
            with: &with_refinement,
        });
    }
    let with_slices = |s: &JobSpec, v: usize| {
        let mut s = s.clone();
        s.mesh.slices = v;
        s
    };
    let with_grid = |s: &JobSpec, v: usize| {
        let mut s = s.clone();
        s.mesh.grid = v;
        s
    };
    let with_points = |s: &JobSpec, v: usize| {
        let mut s = s.clone();
        s.mesh.points_per_ring = v;
        s
    };
    let m = &spec.mesh;
    knobs.push(Knob {
        name: "mesh.slices",
        value: m.slices,
        min: 2,
        valid: &any,
        with: &with_slices,
    });
    knobs.push(Knob { name: "mesh.grid", value: m.grid, min: 3, valid: &any, with: &with_grid });
    let min_points = 8.max(4 * (m.grid.saturating_sub(1)));
    knobs.push(Knob {
        name: "mesh.points_per_ring",
        value: m.points_per_ring,
        min: min_points.min(m.points_per_ring),
        valid: &any,
        with: &with_points,
    });
    let e = guard::check("the job", spec, &est, &knobs, out)?;
    note_long(&e);
    Ok(e)
}

/// Tells the user before a long job starts what it will take.
fn note_long(e: &Estimate) {
    if e.seconds > LONG_JOB_SECONDS && !QUIET.load(Ordering::Relaxed) {
        eprintln!(
            "note: this job is estimated to take about {:.0} s and {} of memory (set {} to \
             refuse jobs longer than that)",
            e.seconds,
            guard::human(e.memory_bytes),
            guard::MAX_SECONDS_VAR
        );
    }
}

/// Refuses a spline fit of `rings` × `points` that would not fit (memory, or
/// `MYOMESH_MAX_SECONDS`), and notes a long one.
pub fn spline(rings: usize, points: usize, out: &Path) -> Result<()> {
    let est = |&(r, p): &(usize, usize)| estimate::spline(r, p);
    let any = |_: usize| true;
    let knobs = [
        Knob {
            name: "--rings",
            value: rings,
            min: 9,
            valid: &any,
            with: &|s: &(usize, usize), v| (v, s.1),
        },
        Knob {
            name: "--points",
            value: points,
            min: 8,
            valid: &any,
            with: &|s: &(usize, usize), v| (s.0, v),
        },
    ];
    let e = guard::check("the fit", &(rings, points), &est, &knobs, Some(out))?;
    note_long(&e);
    Ok(())
}

/// Refuses a phantom stack that would not fit.
pub fn phantom(slices: usize, out: &Path) -> Result<()> {
    let est = |&n: &usize| estimate::phantom(n);
    let any = |_: usize| true;
    let knobs =
        [Knob { name: "--slices", value: slices, min: 2, valid: &any, with: &|_: &usize, v| v }];
    let e = guard::check("the phantom", &slices, &est, &knobs, Some(out))?;
    note_long(&e);
    Ok(())
}

/// Refuses an image stack (`files`) whose decoding and fit would not fit.
pub fn images(files: &[PathBuf], points: usize, no_spline: bool, out: &Path) -> Result<()> {
    let bytes: u64 = files.iter().filter_map(|f| std::fs::metadata(f).ok()).map(|m| m.len()).sum();
    let est = |&p: &usize| estimate::images(files.len(), bytes, p, no_spline);
    let any = |_: usize| true;
    let knobs =
        [Knob { name: "--points", value: points, min: 8, valid: &any, with: &|_: &usize, v| v }];
    let e = guard::check("the stack", &points, &est, &knobs, Some(out))?;
    note_long(&e);
    Ok(())
}

/// Jobs estimated to take longer than this get a note before they start, seconds.
const LONG_JOB_SECONDS: f64 = 30.0;

/// `--quiet`: no notes.
pub static QUIET: AtomicBool = AtomicBool::new(false);

/// `--repeat` of `study` and `bench`: 1 to [`MAX_REPEAT`] runs.
pub fn repeat(repeat: usize) -> Result<()> {
    if (1..=MAX_REPEAT).contains(&repeat) {
        return Ok(());
    }
    Err(exit::input(format!("--repeat {repeat}: an integer in [1, {MAX_REPEAT}] (runs per case)")))
}

/// The most timing runs per case.
pub const MAX_REPEAT: usize = 1000;

/// Refuses `synth` sizes that would not fit.
pub fn synth(around: usize, along: usize, out: &Path) -> Result<()> {
    if around < 8 || along < 3 {
        return Err(exit::input(format!(
            "--around {around} --along {along}: at least 8 points around and 3 rings along"
        )));
    }
    let est = |&(a, l): &(usize, usize)| estimate::synth(a, l);
    let any = |_: usize| true;
    let knobs = [
        Knob {
            name: "--around",
            value: around,
            min: 8,
            valid: &any,
            with: &|s: &(usize, usize), v| (v, s.1),
        },
        Knob {
            name: "--along",
            value: along,
            min: 3,
            valid: &any,
            with: &|s: &(usize, usize), v| (s.0, v),
        },
    ];
    guard::check("the surface", &(around, along), &est, &knobs, Some(out))?;
    Ok(())
}

/// Refuses a fiber-file tool whose output or memory would not fit: `estimate` prices the
/// value `value` of the one option `flag` (smallest sensible value `min`); the input's layout
/// comes from its header (an unreadable header is left to the tool, which says why).
pub fn tool(
    flag: &str,
    value: usize,
    min: usize,
    estimate: &dyn Fn(&usize) -> Estimate,
    out: Option<&Path>,
) -> Result<()> {
    let any = |_: usize| true;
    let knobs = [Knob { name: flag, value, min, valid: &any, with: &|_: &usize, v| v }];
    guard::check(&format!("{flag} {value}"), &value, estimate, &knobs, out)?;
    Ok(())
}

/// Refuses surface preparation of an STL too large for the machine.
pub fn surface(input: &Path, out: &Path) -> Result<()> {
    let t = surface_triangles(input) as u64;
    let est = |t: &u64| estimate::surface(*t);
    guard::check("preparing this surface", &t, &est, &[], Some(out))?;
    Ok(())
}

/// An upper bound of an STL file's triangles from its size (a binary record is 50 bytes; an
/// ASCII facet is longer); 0 if the file cannot be read (the reader reports that).
pub fn surface_triangles(path: &Path) -> usize {
    std::fs::metadata(path).map_or(0, |m| (m.len() / 50) as usize)
}

/// What the output path held before a command, so that a failed command removes exactly
/// what it wrote (new files, and files it overwrote — their old content is gone already).
#[derive(Debug)]
pub struct Snapshot {
    out: PathBuf,
    /// The entries of the output (a directory's, or the file and its `.json`) with their
    /// modification times; `None`: too many to sweep safely.
    entries: Option<HashMap<PathBuf, Option<SystemTime>>>,
    existed: bool,
    /// Folders the command may create above `out` that did not exist.
    missing_parents: Vec<PathBuf>,
}

fn modified(p: &Path) -> Option<SystemTime> {
    std::fs::metadata(p).and_then(|m| m.modified()).ok()
}

/// The entries of `dir` two levels deep (commands write at most into one level of
/// sub-folders), at most [`MAX_LISTED`] of them: `--out` naming a large tree stays cheap.
fn list(dir: &Path) -> HashMap<PathBuf, Option<SystemTime>> {
    let mut map = HashMap::new();
    let mut stack = vec![(dir.to_path_buf(), 0)];
    while let Some((d, depth)) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else { continue };
        for entry in rd.flatten() {
            let p = entry.path();
            if p.is_dir() && depth < 1 {
                stack.push((p.clone(), depth + 1));
            }
            map.insert(p.clone(), modified(&p));
            if map.len() >= MAX_LISTED {
                return map;
            }
        }
    }
    map
}

/// The most entries a snapshot records.
const MAX_LISTED: usize = 100_000;

impl Snapshot {
    /// Records `out` of `command` before it runs.
    pub fn take(command: &str, out: &Path) -> Snapshot {
        let file = file_output(command);
        let mut missing_parents = Vec::new();
        let mut p = if file { out.parent() } else { Some(out) };
        while let Some(d) = p.filter(|d| !d.as_os_str().is_empty() && !d.exists()) {
            missing_parents.push(d.to_path_buf());
            p = d.parent();
        }
        let entries = if file {
            let mut map = HashMap::new();
            for f in [out.to_path_buf(), json_beside(out)] {
                map.insert(f.clone(), modified(&f));
            }
            Some(map)
        } else {
            // A tree too large to list is not swept at all.
            Some(list(out)).filter(|m| m.len() < MAX_LISTED)
        };
        Snapshot { out: out.to_path_buf(), entries, existed: out.exists(), missing_parents }
    }

    /// Removes what the failed command wrote; returns the paths removed, without the output
    /// folder the command created itself (also removed, if empty): a job refused before any
    /// work leaves only that folder, and "removed 1 partial output file" would be untrue.
    pub fn clean_up(&self, command: &str) -> Vec<PathBuf> {
        let mut removed = Vec::new();
        // Never sweep the working directory or one of its ancestors (`--out .`): other
        // programs write there too.
        let cwd = std::env::current_dir().and_then(|d| d.canonicalize()).ok();
        if let (Some(cwd), Ok(out)) = (&cwd, self.out.canonicalize()) {
            if out.is_dir() && cwd.starts_with(&out) {
                return removed;
            }
        }
        let Some(before) = self.entries.clone() else { return removed };
        let now = if file_output(command) {
            [self.out.clone(), json_beside(&self.out)]
                .into_iter()
                .filter(|f| f.exists())
                .map(|f| {
                    let m = modified(&f);
                    (f, m)
                })
                .collect()
        } else {
            list(&self.out)
        };
        let mut paths: Vec<_> = now.into_iter().collect();
        // Files first, deepest paths first, so that emptied folders can go too.
        paths.sort_by_key(|(p, _)| std::cmp::Reverse(p.components().count()));
        for (p, m) in paths {
            // Folders that were there stay (emptied or not); files go if new or rewritten.
            let fresh = match before.get(&p) {
                None => true,
                Some(old) => !p.is_dir() && (old.is_none() || *old != m),
            };
            if !fresh {
                continue;
            }
            let ok = if p.is_dir() {
                std::fs::remove_dir(&p).is_ok()
            } else {
                std::fs::remove_file(&p).is_ok()
            };
            if ok {
                removed.push(p);
            }
        }
        if !self.existed && self.out.is_dir() {
            let _ = std::fs::remove_dir(&self.out);
        }
        for d in &self.missing_parents {
            let _ = std::fs::remove_dir(d);
        }
        removed
    }
}

fn json_beside(out: &Path) -> PathBuf {
    out.with_file_name(format!(
        "{}.json",
        out.file_name().map_or("out".into(), |n| n.to_string_lossy())
    ))
}
