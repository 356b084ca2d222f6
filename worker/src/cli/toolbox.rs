//! The fiber-file toolbox commands (`refine`, `examine`, `to-vtk`, `resample`, `translate`,
//! `scale`, `reverse-x`, `reverse-y`, `swap-xy`, `sample`, `sizes`): flag parsing and
//! printing only; the work is `myomesh_worker::toolbox`. The interfaces of `refine`,
//! `examine` and `to-vtk` are stable: scripts depend on them.

use anyhow::{Context, Result};
use clap::Subcommand;
use myomesh_proto::args::{parse_range, parse_vec3};
use myomesh_worker::output::timestamp;
use myomesh_worker::toolbox::examine::{ExamineParams, examine};
use myomesh_worker::toolbox::export;
use myomesh_worker::toolbox::sample::SampleParams;
use myomesh_worker::toolbox::transform::{Transform, resample, transform};
use myomesh_worker::toolbox::{refine, sizes};
use std::path::{Path, PathBuf};

use super::{checks, exit};
use myomesh_proto::estimate::Estimate;

#[derive(Subcommand, Debug)]
pub enum ToolCommand {
    /// Interpolate M fine fibers between neighbouring key fibers: N×N → ((N−1)(M+1)+1)²,
    /// streamed (bounded memory).
    Refine {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// M: fine fibers interpolated between two neighbouring key fibers.
        #[arg(long)]
        fine: usize,
        /// The output file.
        #[arg(long)]
        out: PathBuf,
        /// Unix time for the header (default: SOURCE_DATE_EPOCH or now).
        #[arg(long)]
        timestamp: Option<i64>,
    },
    /// Header, bounding box, valid fibers, quality (angle and length variance), folded quads;
    /// pictures of the bottom, centre and top cross-sections (SVG and PNG).
    Examine {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Directory for the pictures (default: beside the input).
        #[arg(long)]
        pictures: Option<PathBuf>,
        /// Write no pictures.
        #[arg(long)]
        no_pictures: bool,
        /// Pixels of the PNG pictures' longer side.
        #[arg(long, default_value_t = 800)]
        png_size: usize,
    },
    /// The fibers as VTK, streamed (bounded memory): OUT.vts (structured grid), OUT.vtu
    /// (hexahedra, meshio reads it) or OUT.vtp (one polyline per valid fiber).
    ToVtk {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// The output file: .vts (structured grid), .vtu (hexahedra) or .vtp (polylines).
        #[arg(long)]
        out: PathBuf,
    },
    /// Every fiber at POINTS points equidistant in z over the z range.
    Resample {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// Points per fiber after resampling.
        #[arg(long)]
        points: usize,
        /// BOTTOM:TOP (default: the first valid fiber's ends).
        #[arg(long, value_parser = parse_range, allow_hyphen_values = true)]
        z_range: Option<[f64; 2]>,
        /// The output file.
        #[arg(long)]
        out: PathBuf,
        /// Unix time for the header (default: SOURCE_DATE_EPOCH or now).
        #[arg(long)]
        timestamp: Option<i64>,
    },
    /// Add X,Y,Z to every point of every valid fiber.
    Translate {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// Translation X,Y,Z.
        #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
        by: [f64; 3],
        /// The output file.
        #[arg(long)]
        out: PathBuf,
        /// Unix time for the header (default: SOURCE_DATE_EPOCH or now).
        #[arg(long)]
        timestamp: Option<i64>,
    },
    /// Multiply every point of every valid fiber by FACTOR.
    Scale {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// Scale factor.
        #[arg(long, allow_hyphen_values = true)]
        factor: f64,
        /// The output file.
        #[arg(long)]
        out: PathBuf,
        /// Unix time for the header (default: SOURCE_DATE_EPOCH or now).
        #[arg(long)]
        timestamp: Option<i64>,
    },
    /// new(i, j) = old(nx−1−i, j).
    ReverseX {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// The output file.
        #[arg(long)]
        out: PathBuf,
        /// Unix time for the header (default: SOURCE_DATE_EPOCH or now).
        #[arg(long)]
        timestamp: Option<i64>,
    },
    /// new(i, j) = old(i, ny−1−j).
    ReverseY {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// The output file.
        #[arg(long)]
        out: PathBuf,
        /// Unix time for the header (default: SOURCE_DATE_EPOCH or now).
        #[arg(long)]
        timestamp: Option<i64>,
    },
    /// new(i, j) = old(j, i).
    SwapXy {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// The output file.
        #[arg(long)]
        out: PathBuf,
        /// Unix time for the header (default: SOURCE_DATE_EPOCH or now).
        #[arg(long)]
        timestamp: Option<i64>,
    },
    /// A structured 3D mesh sampled from the fibers with strides: OUT.vtu, OUT.msh (Gmsh 4.1),
    /// OUT.inp (Abaqus), or OUT.json (node positions per subdomain for an OpenDiHu settings
    /// file, partitioned as the original's create_partitioned_meshes_for_settings.py).
    Sample {
        /// The input fiber file (.bin, OpenDiHu format).
        input: PathBuf,
        /// Strides SX,SY,SZ in fibers and points.
        #[arg(long, value_parser = parse_usize3, default_value = "1,1,1")]
        stride: [usize; 3],
        /// 27-node triquadratic elements (odd fiber and point counts).
        #[arg(long)]
        quadratic: bool,
        /// Subdomains NX,NY,NZ (JSON output only when more than one).
        #[arg(long, value_parser = parse_usize3, default_value = "1,1,1")]
        subdomains: [usize; 3],
        /// The original's distribute_nodes_equally.
        #[arg(long)]
        distribute_nodes_equally: bool,
        /// A further part NAME=FILE.bin (repeatable): a tendon tube's or the fat layer's .bin
        /// written by `layers`, sampled with the same strides, its own group NAME (physical
        /// group in .msh, ELSET in .inp, cell data `group` in .vtu/.xdmf); e.g.
        /// --part tendon_distal=out/tendon_distal.bin --part fat=out/fat.bin.
        #[arg(long, value_parser = parse_part)]
        part: Vec<export::PartFile>,
        /// The output file: .vtu, .msh, .inp, .xdmf (+ raw binary data files) or .json.
        #[arg(long)]
        out: PathBuf,
    },
    /// Benchmark: refine N×N → ((N−1)(M+1)+1)² streamed vs dd's sequential write rate in DIR,
    /// peak memory (default 33 → 513, 1481 points: 8.7 GiB, deleted afterwards).
    BenchFiles {
        /// Directory the benchmark writes into (its files are deleted afterwards).
        #[arg(long)]
        dir: PathBuf,
        /// N: key fibers per direction.
        #[arg(long, default_value_t = 33)]
        key: usize,
        /// M: fine fibers interpolated between two neighbouring key fibers.
        #[arg(long, default_value_t = 15)]
        fine: usize,
        /// Points per fiber.
        #[arg(long, default_value_t = 1481)]
        points: usize,
    },
    /// Table 1.2: fibers and file sizes of the parallel algorithm for levels × m × elements.
    Sizes {
        /// Recursion levels ℓ.
        #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
        levels: Vec<usize>,
        /// Fine fibers m.
        #[arg(long, value_delimiter = ',', default_value = "0,1,2,3")]
        fine: Vec<usize>,
        /// Elements per subdomain in x and y (made even).
        #[arg(long, value_delimiter = ',', default_value = "4")]
        elements: Vec<usize>,
        /// Points per fiber.
        #[arg(long, default_value_t = 1481)]
        points: usize,
        /// Also write the table as CSV.
        #[arg(long)]
        csv: Option<PathBuf>,
    },
}

pub fn run(quiet: bool, command: &ToolCommand) -> Result<()> {
    let say = |s: String| {
        if !quiet {
            println!("{s}");
        }
    };
    match command {
        ToolCommand::Refine { input, fine, out, timestamp: t } => {
            if let Some(l) = layout(input) {
                // Streamed: two rows of key fibers and one row of output fibers at a time
                // (`--fine 15` on 9 × 9: 22 MB peak, the binary's own size).
                let est = |&m: &usize| {
                    let nx = (l.nx.max(1) as u64 - 1).saturating_mul(m as u64 + 1) + 1;
                    let ny = (l.ny.max(1) as u64 - 1).saturating_mul(m as u64 + 1) + 1;
                    let fiber = l.n_points as u64 * 24;
                    Estimate {
                        output_bytes: nx.saturating_mul(ny).saturating_mul(fiber),
                        memory_bytes: BASE_BYTES.saturating_add(
                            (2 * l.nx as u64).saturating_add(nx).saturating_mul(fiber),
                        ),
                        ..Estimate::default()
                    }
                };
                checks::tool("--fine", *fine, 0, &est, Some(out))?;
            }
            let start = std::time::Instant::now();
            let info = refine::refine(input, *fine, out, timestamp(*t))
                .with_context(|| format!("cannot refine {}", input.display()))?;
            let secs = start.elapsed().as_secs_f64();
            say(format!(
                "wrote {}: {} × {} fibers × {} points ({} invalid), {} in {secs:.2} s ({:.0} MB/s)",
                out.display(),
                info.nx,
                info.ny,
                info.n_points,
                info.invalid,
                sizes::human(info.bytes),
                info.bytes as f64 / secs.max(1e-9) / 1e6
            ));
        }
        ToolCommand::Examine { input, json, pictures, no_pictures, png_size } => {
            if !(PNG_SIZES.0..=PNG_SIZES.1).contains(png_size) {
                return Err(exit::input(format!(
                    "--png-size {png_size}: an integer in [{}, {}] (pixels of the longer side)",
                    PNG_SIZES.0, PNG_SIZES.1
                )));
            }
            let dir = input.parent().map_or(PathBuf::from("."), |p| {
                if p.as_os_str().is_empty() { PathBuf::from(".") } else { p.to_path_buf() }
            });
            let params = ExamineParams {
                pictures: (!no_pictures).then(|| pictures.clone().unwrap_or(dir)),
                png_size: *png_size,
            };
            let r = examine(input, &params)
                .with_context(|| format!("cannot examine {}", input.display()))?;
            for w in &r.warnings {
                eprintln!("warning: {w}");
            }
            if *json {
                println!("{}", r.to_json());
            } else {
                println!("{}", examine_text(&r));
            }
        }
        ToolCommand::ToVtk { input, out } => {
            let (points, cells) = export::fibers_to_vtk(input, out)
                .with_context(|| format!("cannot convert {}", input.display()))?;
            say(format!("wrote {} ({points} points, {cells} cells)", out.display()));
        }
        ToolCommand::Resample { input, points, z_range, out, timestamp: t } => {
            if *points < 2 {
                return Err(exit::input(format!("--points {points}: at least 2 points per fiber")));
            }
            if let Some(l) = layout(input) {
                // One fiber in and out at a time: measured 56 B per output point
                // (`--points 1000000`: 78 MB peak).
                let est = |&p: &usize| Estimate {
                    output_bytes: (l.nx as u64 * l.ny as u64).saturating_mul(p as u64 * 24),
                    memory_bytes: BASE_BYTES
                        .saturating_add((p as u64).saturating_mul(RESAMPLE_BYTES_PER_POINT))
                        .saturating_add(l.n_points as u64 * 24),
                    ..Estimate::default()
                };
                checks::tool("--points", *points, 2, &est, Some(out))?;
            }
            let w = resample(input, *points, *z_range, out, timestamp(*t))
                .with_context(|| format!("cannot resample {}", input.display()))?;
            say(format!(
                "wrote {}: {} × {} fibers × {} points ({} invalid)",
                out.display(),
                w.nx,
                w.ny,
                w.n_points,
                w.invalid
            ));
        }
        ToolCommand::Translate { input, by, out, timestamp: t } => {
            if let Some((k, v)) =
                by.iter().enumerate().find(|(_, v)| !(v.is_finite() && v.abs() <= 1e9))
            {
                let axis = ["x", "y", "z"][k];
                return Err(exit::input(format!(
                    "--by ({axis}) {v}: a finite number with magnitude ≤ 1e9"
                )));
            }
            rewrite(quiet, input, Transform::Translate(*by), out, *t)?
        }
        ToolCommand::Scale { input, factor, out, timestamp: t } => {
            if !(factor.is_finite() && *factor != 0.0 && factor.abs() <= 1e9) {
                return Err(exit::input(format!(
                    "--factor {factor}: a finite, nonzero factor with magnitude ≤ 1e9 (0 would \
                     collapse every fiber to the origin, which the format reads as invalid)"
                )));
            }
            rewrite(quiet, input, Transform::Scale(*factor), out, *t)?
        }
        ToolCommand::ReverseX { input, out, timestamp: t } => {
            rewrite(quiet, input, Transform::ReverseX, out, *t)?
        }
        ToolCommand::ReverseY { input, out, timestamp: t } => {
            rewrite(quiet, input, Transform::ReverseY, out, *t)?
        }
        ToolCommand::SwapXy { input, out, timestamp: t } => {
            rewrite(quiet, input, Transform::SwapXy, out, *t)?
        }
        ToolCommand::Sample {
            input,
            stride,
            quadratic,
            subdomains,
            distribute_nodes_equally,
            part,
            out,
        } => {
            let params = SampleParams {
                strides: *stride,
                quadratic: *quadratic,
                subdomains: *subdomains,
                distribute_nodes_equally: *distribute_nodes_equally,
            };
            sample_cmd(quiet, input, &params, part, out)?
        }
        ToolCommand::BenchFiles { dir, key, fine, points } => {
            std::fs::create_dir_all(dir).map_err(|e| {
                exit::output(format!("--dir {}: cannot create it: {e}", dir.display()))
            })?;
            // Writes the key file and the refined one, then deletes both.
            let est = |&m: &usize| {
                let k = *key as u64;
                let n = k.saturating_sub(1).saturating_mul(m as u64 + 1) + 1;
                let fiber = *points as u64 * 24;
                Estimate {
                    output_bytes: (k * k + n.saturating_mul(n)).saturating_mul(fiber),
                    memory_bytes: BASE_BYTES
                        .saturating_add((2 * k).saturating_add(n).saturating_mul(fiber)),
                    ..Estimate::default()
                }
            };
            checks::tool("--fine", *fine, 0, &est, Some(dir))?;
            let b = myomesh_worker::toolbox::bench::run(dir, *key, *fine, *points)
                .with_context(|| format!("bench-files in {} failed", dir.display()))?;
            println!("{}", myomesh_worker::toolbox::bench::table(&b));
        }
        ToolCommand::Sizes { levels, fine, elements, points, csv } => {
            let rows = sizes::table(levels, fine, elements, *points);
            println!("{}", sizes::text(&rows));
            if let Some(csv) = csv {
                myomesh_proto::atomic::write_file(csv, sizes::csv(&rows).as_bytes())
                    .with_context(|| format!("cannot write {}", csv.display()))?;
                say(format!("wrote {}", csv.display()));
            }
        }
    }
    Ok(())
}

/// `examine --png-size`: smallest and largest side in pixels (16384² RGBA is 1 GiB).
const PNG_SIZES: (usize, usize) = (16, 16384);

/// The resident size of the binary before a tool's buffers.
const BASE_BYTES: u64 = 24 << 20;

/// `resample`: memory per output point (measured 56 B at `--points 1000000`).
const RESAMPLE_BYTES_PER_POINT: u64 = 64;

/// The layout of a fiber file from its header; `None` if it cannot be read (the tool then
/// says why).
fn layout(input: &Path) -> Option<myomesh_proto::fibers::FiberLayout> {
    myomesh_proto::fibers::FiberReader::open(input).ok().map(|r| r.layout())
}

fn rewrite(quiet: bool, input: &Path, t: Transform, out: &Path, ts: Option<i64>) -> Result<()> {
    let w = transform(input, t, out, timestamp(ts))
        .with_context(|| format!("cannot rewrite {}", input.display()))?;
    if !quiet {
        println!(
            "wrote {}: {} × {} fibers × {} points ({} invalid)",
            out.display(),
            w.nx,
            w.ny,
            w.n_points,
            w.invalid
        );
    }
    Ok(())
}

fn parse_part(s: &str) -> Result<export::PartFile, String> {
    let (name, path) = s.split_once('=').ok_or_else(|| format!("{s:?}: want NAME=FILE.bin"))?;
    if name.is_empty() || name.chars().any(|c| c.is_whitespace() || c == '"') {
        return Err(format!("{s:?}: the part name must be a word"));
    }
    Ok(export::PartFile { name: name.into(), path: PathBuf::from(path) })
}

fn sample_cmd(
    quiet: bool,
    input: &Path,
    params: &SampleParams,
    parts: &[export::PartFile],
    out: &Path,
) -> Result<()> {
    let info = export::write_sampled_parts(input, params, parts, out)
        .with_context(|| format!("cannot sample {}", input.display()))?;
    if !quiet {
        if info.cells == 0 {
            println!("wrote {} ({} subdomains)", out.display(), info.subdomains);
        } else {
            println!(
                "wrote {}: {} × {} × {} nodes, {} {} hexahedra ({} not positively oriented)",
                out.display(),
                info.dims[0],
                info.dims[1],
                info.dims[2],
                info.cells,
                if params.quadratic { "quadratic" } else { "linear" },
                info.non_positive
            );
        }
    }
    Ok(())
}

fn examine_text(r: &myomesh_proto::toolbox::ExamineReport) -> String {
    let mut s = format!(
        "{}: {} bytes, header {:?} ({}), ints {:?}\n\
         {} × {} fibers × {} points: {} valid, {} invalid\n\
         bounding box {:?} .. {:?}\n\
         angle variance {:.6} rad² (mean {:.2}°, min {:.2}°, max {:.2}°), length variance {:.6}\n\
         folded quads {} of {} (non-convex {})\n",
        r.file,
        r.bytes,
        r.header_text,
        if r.version2 { "version 2" } else { "original variant" },
        r.header_ints,
        r.nx,
        r.ny,
        r.n_points,
        r.valid_fibers,
        r.invalid_fibers,
        r.bbox_min,
        r.bbox_max,
        r.angle_variance,
        r.mean_angle_deg,
        r.min_angle_deg,
        r.max_angle_deg,
        r.length_variance,
        r.folded_quads,
        r.quads,
        r.nonconvex_quads
    );
    for l in &r.levels {
        s += &format!(
            "  {} (k = {}, z = {:.4}): {} folded quads\n",
            l.name, l.index, l.z, l.folded_quads
        );
    }
    for p in &r.pictures {
        s += &format!("  wrote {p}\n");
    }
    s
}

fn parse_usize3(s: &str) -> Result<[usize; 3], String> {
    let v: Vec<usize> = s
        .split(',')
        .map(|v| v.trim().parse::<usize>().map_err(|e| format!("{v:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [a] => Ok([*a; 3]),
        [a, b, c] => Ok([*a, *b, *c]),
        _ => Err(format!("{s:?}: use N or X,Y,Z")),
    }
}
