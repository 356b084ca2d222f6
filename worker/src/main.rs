//! `myomesh-worker`: run the meshing pipeline from the command line.
//!
//! Subcommands: `run SPEC.json` (a job spec), `mesh3d` (the serial mesher with its options
//! as flags), `study` (all triangulation × domain combinations, the seed's Fig. 1.18),
//! `demo` (a generated muscle end to end) and `synth` (write a generated muscle surface).
//! The interface of `mesh3d` is stable: scripts depend on it.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use myomesh_proto::args::parse_vec3;
use myomesh_proto::spec::{
    Domain, ElementOrder, FiberAlgorithm, FiberSpec, FlowBoundary, GradientSource, Integrator,
    JobSpec, MeshSpec, MultipleLoops, Triangulation,
};
use myomesh_worker::job::{self, JobOutput};
use myomesh_worker::{prepare, study, synth};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[path = "cli/extra.rs"]
mod extra;
#[path = "cli/toolbox.rs"]
mod toolbox;
#[path = "cli/studies.rs"]
mod studies;
#[path = "cli/checks.rs"]
mod checks;
#[path = "cli/display.rs"]
mod display;
#[path = "cli/exit.rs"]
mod exit;
mod malloc;
use display::Display;

#[derive(Parser, Debug)]
#[command(
    name = "myomesh-worker",
    version,
    about = "Structured hexahedral muscle meshes from STL surfaces",
    after_help = exit::HELP
)]
struct Cli {
    /// Print nothing but errors.
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    #[command(flatten)]
    Toolbox(toolbox::ToolCommand),
    #[command(flatten)]
    Studies(studies::StudyCommand),
    /// Run a job spec (JSON); a relative surface path is relative to the spec file.
    Run {
        /// The job spec (JSON; field paths and ranges in the spec reference).
        spec: PathBuf,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Serve a myomesh server's jobs with this MPI world (rank 0 talks to the server).
    Pool(myomesh_worker::pool::PoolArgs),
    /// Serial structured 3D mesh of a muscle (Alg. 1): writes mesh.vts, mesh.bin, quality.json.
    Mesh3d {
        #[command(flatten)]
        mesh: MeshArgs,
        /// Slice triangulation: hull (Delaunay of the boundary points), cdt (constrained
        /// Delaunay with refinement) or fan (centre point).
        #[arg(long, default_value = "fan")]
        triangulation: Triangulation,
        /// Parameter domain and grid scheme: square1, square2, circle1 or circle2.
        #[arg(long, default_value = "circle2")]
        domain: Domain,
        /// Untangle and smooth every slice grid (seed 1.5.2).
        #[arg(long)]
        improve: bool,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Muscle fibers (Alg. 2): 3D mesh, Laplace potential flow, streamlines; writes
    /// NxNfibers.bin, (N-2)x(N-2)fibers.no_boundary.bin, fibers.vtp, mesh.vts, quality.json.
    Fibers {
        #[command(flatten)]
        mesh: MeshArgs,
        /// N: N×N fibers in the file with the boundary layer (odd).
        #[arg(long, default_value_t = 9)]
        fibers: usize,
        /// m: fine fibers interpolated between traced key fibers ((m+1) must divide N−1).
        #[arg(long, default_value_t = 0)]
        fine: usize,
        /// Streamline integrator: hybrid (the default of both algorithms: RK4 at --step
        /// where a step meets an element face, the surface or an end plane, error-controlled
        /// Dormand–Prince steps of several --step, at most three fiber element lengths, inside
        /// elements — tracing ~10× faster than rk4, within 0.5 % of the element length of its
        /// fibers on the biceps), rk4 (fixed step --step everywhere, the reference), euler (the seed's), or rk45 (alias adaptive: Dormand–Prince 5(4) with steps
        /// that stop at element faces; more accurate across faces than RK4 at h = 0.01, so not
        /// RK4's fibers).
        #[arg(long, value_parser = parse_integrator)]
        integrator: Option<Integrator>,
        /// Integration step in surface units (the seed: 0.01).
        #[arg(long, default_value_t = 0.01)]
        step: f64,
        /// Boundary conditions of the flow: dirichlet (p = 0/1) or neumann (balanced flux).
        #[arg(long, default_value = "dirichlet", value_parser = parse_bc)]
        bc: FlowBoundary,
        /// Refinement factor r of the Laplace mesh (every hex split r³ times).
        #[arg(long, default_value_t = 2)]
        refinement: usize,
        /// ∇p from the element's ansatz functions (solution) or a nodal gradient field (field).
        #[arg(long, default_value = "solution", value_parser = parse_gradient)]
        gradient: GradientSource,
        /// Finite elements of the flow problem: q1 or q2.
        #[arg(long, default_value = "q1", value_parser = parse_element)]
        element: ElementOrder,
        /// Fiber element length (points per fiber = length / this + 1, made odd).
        #[arg(long, default_value_t = 0.1)]
        element_length: f64,
        /// Apply the original's corner stretch to the fibers.
        #[arg(long)]
        corner_stretch: bool,
        /// Parallel: write the traced fibers as they are, without re-choosing them for even
        /// spacing over the whole length (the default evens them out, surface fibers sliding
        /// along the surface, corners fixed: biceps, ℓ = 1, 15 × 15 length / angle variance
        /// 0.0137 / 0.110 → 0.0077 / 0.089, 17 × 17 angle variance 0.179 → 0.138)
        #[arg(long)]
        no_even: bool,
        /// Do not untangle and smooth the slices of the 3D mesh.
        #[arg(long)]
        no_improve: bool,
        /// Slice triangulation of the 3D mesh (as for mesh3d).
        #[arg(long, default_value = "fan")]
        triangulation: Triangulation,
        /// Parameter domain of the 3D mesh (as for mesh3d).
        #[arg(long, default_value = "circle2")]
        domain: Domain,
        /// Fiber algorithm: serial (Alg. 2) or parallel (Alg. 3, the recursive algorithm on
        /// 8^level MPI ranks: `mpirun -n 8 myomesh-worker fibers --algorithm parallel --level 1 …`;
        /// there N is derived from --level, --elements-x and --fine and --fibers must be left out
        /// or equal it).
        #[arg(long, default_value = "serial", value_parser = parse_algorithm)]
        algorithm: FiberAlgorithm,
        /// ℓ_max of the parallel algorithm (needs 8^ℓ ranks).
        #[arg(long, default_value_t = 1)]
        level: usize,
        /// Parallel: elements per subdomain in x and y before the 2× refinement (nBPX = value + 1, odd).
        #[arg(long, default_value_t = 4)]
        elements_x: usize,
        /// Parallel: elements per subdomain in z.
        #[arg(long, default_value_t = 50)]
        elements_z: usize,
        /// Largest number of integration steps per streamline.
        #[arg(long, default_value_t = 100_000)]
        max_steps: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Mesh quality and time of all 12 triangulation × domain combinations (seed Fig. 1.18):
    /// prints the table and writes study.csv and study.svg.
    Study {
        #[command(flatten)]
        mesh: MeshArgs,
        /// Also run every combination with improvement.
        #[arg(long)]
        with_improve: bool,
        /// Time every combination this many times and report the fastest run (1 to 1000).
        #[arg(long, default_value_t = 3)]
        repeat: usize,
        /// Output directory for study.csv and study.svg.
        #[arg(long)]
        out: PathBuf,
    },
    /// Prepare a surface: remove interior triangles (4-ray rule), close the holes left, scale,
    /// translate, rotate, align the long axis with z. Writes OUT (binary STL) and OUT.json.
    Surface {
        /// Input STL (ASCII or binary).
        #[arg(long)]
        surface: PathBuf,
        /// Uniform scale factor (0.1: mm → cm), applied after the repairs.
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Translation X,Y,Z applied after scaling.
        #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
        translate: Option<[f64; 3]>,
        /// Rotation by Euler angles AX,AY,AZ in degrees (R = Rz·Ry·Rx) about the vertex centroid.
        #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
        rotate: Option<[f64; 3]>,
        /// Remove interior triangles: inside iff all four rays from the centroid hit the surface.
        #[arg(long)]
        remove_interior: bool,
        /// Close the small, planar holes left (e.g. by --remove-interior).
        #[arg(long)]
        close_holes: bool,
        /// Rotate the principal axis onto +z (recorded in OUT.json).
        #[arg(long)]
        align_z: bool,
        /// Output STL (binary).
        #[arg(long)]
        out: PathBuf,
    },
    /// Fit a tubular B-spline surface to a z-range of the surface (seed 1.3.4–1.3.5) and
    /// sample it to a closed STL the mesher can use; writes OUT and OUT.json (seam, fit error).
    Spline {
        /// The muscle surface (STL, ASCII or binary), long axis along z.
        #[arg(long)]
        surface: PathBuf,
        /// Bottom and top of the fitted part, BOTTOM:TOP in surface units.
        #[arg(long, default_value = "70:222", value_parser = parse_range, allow_hyphen_values = true)]
        z_range: (f64, f64),
        /// periodic (C² seam), triple-wrap (the seed's trick) or plain (the seed's first fit).
        #[arg(long, default_value = "periodic", value_parser = extra::parse_method)]
        method: myomesh_worker::spline::FitMethod,
        /// Rings fitted, 9 to 1000 (at least the fit's 9 control points along the muscle).
        #[arg(long, default_value_t = 12)]
        rings: usize,
        /// Points per ring, 8 to 1000 (at least the fit's 8 control points around).
        #[arg(long, default_value_t = 9)]
        points: usize,
        /// Output STL (binary); OUT.json gets the fit report. Its folder is created.
        #[arg(long)]
        out: PathBuf,
    },
    /// Render a synthetic muscle into a stack of coloured PNG slices (a phantom for `images`).
    Phantom {
        /// Synthetic shape: fusiform, elliptic, concave, tilted or grooved.
        #[arg(long, default_value = "fusiform")]
        shape: String,
        /// Number of slice images, 2 to 2000.
        #[arg(long, default_value_t = 61)]
        slices: usize,
        /// Output directory for slice_NNNN.png.
        #[arg(long)]
        out: PathBuf,
    },
    /// Surface from a stack of colour slice images (seed 1.3.2): classify, close/open, trace
    /// contours, fit the spline; writes OUT (STL) and OUT.json.
    Images {
        /// Directory of PNG slices (sorted by number).
        #[arg(long)]
        stack: PathBuf,
        /// In-plane pixel size, mm.
        #[arg(long)]
        pixel_size: f64,
        /// Distance between slices, mm.
        #[arg(long)]
        slice_thickness: f64,
        /// z of the first slice.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        z0: f64,
        /// Position X,Y (mm) of pixel (0, 0).
        #[arg(long, value_parser = parse_vec2, allow_hyphen_values = true, default_value = "0,0")]
        origin: [f64; 2],
        /// Points per contour ring for the fit, 8 to 1000.
        #[arg(long, default_value_t = 24)]
        points: usize,
        /// Build a plain tube from the contours instead of fitting a spline.
        #[arg(long)]
        no_spline: bool,
        /// Output STL (binary); OUT.json gets the report. Its folder is created.
        #[arg(long)]
        out: PathBuf,
    },
    /// Muscle belly, tendon meshes conforming to it and the fat layer all around it; writes
    /// VTK and .bin files and layers.json.
    Layers {
        /// The muscle surface (STL, ASCII or binary), long axis along z.
        #[arg(long)]
        surface: PathBuf,
        /// Bottom and top of the muscle belly, BOTTOM:TOP in surface units.
        #[arg(long, default_value = "72:220", value_parser = parse_range, allow_hyphen_values = true)]
        muscle_z: (f64, f64),
        /// Number of slices of the muscle mesh.
        #[arg(long, default_value_t = 21)]
        slices: usize,
        /// Distal tendon below the muscle, sharing its bottom slice.
        #[arg(long, value_parser = parse_range, allow_hyphen_values = true)]
        distal: Option<(f64, f64)>,
        /// Proximal tendon above the muscle, sharing its top slice.
        #[arg(long, value_parser = parse_range, allow_hyphen_values = true)]
        proximal: Option<(f64, f64)>,
        /// Two-headed end, split by the biceps' plane (reference §4.4) into two tubes.
        #[arg(long, value_parser = parse_range, allow_hyphen_values = true)]
        heads: Option<(f64, f64)>,
        /// Fat layer thickness, surface units.
        #[arg(long, default_value_t = 10.0, allow_hyphen_values = true)]
        fat_thickness: f64,
        /// Element layers through the fat.
        #[arg(long, default_value_t = 4)]
        fat_layers: usize,
        /// Slices of the muscle belly with several loops: error, or keep the largest.
        #[arg(long, default_value = "error", value_parser = parse_loops)]
        loops: MultipleLoops,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Euler vs RK4 on known streamlines, and the effect of "s"/"g" and r on fiber quality.
    FiberStudy {
        /// The muscle surface (STL, ASCII or binary), long axis along z.
        #[arg(long)]
        surface: PathBuf,
        /// Bottom and top of the fibers, BOTTOM:TOP in surface units.
        #[arg(long, default_value = "72:220", value_parser = parse_range, allow_hyphen_values = true)]
        z_range: (f64, f64),
        /// N: N×N fibers per case (odd).
        #[arg(long, default_value_t = 17)]
        fibers: usize,
        /// RK4 integration step of the fiber cases, surface units.
        #[arg(long, default_value_t = 0.1)]
        step: f64,
        /// Output directory: fiber_study.csv and one folder per case.
        #[arg(long)]
        out: PathBuf,
    },
    /// Time the pipeline's workloads and print the figures (fastest, median, slowest).
    Bench {
        /// The surface for the mesher benchmark.
        #[arg(long)]
        surface: PathBuf,
        /// The atlas export with interior triangles, for the surface-repair benchmark
        /// (e.g. left_biceps_brachii.stl); compared with --surface.
        #[arg(long)]
        atlas: Option<PathBuf>,
        /// Also print the Laplace solver's scaling table (10⁴ … 10⁶ unknowns, a few seconds).
        #[arg(long)]
        laplace: bool,
        /// Runs per workload (1 to 1000).
        #[arg(long, default_value_t = 10)]
        repeat: usize,
        /// Also time the serial fiber job with N × N fibers on z 72…220 (the hybrid integrator,
        /// the default, --repeat times; the reference RK4 at h = 0.01 and rk45 once each) and
        /// compare each integrator's fibers (and RK4's at h/4) with RK4's at h = 0.01.
        #[arg(long, value_name = "N")]
        fibers: Option<usize>,
        /// Also time the parallel algorithm at these levels ℓ (e.g. 1,2), on z 72…220: the
        /// user's `mpirun --oversubscribe -n 8^ℓ … fibers --algorithm parallel` command, whole
        /// job and per level and stage, --repeat times.
        #[arg(long, value_name = "LEVELS", value_delimiter = ',')]
        parallel: Vec<usize>,
    },
    /// Generate a muscle surface, mesh it and print where the results are.
    Demo {
        /// Synthetic shape: fusiform, elliptic, concave, tilted or grooved.
        #[arg(long, default_value = "grooved")]
        shape: String,
        /// Output directory.
        #[arg(long, default_value = "results/demo")]
        out: PathBuf,
    },
    /// Write a generated muscle surface as binary STL.
    Synth {
        /// fusiform, elliptic, concave, tilted, grooved, or one of the hard shapes kidney,
        /// deep-groove, bent, waisted, twisted.
        #[arg(long, default_value = "fusiform")]
        shape: String,
        /// Points around each ring of the generated surface.
        #[arg(long, default_value_t = 96)]
        around: usize,
        /// Rings along the muscle.
        #[arg(long, default_value_t = 120)]
        along: usize,
        /// Output STL (binary). Its folder is created.
        #[arg(long)]
        out: PathBuf,
    },
}

/// Options shared by the meshing commands.
#[derive(Args, Debug)]
struct MeshArgs {
    /// The muscle surface (STL, ASCII or binary), long axis along z.
    #[arg(long)]
    surface: PathBuf,
    /// Bottom and top of the meshed part, BOTTOM:TOP in surface units (after scaling).
    #[arg(long, default_value = "40:260", value_parser = parse_range, allow_hyphen_values = true)]
    z_range: (f64, f64),
    /// Number of slices (node layers along z).
    #[arg(long, default_value_t = 43)]
    slices: usize,
    /// Equidistant boundary points per ring.
    #[arg(long, default_value_t = 40)]
    points_per_ring: usize,
    /// Grid nodes per direction in every slice.
    #[arg(long, default_value_t = 11)]
    grid: usize,
    /// x of the plane that fixes the first ring's start point (default: searched for the
    /// start that suits all slices best).
    #[arg(long, allow_hyphen_values = true)]
    start_x: Option<f64>,
    /// Slices with several loops: error, or keep the largest.
    #[arg(long, default_value = "error", value_parser = parse_loops)]
    loops: MultipleLoops,
    /// Scale factor applied to the surface first (0.1: mm → cm).
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    scale: f64,
    /// Translation X,Y,Z applied after scaling.
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    translate: Option<[f64; 3]>,
    /// Drop zero-area triangles instead of rejecting the STL.
    #[arg(long)]
    drop_degenerate: bool,
    /// Seed of the untangling step's random deflections.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Keep the seed's untouched pull-back of the parameter grid: no default untangling of
    /// invalid or nearly flat quads (for comparisons with the original; may leave inverted
    /// elements, which quality.json then warns about).
    #[arg(long)]
    no_untangle: bool,
    /// Unix time for the .bin header (default: SOURCE_DATE_EPOCH or now).
    #[arg(long)]
    timestamp: Option<i64>,
    /// Mesh a periodic B-spline fit of the surface instead of the surface itself, with
    /// RINGS×POINTS data points (e.g. 20x12; the seed's fit is 12x9), fitted over the z-range
    /// extended by 2 units at each end (so the z-range must end 2 units inside the surface) — as
    /// the original's pipeline does before its parallel runs (process_meshes_biceps.sh step 6). Smooth cross-sections give more even fibers;
    /// the fit deviates from the surface (its report says by how much: `spline` command).
    #[arg(long, value_parser = parse_spline)]
    spline: Option<(usize, usize)>,
}

/// `RINGSxPOINTS` of `--spline`, each within the fit's limits.
fn parse_spline(s: &str) -> Result<(usize, usize), String> {
    use myomesh_proto::spec::limits::{SPLINE_POINTS, SPLINE_RINGS};
    let (r, p) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("{s:?}: expected RINGSxPOINTS, e.g. 20x12"))?;
    let num = |v: &str, what: &str, (lo, hi): (usize, usize)| {
        v.trim()
            .parse::<usize>()
            .ok()
            .filter(|n| (lo..=hi).contains(n))
            .ok_or_else(|| format!("{s:?}: {what} must be a whole number from {lo} to {hi}"))
    };
    Ok((num(r, "RINGS", SPLINE_RINGS)?, num(p, "POINTS", SPLINE_POINTS)?))
}

/// `BOTTOM:TOP` as the pipeline's `(bottom, top)`.
fn parse_range(s: &str) -> Result<(f64, f64), String> {
    myomesh_proto::args::parse_range(s).map(|[a, b]| (a, b))
}

fn parse_algorithm(s: &str) -> Result<FiberAlgorithm, String> {
    match s {
        "serial" => Ok(FiberAlgorithm::Serial),
        "parallel" => Ok(FiberAlgorithm::Parallel),
        _ => Err(format!("{s:?}: use serial or parallel")),
    }
}

/// `fibers --algorithm parallel`: the MPI world (one rank without mpirun), the job collective
/// on all ranks; rank 0 prints the summary.
fn parallel_fibers(quiet: bool, spec: &mut JobSpec, out: &Path, display: &Display) -> Result<()> {
    parallel_fibers_in(quiet, spec, Path::new("."), out, display)
}

/// Runs a parallel fiber job on the MPI world (one rank without `mpirun`); `base` resolves a
/// relative surface path.
fn parallel_fibers_in(
    quiet: bool,
    spec: &mut JobSpec,
    base: &Path,
    out: &Path,
    display: &Display,
) -> Result<()> {
    use myomesh_worker::comm::{self, Comm};
    if let Some(f) = spec.fibers.as_mut() {
        f.fibers = f.fibers_with_boundary();
    }
    spec.validate()?;
    let world = comm::world();
    let single = comm::SingleRank;
    let comm: &dyn Comm = world.as_deref().unwrap_or(&single);
    let files = job::run_job(spec, base, out, display, comm)?;
    if comm.rank() == 0 && !quiet {
        for f in &files {
            println!("wrote {}", f.display());
        }
    }
    Ok(())
}

fn parse_integrator(s: &str) -> Result<Integrator, String> {
    match s {
        "euler" => Ok(Integrator::Euler),
        "rk4" => Ok(Integrator::Rk4),
        "rk45" | "adaptive" => Ok(Integrator::Rk45),
        "hybrid" => Ok(Integrator::Hybrid),
        _ => Err(format!("{s:?}: use hybrid, rk4, euler or rk45 (adaptive)")),
    }
}

fn parse_bc(s: &str) -> Result<FlowBoundary, String> {
    match s {
        "dirichlet" => Ok(FlowBoundary::Dirichlet),
        "neumann" => Ok(FlowBoundary::Neumann),
        _ => Err(format!("{s:?}: use dirichlet or neumann")),
    }
}

fn parse_gradient(s: &str) -> Result<GradientSource, String> {
    match s {
        "solution" | "s" => Ok(GradientSource::Solution),
        "field" | "g" => Ok(GradientSource::Field),
        _ => Err(format!("{s:?}: use solution or field")),
    }
}

fn parse_element(s: &str) -> Result<ElementOrder, String> {
    match s {
        "q1" => Ok(ElementOrder::Q1),
        "q2" => Ok(ElementOrder::Q2),
        _ => Err(format!("{s:?}: use q1 or q2")),
    }
}

fn parse_vec2(s: &str) -> Result<[f64; 2], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|_| format!("{x:?} in {s:?} is not a number")))
        .collect::<Result<_, _>>()?;
    v.try_into().map_err(|_| format!("{s:?}: expected X,Y"))
}

fn parse_loops(s: &str) -> Result<MultipleLoops, String> {
    match s {
        "error" => Ok(MultipleLoops::Error),
        "largest" => Ok(MultipleLoops::Largest),
        _ => Err(format!("{s:?}: use error or largest")),
    }
}

impl MeshArgs {
    fn spec(&self, triangulation: Triangulation, domain: Domain, improve: bool) -> JobSpec {
        let mut spec = JobSpec::new(self.surface.to_string_lossy());
        spec.surface_options.scale = self.scale;
        spec.surface_options.translate = self.translate.unwrap_or([0.0; 3]);
        spec.surface_options.drop_degenerate = self.drop_degenerate;
        spec.mesh = MeshSpec {
            z_range: [self.z_range.0, self.z_range.1],
            slices: self.slices,
            points_per_ring: self.points_per_ring,
            grid: self.grid,
            triangulation,
            domain,
            improve,
            untangle: !self.no_untangle,
            start_x: self.start_x,
            multiple_loops: self.loops,
            seed: self.seed,
        };
        spec.output.timestamp = self.timestamp;
        spec.spline = self.spline.map(|(rings, points)| myomesh_proto::spec::SplineSpec {
            z_range: [self.z_range.0 - 2.0, self.z_range.1 + 2.0],
            rings,
            points,
            ..Default::default()
        });
        spec
    }
}

fn main() -> ExitCode {
    malloc::tune();
    use clap::{CommandFactory, FromArgMatches};
    // Numbers may be negative everywhere (`--step -1` is refused by the validator with a
    // message, not by the parser as an unknown flag).
    let command = Cli::command().mut_subcommands(|c| c.allow_negative_numbers(true));
    let matches = command.clone().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let name = matches.subcommand_name().unwrap_or("").to_string();
    let out = matches
        .subcommand()
        .and_then(|(_, m)| m.try_get_one::<PathBuf>("out").ok().flatten().cloned());
    let names =
        if name == "run" { exit::Names::spec() } else { exit::Names::command(&command, &name) };
    exit::install_panic_hook();
    checks::QUIET.store(cli.quiet, std::sync::atomic::Ordering::Relaxed);
    display::HEARTBEAT_ON.store(name != "pool", std::sync::atomic::Ordering::Relaxed);
    let snapshot = out.as_deref().map(|o| checks::Snapshot::take(&name, o));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        if let Some(o) = &out {
            checks::out_path(&name, o)?;
        }
        run(&cli)
    }));
    let code = match result {
        Ok(Ok(())) => return exit::Code::Ok.into(),
        Ok(Err(e)) => {
            eprintln!("error: {}", exit::render(&e, &names));
            exit::classify(&e)
        }
        // The panic hook printed the message.
        Err(_) => exit::Code::Internal,
    };
    if code != exit::Code::Partial {
        if let Some(s) = &snapshot {
            let removed = s.clean_up(&name);
            if !removed.is_empty() && !cli.quiet {
                eprintln!("removed the {} partial output file(s) of the failed run", removed.len());
            }
        }
    }
    code.into()
}

fn run(cli: &Cli) -> Result<()> {
    let display = Display::new(cli.quiet);
    match &cli.command {
        Command::Run { spec, out } => {
            let text = std::fs::read_to_string(spec)
                .map_err(|e| exit::input(format!("cannot read {}: {e}", spec.display())))?;
            let job = JobSpec::from_json(&text).map_err(|e| {
                exit::input(format!("{} is not a valid job spec: {e}", spec.display()))
            })?;
            let base = spec.parent().unwrap_or(Path::new("."));
            checks::job(&job, base, Some(out))?;
            let parallel =
                job.fibers.as_ref().is_some_and(|f| f.algorithm == FiberAlgorithm::Parallel);
            if parallel {
                // The same collective dispatcher the pool calls: under `mpirun -n 8^ℓ`.
                let mut job = job;
                parallel_fibers_in(cli.quiet, &mut job, base, out, &display)?;
            } else if job.fibers.is_some() {
                let output = job::run_fibers(&job, base, out, &display)?;
                summarize_fibers(cli.quiet, &output);
            } else {
                let output = job::run(&job, base, out, &display)?;
                summarize(cli.quiet, &output);
            }
        }
        Command::Pool(args) => myomesh_worker::pool::run(args)?,
        Command::Mesh3d { mesh, triangulation, domain, improve, out } => {
            let spec = mesh.spec(*triangulation, *domain, *improve);
            checks::job(&spec, Path::new("."), Some(out))?;
            let output = job::run(&spec, Path::new("."), out, &display)?;
            summarize(cli.quiet, &output);
        }
        Command::Fibers {
            mesh,
            fibers,
            fine,
            integrator,
            step,
            bc,
            refinement,
            gradient,
            element,
            element_length,
            corner_stretch,
            no_even,
            no_improve,
            triangulation,
            domain,
            algorithm,
            level,
            elements_x,
            elements_z,
            max_steps,
            out,
        } => {
            let mut spec = mesh.spec(*triangulation, *domain, !*no_improve);
            spec.fibers = Some(FiberSpec {
                z_range: [mesh.z_range.0, mesh.z_range.1],
                fibers: *fibers,
                fine: *fine,
                // The spec's default for both algorithms, so a job submitted to the service
                // traces as the CLI does.
                integrator: integrator.unwrap_or_default(),
                step: *step,
                boundary: *bc,
                refinement: *refinement,
                gradient: *gradient,
                element: *element,
                element_length: *element_length,
                corner_stretch: *corner_stretch,
                even_spacing: !*no_even,
                algorithm: *algorithm,
                level: *level,
                elements_x: *elements_x,
                elements_z: *elements_z,
                improve_mesh: !*no_improve,
                max_steps: *max_steps,
            });
            checks::job(&spec, Path::new("."), Some(out))?;
            if *algorithm == FiberAlgorithm::Parallel {
                parallel_fibers(cli.quiet, &mut spec, out, &display)?;
                return Ok(());
            }
            let output = job::run_fibers(&spec, Path::new("."), out, &display)?;
            summarize_fibers(cli.quiet, &output);
        }
        Command::Study { mesh, with_improve, repeat, out } => {
            checks::repeat(*repeat)?;
            let base = mesh.spec(Triangulation::Fan, Domain::Circle2, false);
            checks::job(&base, Path::new("."), Some(out))?;
            let rows = study::run(&base, *with_improve, *repeat, &|line| {
                if !cli.quiet {
                    eprintln!("{line}");
                }
            })?;
            std::fs::create_dir_all(out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            let csv = out.join("study.csv");
            let svg = out.join("study.svg");
            myomesh_proto::atomic::write_file(&csv, study::csv(&rows).as_bytes())?;
            myomesh_proto::atomic::write_file(&svg, study::svg(&rows).as_bytes())?;
            println!("{}", study::table(&rows));
            println!("wrote {} and {}", csv.display(), svg.display());
            let failed = rows.iter().filter(|r| r.error.is_some()).count();
            if failed > 0 {
                return Err(exit::partial(format!(
                    "{failed} of {} combinations failed (see the table)",
                    rows.len()
                )));
            }
        }
        Command::Surface {
            surface,
            scale,
            translate,
            rotate,
            remove_interior,
            close_holes,
            align_z,
            out,
        } => {
            // The same validator as run/mesh3d for the same values.
            let mut spec = JobSpec::new(surface.to_string_lossy());
            spec.surface_options.scale = *scale;
            spec.surface_options.translate = translate.unwrap_or([0.0; 3]);
            spec.surface_options.rotate = *rotate;
            spec.validate()?;
            checks::surface(surface, out)?;
            let params = prepare::PrepareParams {
                scale: *scale,
                translate: translate.unwrap_or([0.0; 3]),
                rotate: rotate.map(|degrees| prepare::Rotation::Euler { degrees, center: None }),
                remove_interior: *remove_interior,
                close_holes: *close_holes,
                align_z: *align_z,
                ..prepare::PrepareParams::default()
            };
            prepare_surface(cli.quiet, surface, &params, out)?;
        }
        Command::Spline { surface, z_range, method, rings, points, out } => {
            extra::spline_cmd(cli.quiet, surface, *z_range, *method, *rings, *points, out)?
        }
        Command::Phantom { shape, slices, out } => {
            extra::phantom_cmd(cli.quiet, shape, *slices, out)?
        }
        Command::Images {
            stack,
            pixel_size,
            slice_thickness,
            z0,
            origin,
            points,
            no_spline,
            out,
        } => extra::images_cmd(
            cli.quiet,
            stack,
            *pixel_size,
            *slice_thickness,
            *z0,
            *origin,
            *points,
            *no_spline,
            out,
        )?,
        Command::Layers {
            surface,
            muscle_z,
            slices,
            distal,
            proximal,
            heads,
            fat_thickness,
            fat_layers,
            loops,
            out,
        } => extra::layers_cmd(
            cli.quiet,
            &extra::LayersArgs {
                surface: surface.clone(),
                muscle_z: *muscle_z,
                slices: *slices,
                distal: *distal,
                proximal: *proximal,
                heads: *heads,
                fat_thickness: *fat_thickness,
                fat_layers: *fat_layers,
                loops: *loops,
                out: out.clone(),
            },
            &display,
        )?,
        Command::FiberStudy { surface, z_range, fibers, step, out } => {
            extra::fiber_study(surface, *z_range, *fibers, *step, out)?
        }
        Command::Bench { surface, atlas, laplace, repeat, fibers, parallel } => {
            checks::repeat(*repeat)?;
            if let Some(l) = parallel.iter().find(|&&l| l > 3) {
                return Err(exit::input(format!(
                    "--parallel {l}: levels 0…3 (level ℓ runs on 8^ℓ ranks)"
                )));
            }
            let spec = JobSpec::new(surface.to_string_lossy());
            checks::job(&spec, Path::new("."), None)?;
            if let Some(n) = fibers {
                // The fiber workload's own validator and guard (`bench --fibers 4097` aborted).
                let mut f = spec.clone();
                f.fibers = Some(FiberSpec { fibers: *n, ..FiberSpec::default() });
                checks::job(&f, Path::new("."), None)?;
            }
            job::load_surface(&spec, Path::new("."))?;
            let mut rows = myomesh_worker::bench::mesher(&spec, *repeat);
            if let Some(a) = atlas {
                rows.extend(myomesh_worker::bench::surface_repair(a, Some(surface), *repeat));
            }
            if let Some(n) = fibers {
                rows.extend(myomesh_worker::bench::fibers(&spec, *n, *repeat));
            }
            if !parallel.is_empty() {
                let z = myomesh_proto::spec::FiberSpec::default().z_range;
                rows.extend(myomesh_worker::bench::parallel(
                    surface,
                    (z[0], z[1]),
                    parallel,
                    *repeat,
                ));
            }
            println!("{}", myomesh_worker::bench::table(&rows));
            if *laplace {
                println!(
                    "Laplace, Q1, Dirichlet 0/1 on a distorted box, multigrid-preconditioned CG (rel. tol 1e-10):"
                );
                println!(
                    "{:>12} {:>11} {:>10} {:>14}",
                    "unknowns", "iterations", "seconds", "µs/unknown"
                );
                for (n, it, t) in myomesh_worker::laplace::scaling_table(&[20, 32, 48, 64, 96]) {
                    println!("{n:>12} {it:>11} {t:>10.3} {:>14.2}", t * 1e6 / n as f64);
                }
            }
            let failed = rows.iter().filter(|r| r.note.starts_with("failed")).count();
            if failed > 0 {
                return Err(exit::partial(format!(
                    "{failed} of {} benchmarks failed (see the table)",
                    rows.len()
                )));
            }
        }
        Command::Toolbox(t) => toolbox::run(cli.quiet, t)?,
        Command::Studies(s) => studies::run(cli.quiet, s)?,
        Command::Demo { shape, out } => demo(cli.quiet, shape, out, &display)?,
        Command::Synth { shape, around, along, out } => {
            let s = synth::MuscleShape::named(shape).ok_or_else(|| {
                exit::input(format!(
                    "--shape {shape}: unknown; use {}",
                    synth::ALL_NAMES.join(", ")
                ))
            })?;
            checks::synth(*around, *along, out)?;
            let tris = s.triangles(synth::Resolution { around: *around, along: *along });
            myomesh_proto::stl::write_stl_file(out, &tris, myomesh_proto::stl::StlFormat::Binary)
                .with_context(|| format!("cannot write {}", out.display()))?;
            println!("wrote {} ({} triangles)", out.display(), tris.len());
        }
    }
    Ok(())
}

fn prepare_surface(
    quiet: bool,
    input: &Path,
    params: &prepare::PrepareParams,
    out: &Path,
) -> Result<()> {
    let start = Instant::now();
    let stl = myomesh_proto::stl::read_stl_file(input, Default::default())?;
    let surface = myomesh_worker::surface::from_triangles(&stl.triangles, &Default::default())?;
    let (result, report) = prepare::prepare(&surface, params)?;
    let triangles = result.to_triangles();
    myomesh_proto::stl::write_stl_file(out, &triangles, myomesh_proto::stl::StlFormat::Binary)
        .with_context(|| format!("cannot write {}", out.display()))?;
    let holes = report.holes.as_ref();
    let summary = myomesh_proto::quality::SurfaceReport {
        input_triangles: stl.triangles.len(),
        output_triangles: triangles.len(),
        removed_interior_triangles: report.removed_triangles,
        holes_closed: holes.map_or(0, |h| h.holes.iter().filter(|x| x.triangles_added > 0).count()),
        triangles_added: holes.map_or(0, |h| h.holes.iter().map(|x| x.triangles_added).sum()),
        closed: report.after.closed && report.after.consistently_oriented,
        euler_characteristic: report.after.euler_characteristic,
        volume: result.signed_volume(),
        linear: report.transform.linear,
        translation: report.transform.translation,
        seconds: start.elapsed().as_secs_f64(),
    };
    let json = out.with_file_name(format!(
        "{}.json",
        out.file_name().map_or("surface".into(), |n| n.to_string_lossy())
    ));
    myomesh_proto::atomic::write_file(&json, summary.to_json().as_bytes())?;
    if !quiet {
        println!(
            "{} → {} triangles: removed {} interior, closed {} holes with {} triangles; {}, χ = {}, volume {:.1}; {:.3} s",
            summary.input_triangles,
            summary.output_triangles,
            summary.removed_interior_triangles,
            summary.holes_closed,
            summary.triangles_added,
            if summary.closed { "closed 2-manifold" } else { "NOT closed" },
            summary.euler_characteristic,
            summary.volume,
            summary.seconds
        );
        println!("wrote {} and {}", out.display(), json.display());
    }
    if !report.after.closed {
        eprintln!(
            "warning: the result is not closed ({} boundary edges, {} non-manifold edges)",
            report.after.boundary_edges, report.after.nonmanifold_edges
        );
    }
    Ok(())
}

fn summarize_fibers(quiet: bool, output: &job::FiberJobOutput) {
    let r = &output.report;
    for w in &r.warnings {
        eprintln!("warning: {w}");
    }
    if quiet {
        return;
    }
    let q = &r.with_boundary;
    println!(
        "{} fibers ({} valid) × {} points: length variance {:.5}, angle variance {:.5} rad²; traced {}, \
         reached both ends {}, completed {}, repaired {}; Laplace {} unknowns in {} iterations; {:.2} s",
        q.total_fibers,
        q.valid_fibers,
        q.points_per_fiber,
        q.length_variance,
        q.angle_variance,
        r.traced,
        r.reached_both_ends,
        r.completed,
        r.repaired,
        r.laplace_unknowns,
        r.laplace_iterations,
        r.seconds
    );
    for f in &output.files {
        println!("wrote {}", f.display());
    }
}

fn summarize(quiet: bool, output: &JobOutput) {
    let r = &output.report;
    for w in &r.warnings {
        eprintln!("warning: {w}");
    }
    if quiet {
        return;
    }
    let q = &r.quality;
    println!(
        "mesh {}×{}×{} nodes: rel. edge length std {:.4}, length variance {:.4}, angle variance {:.4} rad², \
         min scaled Jacobian {:.3}, {} inverted, {:.3} s",
        r.nodes[0],
        r.nodes[1],
        r.nodes[2],
        q.rel_length_std,
        q.length_variance,
        q.angle_variance,
        q.min_scaled_jacobian,
        q.inverted_elements,
        r.seconds
    );
    for f in &output.files {
        println!("wrote {}", f.display());
    }
}

fn demo(quiet: bool, shape: &str, out: &Path, display: &Display) -> Result<()> {
    let s = synth::MuscleShape::named(shape).ok_or_else(|| {
        exit::input(format!("--shape {shape}: unknown; use {}", synth::PRESET_NAMES.join(", ")))
    })?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let stl = out.join("muscle.stl");
    let tris = s.triangles(synth::Resolution { around: 96, along: 120 });
    myomesh_proto::stl::write_stl_file(&stl, &tris, myomesh_proto::stl::StlFormat::Binary)
        .with_context(|| format!("cannot write {}", stl.display()))?;
    let mut spec = JobSpec::new(stl.to_string_lossy());
    // The belly, clear of the caps: 5 % of the length off each end.
    spec.mesh.z_range = [0.05 * s.length, 0.95 * s.length];
    spec.mesh.improve = true;
    checks::job(&spec, Path::new("."), Some(out))?;
    let output = job::run(&spec, Path::new("."), out, display)?;
    if !quiet {
        println!("generated {shape} muscle surface: {}", stl.display());
    }
    summarize(quiet, &output);
    if !quiet {
        println!("results are in {}", out.display());
    }
    Ok(())
}
