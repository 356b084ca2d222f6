//! The seed's study of Fig. 1.18: mesh quality and run time of every triangulation ×
//! parameter-domain combination on the same slices, as a table, CSV and SVG bar chart.
//!
//! Each combination is timed end to end in memory — STL read, surface preparation, slicing,
//! boundary points, every slice, stacking and quality — the fastest of `repeat` runs.

use crate::job::{self, JobError};
use crate::pipeline::{self, MeshParams};
use crate::progress::Silent;
use myomesh_proto::quality::MeshQuality;
use myomesh_proto::spec::{Domain, JobSpec, Triangulation};
use std::fmt::Write;
use std::path::Path;
use std::time::Instant;

/// One combination's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyRow {
    pub triangulation: Triangulation,
    pub domain: Domain,
    pub improve: bool,
    /// `None` if the combination failed; then `error` says why.
    pub quality: Option<MeshQuality>,
    pub error: Option<String>,
    /// Fastest wall time over the repeats, seconds.
    pub seconds: f64,
}

/// Runs every combination on `base`'s surface and mesh options; `log` receives one line per
/// finished combination.
pub fn run(
    base: &JobSpec,
    with_improve: bool,
    repeat: usize,
    log: &dyn Fn(&str),
) -> Result<Vec<StudyRow>, JobError> {
    base.validate()?;
    // Fail early (and clearly) if the surface itself cannot be read.
    job::load_surface(base, Path::new("."))?;
    let mut rows = Vec::new();
    let improves: &[bool] = if with_improve { &[false, true] } else { &[false] };
    for &improve in improves {
        for t in Triangulation::ALL {
            for d in Domain::ALL {
                let mut spec = base.clone();
                spec.mesh.triangulation = t;
                spec.mesh.domain = d;
                spec.mesh.improve = improve;
                let row = run_one(&spec, repeat);
                log(&format!(
                    "{:>4} + {:<7}{} {}",
                    t.name(),
                    d.name(),
                    if improve { " improved" } else { "" },
                    row_summary(&row)
                ));
                rows.push(row);
            }
        }
    }
    Ok(rows)
}

fn run_one(spec: &JobSpec, repeat: usize) -> StudyRow {
    let mut best = f64::INFINITY;
    let mut quality = None;
    let mut error = None;
    for _ in 0..repeat {
        let start = Instant::now();
        let r = job::load_surface(spec, Path::new(".")).map_err(|e| e.to_string()).and_then(
            |(s, _)| {
                pipeline::mesh3d(&s, &spec.mesh, &MeshParams::default(), &Silent)
                    .map_err(|e| e.to_string())
            },
        );
        best = best.min(start.elapsed().as_secs_f64());
        match r {
            Ok(m) => quality = Some(m.quality),
            Err(e) => {
                error = Some(e);
                break;
            }
        }
    }
    StudyRow {
        triangulation: spec.mesh.triangulation,
        domain: spec.mesh.domain,
        improve: spec.mesh.improve,
        quality,
        error,
        seconds: best,
    }
}

fn row_summary(r: &StudyRow) -> String {
    match (&r.quality, &r.error) {
        (Some(q), _) => format!(
            "rel_length_std {:.4}  length_var {:.4}  angle_var {:.4}  min SJ {:+.3}  inverted {:>3}  {:.4} s",
            q.rel_length_std,
            q.length_variance,
            q.angle_variance,
            q.min_scaled_jacobian,
            q.inverted_elements,
            r.seconds
        ),
        (None, Some(e)) => format!("failed: {e}"),
        (None, None) => "no result".to_string(),
    }
}

/// The study as an aligned text table.
pub fn table(rows: &[StudyRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<5} {:<8} {:<8} {:>14} {:>12} {:>12} {:>10} {:>9} {:>9} {:>10}",
        "tri",
        "domain",
        "improve",
        "rel_len_std",
        "length_var",
        "angle_var",
        "min_SJ",
        "inv_hex",
        "inv_quad",
        "seconds"
    );
    for r in rows {
        match &r.quality {
            Some(q) => {
                let _ = writeln!(
                    s,
                    "{:<5} {:<8} {:<8} {:>14.4} {:>12.4} {:>12.4} {:>10.3} {:>9} {:>9} {:>10.4}",
                    r.triangulation.name(),
                    r.domain.name(),
                    r.improve,
                    q.rel_length_std,
                    q.length_variance,
                    q.angle_variance,
                    q.min_scaled_jacobian,
                    q.inverted_elements,
                    q.inverted_quads,
                    r.seconds
                );
            }
            None => {
                let _ = writeln!(
                    s,
                    "{:<5} {:<8} {:<8} failed: {}",
                    r.triangulation.name(),
                    r.domain.name(),
                    r.improve,
                    r.error.as_deref().unwrap_or("")
                );
            }
        }
    }
    s
}

/// The study as CSV (one header line).
pub fn csv(rows: &[StudyRow]) -> String {
    let mut s = String::from(
        "triangulation,domain,improve,rel_length_std,length_variance,angle_variance,min_scaled_jacobian,\
         inverted_elements,inverted_quads,seconds,error\n",
    );
    for r in rows {
        let q = r.quality.clone().unwrap_or_default();
        let ok = r.quality.is_some();
        let num = |v: f64| if ok { format!("{v}") } else { String::new() };
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},\"{}\"",
            r.triangulation.name(),
            r.domain.name(),
            r.improve,
            num(q.rel_length_std),
            num(q.length_variance),
            num(q.angle_variance),
            num(q.min_scaled_jacobian),
            if ok { q.inverted_elements.to_string() } else { String::new() },
            if ok { q.inverted_quads.to_string() } else { String::new() },
            r.seconds,
            r.error.as_deref().unwrap_or("").replace('"', "'")
        );
    }
    s
}

/// A bar chart like the seed's Fig. 1.18: per combination the relative edge-length standard
/// deviation (red, left axis) and the time (yellow, right axis), grouped by triangulation.
pub fn svg(rows: &[StudyRow]) -> String {
    let (w, h, left, right, top, bottom) =
        (60.0 * rows.len() as f64 + 160.0, 420.0, 70.0, 90.0, 40.0, 90.0);
    let plot_h = h - top - bottom;
    let qmax = rows
        .iter()
        .filter_map(|r| r.quality.as_ref().map(|q| q.rel_length_std))
        .fold(0.0f64, f64::max)
        .max(1e-9)
        * 1.1;
    let tmax = rows.iter().map(|r| r.seconds).fold(0.0f64, f64::max).max(1e-9) * 1.1;
    let slot = (w - left - right) / rows.len() as f64;
    let mut s = svg_start(
        [w, h],
        11,
        20.0,
        "Mesh quality (red, lower is better) and duration (yellow) per combination",
    );
    let y0 = top + plot_h;
    let _ =
        writeln!(s, r#"<line x1="{left}" y1="{y0}" x2="{}" y2="{y0}" stroke="black"/>"#, w - right);
    let _ = writeln!(s, r#"<line x1="{left}" y1="{top}" x2="{left}" y2="{y0}" stroke="black"/>"#);
    let _ =
        writeln!(s, r#"<line x1="{0}" y1="{top}" x2="{0}" y2="{y0}" stroke="black"/>"#, w - right);
    for k in 0..=4 {
        let f = k as f64 / 4.0;
        let y = y0 - f * plot_h;
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" text-anchor="end">{:.3}</text>"#,
            left - 4.0,
            y + 4.0,
            f * qmax
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}">{:.3} s</text>"#,
            w - right + 4.0,
            y + 4.0,
            f * tmax
        );
    }
    let _ = writeln!(
        s,
        r#"<text transform="translate(16,{}) rotate(-90)" text-anchor="middle">std. dev. of relative edge lengths</text>"#,
        top + plot_h / 2.0
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate({},{}) rotate(-90)" text-anchor="middle">duration [s]</text>"#,
        w - 12.0,
        top + plot_h / 2.0
    );
    for (k, r) in rows.iter().enumerate() {
        let x = left + slot * k as f64 + slot * 0.15;
        let bw = slot * 0.35;
        if let Some(q) = &r.quality {
            let bh = q.rel_length_std / qmax * plot_h;
            let _ = writeln!(
                s,
                r##"<rect x="{x}" y="{}" width="{bw}" height="{bh}" fill="#d62728"/>"##,
                y0 - bh
            );
        } else {
            let _ = writeln!(s, r#"<text x="{x}" y="{}" fill="red">failed</text>"#, y0 - 4.0);
        }
        let th = r.seconds / tmax * plot_h;
        let _ = writeln!(
            s,
            r##"<rect x="{}" y="{}" width="{bw}" height="{th}" fill="#f2c418"/>"##,
            x + bw,
            y0 - th
        );
        let label = format!(
            "{} {}{}",
            r.triangulation.name(),
            r.domain.name(),
            if r.improve { " +i" } else { "" }
        );
        let _ = writeln!(
            s,
            r#"<text transform="translate({},{}) rotate(-45)" text-anchor="end">{label}</text>"#,
            x + bw,
            y0 + 14.0
        );
    }
    s.push_str("</svg>\n");
    s
}

/// The opening of a study plot: the `<svg>` element of `size` = [width, height] with the
/// base font size, a white background and the centred `title` (escaped) at height `title_y`.
pub(crate) fn svg_start(size: [f64; 2], font_size: u32, title_y: f64, title: &str) -> String {
    let [w, h] = size;
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
         font-family=\"sans-serif\" font-size=\"{font_size}\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{}\" y=\"{title_y}\" text-anchor=\"middle\" font-size=\"14\">{}</text>\n",
        w / 2.0,
        xml(title)
    )
}

/// `s` with the XML special characters of text content escaped.
pub(crate) fn xml(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
