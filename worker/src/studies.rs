//! The seed's studies of the parallel algorithm (Sections 1.5.6–1.5.7), one command each:
//!
//! * [`levels`] — Fig. 1.32: the same 31 × 31 fibers from (ℓ, m) = (0, 3), (1, 1), (2, 0),
//!   ranked by the angle variance of the file without the boundary layer;
//! * [`options`] — Fig. 1.33: boundary conditions N/D × Laplace refinement r ∈ {1, 2, 3, 4} ×
//!   gradient g/s at ℓ = 1, m = 1 on 8 ranks, ranked by angle variance, with the length
//!   variance, the incomplete streamlines and the original's numbers (reference §8);
//! * [`sizes_with_runs`] — Table 1.2 from `sizes` with the byte counts of real runs beside it.
//!
//! Every case is a real run of this binary under `mpirun -n 8^ℓ … fibers --algorithm parallel`
//! (a child process per case: the rank count differs between cases), its output in
//! `OUT/<case>/` with the run's stdout and stderr in `OUT/<case>.log` (beside the folder: a
//! failed run removes its output folder), its figures read
//! from the run's `quality.json`. A case that fails is a row with status `failed` and the
//! last line of its log; the command then exits non-zero.

use crate::study::{svg_start, xml};
use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

/// How cases are launched and what every case shares.
#[derive(Debug, Clone)]
pub struct Runner {
    /// The worker binary (normally `std::env::current_exe()`).
    pub exe: PathBuf,
    /// The MPI launcher and its options, e.g. `["mpirun", "--oversubscribe"]`; empty: run
    /// the binary directly (one rank only).
    pub mpirun: Vec<String>,
    /// The surface and z range of every case.
    pub surface: PathBuf,
    pub z_range: (f64, f64),
    /// Extra arguments for every case's `fibers` command (e.g. `--elements-z 30`).
    pub extra: Vec<String>,
}

/// One case: a label, its recursion level and fine fibers, and its option arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    pub label: String,
    pub level: usize,
    pub fine: usize,
    pub args: Vec<String>,
}

/// The figures of one finished case (from its `quality.json`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Figures {
    /// Fibers per direction with and without the boundary layer.
    pub n_with: usize,
    pub n_without: usize,
    /// File sizes in bytes (with, without the boundary layer).
    pub bytes_with: u64,
    pub bytes_without: u64,
    /// Of the file without the boundary layer: valid fibers, length variance (§3.11b) and
    /// angle variance [rad²].
    pub valid: usize,
    pub length_variance: f64,
    pub angle_variance: f64,
    /// Streamlines traced, those that did not reach both ends, and those repaired.
    pub traced: usize,
    pub incomplete: usize,
    pub repaired: usize,
}

/// A case and what became of it.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseResult {
    pub case: Case,
    pub ranks: usize,
    /// `Err` with the last line of the log if the run failed.
    pub figures: Result<Figures, String>,
    pub seconds: f64,
}

/// Runs every case in order into `out/<label>/`; `log` gets one line per finished case.
pub fn run_cases(
    runner: &Runner,
    cases: &[Case],
    out: &Path,
    log: &dyn Fn(&str),
) -> Vec<CaseResult> {
    let mut results = Vec::new();
    for case in cases {
        let r = run_case(runner, case, &out.join(&case.label));
        log(&match &r.figures {
            Ok(f) => format!(
                "{:<8} {:>3} ranks  {}×{} valid {:>5}  length var {:.6}  angle var {:.6}  incomplete {:>4}  {:.1} s",
                case.label,
                r.ranks,
                f.n_without,
                f.n_without,
                f.valid,
                f.length_variance,
                f.angle_variance,
                f.incomplete,
                r.seconds
            ),
            Err(e) => format!(
                "{:<8} {:>3} ranks  FAILED after {:.1} s: {e}",
                case.label, r.ranks, r.seconds
            ),
        });
        results.push(r);
    }
    results
}

/// Runs one case (see the module docs).
pub fn run_case(runner: &Runner, case: &Case, dir: &Path) -> CaseResult {
    let ranks = 8usize.pow(case.level as u32);
    let start = Instant::now();
    let figures = launch(runner, case, ranks, dir).and_then(|()| read_figures(dir));
    CaseResult { case: case.clone(), ranks, figures, seconds: start.elapsed().as_secs_f64() }
}

fn launch(runner: &Runner, case: &Case, ranks: usize, dir: &Path) -> Result<(), String> {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let log_path = dir.with_extension("log");
    let log =
        std::fs::File::create(&log_path).map_err(|e| format!("{}: {e}", log_path.display()))?;
    let mut cmd = match runner.mpirun.split_first() {
        Some((launcher, opts)) => {
            let mut c = Command::new(launcher);
            c.args(opts).arg("-n").arg(ranks.to_string()).arg(&runner.exe);
            c
        }
        None if ranks == 1 => Command::new(&runner.exe),
        None => return Err(format!("ℓ = {} needs {ranks} MPI ranks: give --mpirun", case.level)),
    };
    cmd.args(["-q", "fibers", "--algorithm", "parallel"])
        .args(["--level", &case.level.to_string(), "--fine", &case.fine.to_string()])
        .arg("--surface")
        .arg(&runner.surface)
        .arg(format!("--z-range={}:{}", runner.z_range.0, runner.z_range.1))
        .args(&case.args)
        .args(&runner.extra)
        .arg("--out")
        .arg(dir)
        .stdin(Stdio::null())
        .stdout(log.try_clone().map_err(|e| e.to_string())?)
        .stderr(log);
    let status = cmd.status().map_err(|e| format!("cannot start {:?}: {e}", cmd.get_program()))?;
    if status.success() {
        return Ok(());
    }
    let text = std::fs::read_to_string(&log_path).unwrap_or_default();
    Err(format!("{status}: {}", reason(&text)))
}

/// The reason of a failed run from its log: the last `error:` line without the prefixes that
/// interleaved ranks stack up (mpirun's own banner comes after it), else the last line.
fn reason(log: &str) -> String {
    let error = log.lines().rev().find(|l| l.trim_start().starts_with("error:"));
    let line =
        error.or_else(|| log.lines().rev().find(|l| !l.trim().is_empty())).unwrap_or("no output");
    let mut line = line.trim();
    while let Some(rest) = line.strip_prefix("error:") {
        line = rest.trim_start();
    }
    line.to_string()
}

/// The figures of a finished run directory (its `quality.json` and file sizes).
pub fn read_figures(dir: &Path) -> Result<Figures, String> {
    let path = dir.join("quality.json");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let q: Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let nb = &q["no_boundary"];
    let int = |v: &Value, k: &str| v[k].as_u64().unwrap_or(0) as usize;
    let size = |v: &Value| {
        v["file"].as_str().and_then(|f| std::fs::metadata(dir.join(f)).ok()).map_or(0, |m| m.len())
    };
    let side = |v: &Value| (int(v, "total_fibers") as f64).sqrt().round() as usize;
    let traced = int(&q, "traced");
    Ok(Figures {
        n_with: side(&q),
        n_without: side(nb),
        bytes_with: size(&q),
        bytes_without: size(nb),
        valid: int(nb, "valid_fibers"),
        length_variance: nb["length_variance"].as_f64().unwrap_or(f64::NAN),
        angle_variance: nb["angle_variance"].as_f64().unwrap_or(f64::NAN),
        traced,
        incomplete: traced.saturating_sub(int(&q, "reached_both_ends")),
        repaired: int(&q, "repaired"),
    })
}

/// The cases of Fig. 1.32, or `pairs` of (ℓ, m): label `l{ℓ}m{m}`, default options.
pub fn level_cases(pairs: &[(usize, usize)]) -> Vec<Case> {
    pairs
        .iter()
        .map(|&(level, fine)| Case { label: format!("l{level}m{fine}"), level, fine, args: vec![] })
        .collect()
}

/// Fig. 1.32's (ℓ, m).
pub const LEVEL_PAIRS: [(usize, usize); 3] = [(0, 3), (1, 1), (2, 0)];

/// The cases of Fig. 1.33 at (ℓ, m): every N/D × r × g/s, labelled as the seed ("N4s").
pub fn option_cases(level: usize, fine: usize, refinements: &[usize]) -> Vec<Case> {
    let mut cases = Vec::new();
    for (bc, b) in [("neumann", 'N'), ("dirichlet", 'D')] {
        for &r in refinements {
            for (gradient, g) in [("solution", 's'), ("field", 'g')] {
                cases.push(Case {
                    label: format!("{b}{r}{g}"),
                    level,
                    fine,
                    args: ["--bc", bc, "--refinement", &r.to_string(), "--gradient", gradient]
                        .map(String::from)
                        .to_vec(),
                });
            }
        }
    }
    cases
}

/// The original's Fig. 1.33 numbers (reference §8, `plot_mesh_quality_options.py`: 31 × 31
/// fibers, ℓ = 1, m = 1, without boundary): label, length variance, angle variance [rad²].
pub const ORIGINAL_OPTIONS: [(&str, f64, f64); 8] = [
    ("N4s", 0.021903, 0.170323),
    ("N3s", 0.021851, 0.170508),
    ("N2s", 0.021813, 0.170817),
    ("D3s", 0.022020, 0.173889),
    ("D2s", 0.021959, 0.174923),
    ("D1g", 0.025242, 0.175060),
    ("D2g", 0.022535, 0.175867),
    ("D1s", 0.021662, 0.175973),
];

fn original(label: &str) -> Option<(f64, f64)> {
    ORIGINAL_OPTIONS.iter().find(|o| o.0 == label).map(|o| (o.1, o.2))
}

/// Finished cases first, by angle variance (best first), then the failed ones in run order.
pub fn ranked(results: &[CaseResult]) -> Vec<&CaseResult> {
    let mut ok: Vec<&CaseResult> = results.iter().filter(|r| r.figures.is_ok()).collect();
    ok.sort_by(|a, b| angle(a).total_cmp(&angle(b)));
    ok.extend(results.iter().filter(|r| r.figures.is_err()));
    ok
}

fn angle(r: &CaseResult) -> f64 {
    r.figures.as_ref().map_or(f64::INFINITY, |f| f.angle_variance)
}

/// The results as CSV, ranked ([`ranked`]); one line per case, failed ones with status
/// `failed` and the error. The original's numbers are columns where the seed has them.
pub fn csv(results: &[CaseResult]) -> String {
    let mut s = String::from(
        "rank,case,level,fine,ranks,status,fibers_with_boundary,fibers_without_boundary,valid,incomplete_streamlines,repaired,traced,length_variance,angle_variance,bytes_with_boundary,bytes_without_boundary,seconds,original_length_variance,original_angle_variance,error\n",
    );
    for (k, r) in ranked(results).into_iter().enumerate() {
        let c = &r.case;
        let (ol, oa) = original(&c.label)
            .map_or((String::new(), String::new()), |(l, a)| (l.to_string(), a.to_string()));
        let _ = match &r.figures {
            Ok(f) => writeln!(
                s,
                "{},{},{},{},{},ok,{},{},{},{},{},{},{},{},{},{},{:.1},{ol},{oa},",
                k + 1,
                c.label,
                c.level,
                c.fine,
                r.ranks,
                f.n_with,
                f.n_without,
                f.valid,
                f.incomplete,
                f.repaired,
                f.traced,
                f.length_variance,
                f.angle_variance,
                f.bytes_with,
                f.bytes_without,
                r.seconds
            ),
            Err(e) => writeln!(
                s,
                ",{},{},{},{},failed,,,,,,,,,,,{:.1},{ol},{oa},\"{}\"",
                c.label,
                c.level,
                c.fine,
                r.ranks,
                r.seconds,
                e.replace('"', "'")
            ),
        };
    }
    s
}

/// The results as an aligned text table (ranked).
pub fn table(results: &[CaseResult]) -> String {
    let mut s = format!(
        "{:>4} {:<8} {:>5} {:>7} {:>6} {:>10} {:>11} {:>11} {:>8}  {:>11} {:>11}\n",
        "rank",
        "case",
        "ranks",
        "fibers",
        "valid",
        "incomplete",
        "length_var",
        "angle_var",
        "seconds",
        "orig_length",
        "orig_angle"
    );
    for (k, r) in ranked(results).into_iter().enumerate() {
        let o =
            original(&r.case.label).map_or(String::new(), |(l, a)| format!("{l:>11.6} {a:>11.6}"));
        let _ = match &r.figures {
            Ok(f) => writeln!(
                s,
                "{:>4} {:<8} {:>5} {:>7} {:>6} {:>10} {:>11.6} {:>11.6} {:>8.1}  {o}",
                k + 1,
                r.case.label,
                r.ranks,
                format!("{0}×{0}", f.n_without),
                f.valid,
                f.incomplete,
                f.length_variance,
                f.angle_variance,
                r.seconds
            ),
            Err(e) => writeln!(s, "{:>4} {:<8} {:>5} FAILED: {e}", "-", r.case.label, r.ranks),
        };
    }
    s
}

/// A horizontal bar chart of the angle variances (ranked, best at the top as in the seed's
/// Fig. 1.33), the original's values as black ticks where the seed has them, failed cases
/// as a red "failed" label.
pub fn svg(title: &str, results: &[CaseResult]) -> String {
    let rows = ranked(results);
    let (left, right, top, bar) = (90.0, 150.0, 50.0, 24.0);
    let width = 720.0;
    let height = top + bar * rows.len() as f64 + 50.0;
    let max = rows
        .iter()
        .filter_map(|r| r.figures.as_ref().ok().map(|f| f.angle_variance))
        .chain(rows.iter().filter_map(|r| original(&r.case.label).map(|o| o.1)))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-12)
        * 1.1;
    let x = |v: f64| left + (width - left - right) * v / max;
    let mut s = svg_start([width, height], 12, 22.0, title);
    for (k, r) in rows.iter().enumerate() {
        let y = top + bar * k as f64;
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" text-anchor="end">{}</text>"#,
            left - 6.0,
            y + bar * 0.65,
            xml(&r.case.label)
        );
        match &r.figures {
            Ok(f) => {
                let _ = writeln!(
                    s,
                    r##"<rect x="{left}" y="{}" width="{:.1}" height="{}" fill="#4a7fb5"/><text x="{:.1}" y="{}">{:.6}  ({} incomplete)</text>"##,
                    y + 3.0,
                    x(f.angle_variance) - left,
                    bar - 6.0,
                    x(f.angle_variance) + 4.0,
                    y + bar * 0.65,
                    f.angle_variance,
                    f.incomplete
                );
            }
            Err(_) => {
                let _ = writeln!(
                    s,
                    r#"<text x="{}" y="{}" fill="red">failed (see the CSV)</text>"#,
                    left + 4.0,
                    y + bar * 0.65
                );
            }
        }
        if let Some((_, a)) = original(&r.case.label) {
            let _ = writeln!(
                s,
                r#"<line x1="{0:.1}" y1="{1}" x2="{0:.1}" y2="{2}" stroke="black" stroke-width="3"/>"#,
                x(a),
                y + 1.0,
                y + bar - 1.0
            );
        }
    }
    let y0 = top + bar * rows.len() as f64 + 4.0;
    let _ = writeln!(
        s,
        r#"<line x1="{left}" y1="{y0}" x2="{}" y2="{y0}" stroke="black"/>"#,
        width - right
    );
    for k in 0..=4 {
        let v = max * k as f64 / 4.0;
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{}" text-anchor="middle">{v:.3}</text>"#,
            x(v),
            y0 + 16.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">angle variance [rad²] of the fibers without boundary layer (lower is better); black tick: the original (reference §8)</text>"#,
        width / 2.0,
        y0 + 36.0
    );
    s.push_str("</svg>\n");
    s
}

/// Table 1.2: the rows of [`crate::toolbox::sizes::table`] with the byte counts and fiber
/// counts of the real runs in `runs` (directories `l{ℓ}m{m}` of [`levels`]-style studies)
/// where one exists, as CSV.
pub fn sizes_with_runs(rows: &[myomesh_proto::toolbox::SizesRow], runs: &[PathBuf]) -> String {
    let mut s = String::from(
        "level,fine,ranks,fibers_with_boundary,fibers_without_boundary,bytes_with_boundary,bytes_without_boundary,size_with_boundary,size_without_boundary,source,measured_fibers_with_boundary,measured_bytes_with_boundary,measured_bytes_without_boundary\n",
    );
    for r in rows {
        let label = format!("l{}m{}", r.level, r.fine);
        let measured = runs.iter().find_map(|d| read_figures(&d.join(&label)).ok());
        let human = crate::toolbox::sizes::human;
        let _ = write!(
            s,
            "{},{},{},{},{},{},{},{},{},",
            r.level,
            r.fine,
            r.ranks,
            r.fibers_with_boundary,
            r.fibers_without_boundary,
            r.bytes_with_boundary,
            r.bytes_without_boundary,
            human(r.bytes_with_boundary),
            human(r.bytes_without_boundary)
        );
        let _ = match measured {
            Some(f) => writeln!(s, "run,{0}x{0},{1},{2}", f.n_with, f.bytes_with, f.bytes_without),
            None => writeln!(s, "sizes,,,"),
        };
    }
    s
}

/// A bar chart of Table 1.2's file sizes (log scale), measured runs marked.
pub fn sizes_svg(rows: &[myomesh_proto::toolbox::SizesRow], runs: &[PathBuf]) -> String {
    let (left, top, bar, width) = (150.0, 50.0, 22.0, 760.0);
    let height = top + bar * rows.len() as f64 + 50.0;
    let lmax = rows.iter().map(|r| (r.bytes_with_boundary as f64).log10()).fold(6.0, f64::max);
    let lmin = 5.0;
    let x = |b: u64| left + (width - left - 170.0) * ((b as f64).log10() - lmin) / (lmax - lmin);
    let mut s = svg_start(
        [width, height],
        12,
        22.0,
        "Table 1.2: fiber file size per (ℓ, m) (log scale; green: measured in a real run)",
    );
    for (k, r) in rows.iter().enumerate() {
        let y = top + bar * k as f64;
        let label = format!("l{}m{}", r.level, r.fine);
        let run = runs.iter().any(|d| read_figures(&d.join(&label)).is_ok());
        let _ = writeln!(
            s,
            r##"<text x="{}" y="{}" text-anchor="end">ℓ={} m={} ({} ranks)</text><rect x="{left}" y="{}" width="{:.1}" height="{}" fill="{}"/><text x="{:.1}" y="{}">{n}×{n}  {}</text>"##,
            left - 6.0,
            y + bar * 0.7,
            r.level,
            r.fine,
            r.ranks,
            y + 3.0,
            x(r.bytes_with_boundary) - left,
            bar - 6.0,
            if run { "#3a9a4a" } else { "#4a7fb5" },
            x(r.bytes_with_boundary) + 4.0,
            y + bar * 0.7,
            crate::toolbox::sizes::human(r.bytes_with_boundary),
            n = r.fibers_with_boundary
        );
    }
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(label: &str, angle: Option<f64>) -> CaseResult {
        CaseResult {
            case: Case { label: label.into(), level: 1, fine: 1, args: vec![] },
            ranks: 8,
            figures: angle
                .map(|a| Figures { angle_variance: a, n_without: 31, ..Figures::default() })
                .ok_or_else(|| "exit 1: boom".to_string()),
            seconds: 1.0,
        }
    }

    #[test]
    fn the_reason_of_a_failure_is_the_last_error_line_of_the_log() {
        let log =
            "working\nerror: error: rank 48, level 2: inverted\n-----\n  Exit code: 1\n----\n";
        assert_eq!(reason(log), "rank 48, level 2: inverted");
        assert_eq!(reason("a\nlast words\n\n"), "last words");
    }

    #[test]
    fn sixteen_option_cases_with_the_seeds_labels() {
        let cases = option_cases(1, 1, &[1, 2, 3, 4]);
        assert_eq!(cases.len(), 16);
        let labels: Vec<&str> = cases.iter().map(|c| c.label.as_str()).collect();
        for (l, _, _) in ORIGINAL_OPTIONS {
            assert!(labels.contains(&l), "{l}");
        }
        assert_eq!(
            cases[0].args,
            ["--bc", "neumann", "--refinement", "1", "--gradient", "solution"]
        );
    }

    #[test]
    fn ranking_puts_failures_last_and_marks_them() {
        let rs = vec![result("D1s", Some(0.2)), result("l2m0", None), result("N4s", Some(0.1))];
        let order: Vec<&str> = ranked(&rs).iter().map(|r| r.case.label.as_str()).collect();
        assert_eq!(order, ["N4s", "D1s", "l2m0"]);
        let csv = csv(&rs);
        assert!(csv.lines().nth(3).unwrap().contains(",failed,"), "{csv}");
        assert!(csv.contains("boom") && csv.contains("0.170323"), "{csv}");
        assert!(svg("t", &rs).contains("failed"));
    }
}
