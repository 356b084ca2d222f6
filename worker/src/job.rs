//! A whole job from files to files: read the surface a [`JobSpec`] names, mesh it, write the
//! results into an output directory. The CLI's `run` and `mesh3d` commands are thin wrappers.

use crate::geom::Vector3;
use crate::output;
use crate::pipeline::{self, MeshError, MeshParams, MeshResult, StageTimer};
use crate::progress::{Progress, Stage};
use crate::surface::{self, Surface, SurfaceParams};
use myomesh_proto::quality::MeshReport;
use myomesh_proto::spec::JobSpec;
use myomesh_proto::stl::{self, ReadOptions};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Why a job failed, by who has to act: the user (bad input) or the operator (the system).
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error(transparent)]
    Spec(#[from] myomesh_proto::spec::SpecError),
    #[error(transparent)]
    Stl(#[from] stl::StlError),
    #[error(transparent)]
    Surface(#[from] surface::SurfaceError),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error(transparent)]
    Fibers(#[from] crate::fiber_pipeline::FiberError),
    #[error("cannot write {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
}

impl JobError {
    /// Whether the job failed because of its input (as opposed to the machine).
    pub fn is_user_error(&self) -> bool {
        !matches!(self, JobError::Write { .. })
            && !matches!(self, JobError::Stl(stl::StlError::Io { .. }))
    }
}

/// What a finished job produced.
#[derive(Debug)]
pub struct JobOutput {
    pub result: MeshResult,
    pub report: MeshReport,
    /// Files written, in order.
    pub files: Vec<PathBuf>,
}

/// Reads and prepares the spec's surface; `base` resolves a relative path.
pub fn load_surface(spec: &JobSpec, base: &Path) -> Result<(Surface, Vec<String>), JobError> {
    let path = base.join(&spec.surface);
    let opts = ReadOptions { drop_degenerate: spec.surface_options.drop_degenerate };
    let mesh = stl::read_stl_file(&path, opts)?;
    let t = spec.surface_options.translate;
    let params = SurfaceParams {
        scale: spec.surface_options.scale,
        translate: Vector3::new(t[0], t[1], t[2]),
        ..SurfaceParams::default()
    };
    let surface = surface::from_triangles(&mesh.triangles, &params)?;
    let mut warnings = Vec::new();
    if mesh.dropped_degenerate > 0 {
        warnings.push(format!("dropped {} zero-area triangles", mesh.dropped_degenerate));
    }
    let topo = surface.topology();
    if !topo.closed {
        warnings.push(format!(
            "the surface is not a closed 2-manifold ({} boundary edges, {} edges used 3+ times); \
             slices through those places will fail",
            topo.boundary_edges, topo.nonmanifold_edges
        ));
    }
    Ok((surface, warnings))
}

/// Runs the job: surface → mesh → `mesh.vts`, `mesh.bin`, `quality.json` in `out`.
pub fn run(
    spec: &JobSpec,
    base: &Path,
    out: &Path,
    progress: &dyn Progress,
) -> Result<JobOutput, JobError> {
    let start = Instant::now();
    spec.validate()?;
    progress.report(Stage::Surface, 0, 1);
    let mut timer = StageTimer::new();
    let (surface, mut warnings) = load_surface(spec, base)?;
    timer.lap("surface");
    progress.report(Stage::Surface, 1, 1);
    let result = pipeline::mesh3d(&surface, &spec.mesh, &MeshParams::default(), progress)?;
    timer.laps.extend(result.stage_seconds.iter().cloned());
    warnings.extend(result.warnings.iter().cloned());
    std::fs::create_dir_all(out)
        .map_err(|source| JobError::Write { path: out.to_path_buf(), source })?;
    progress.report(Stage::Output, 0, 3);
    let t_out = Instant::now();
    let write =
        |name: &str, f: &dyn Fn(&Path) -> std::io::Result<()>| -> Result<PathBuf, JobError> {
            let path = out.join(name);
            f(&path).map_err(|source| JobError::Write { path: path.clone(), source })?;
            Ok(path)
        };
    let mut files = Vec::new();
    if spec.output.vtk {
        files.push(write("mesh.vts", &|p| output::write_vts(p, &result.mesh, &result.elements))?);
    }
    let ts = output::timestamp(spec.output.timestamp);
    files.push(write("mesh.bin", &|p| output::write_mesh_bin(p, &result.mesh, ts))?);
    timer.laps.push(("output".to_string(), t_out.elapsed().as_secs_f64()));
    let [ex, ey, ez] = result.mesh.elements();
    let mut report = MeshReport {
        quality: result.quality.clone(),
        seconds: 0.0,
        stage_seconds: timer.laps,
        nodes: [result.mesh.nx, result.mesh.ny, result.mesh.nz],
        elements: [ex, ey, ez],
        untangled_nodes: result.untangle_moves,
        rejected_smoothing_moves: result.rejected_smoothing_moves,
        projected_grid_points: result.projected_grid_points,
        warnings,
    };
    report.seconds = start.elapsed().as_secs_f64();
    files.push(write("quality.json", &|p| output::write_report(p, &report))?);
    progress.report(Stage::Output, 3, 3);
    Ok(JobOutput { result, report, files })
}

/// What a finished fiber job produced.
#[derive(Debug)]
pub struct FiberJobOutput {
    pub result: crate::fiber_pipeline::FiberResult,
    pub report: myomesh_proto::quality::FiberReport,
    pub files: Vec<PathBuf>,
}

/// Runs a fiber job (`spec.fibers` must be set): the 3D mesh on the fibers' z-range, Alg. 2,
/// and the files `{N}x{N}fibers.bin`, `{N−2}x{N−2}fibers.no_boundary.bin`, `fibers.vtp`,
/// `mesh.vts`, `quality.json` in `out`.
pub fn run_fibers(
    spec: &JobSpec,
    base: &Path,
    out: &Path,
    progress: &dyn Progress,
) -> Result<FiberJobOutput, JobError> {
    use crate::fibers;
    use myomesh_proto::quality::{FiberFileQuality, FiberReport};
    let start = Instant::now();
    spec.validate()?;
    let fspec = spec.fibers.clone().unwrap_or_default();
    let (surface, mut warnings) = load_surface(spec, base)?;
    let t_surface = start.elapsed().as_secs_f64();
    let r = crate::fiber_pipeline::fibers3d(&surface, &spec.mesh, &fspec, progress)?;
    std::fs::create_dir_all(out)
        .map_err(|source| JobError::Write { path: out.to_path_buf(), source })?;
    let t_out = Instant::now();
    let ts = output::timestamp(spec.output.timestamp);
    let (with_name, without_name) = fibers::file_names("", r.with_boundary.nx);
    let write =
        |name: &str, f: &dyn Fn(&Path) -> std::io::Result<()>| -> Result<PathBuf, JobError> {
            let path = out.join(name);
            f(&path).map_err(|source| JobError::Write { path: path.clone(), source })?;
            Ok(path)
        };
    let mut files = vec![
        write(&with_name, &|p| output::write_fibers_bin(p, &r.with_boundary, ts))?,
        write(&without_name, &|p| output::write_fibers_bin(p, &r.no_boundary, ts))?,
    ];
    // Termination codes per written fiber: key fibers carry theirs, interpolated ones −1.
    let s = fspec.fine + 1;
    let key_n = (r.with_boundary.nx - 1) / s + 1;
    let codes: Vec<(i32, i32)> = (0..r.with_boundary.nx * r.with_boundary.ny)
        .map(|f| {
            let (i, j) = (f % r.with_boundary.nx, f / r.with_boundary.nx);
            let surface_fiber =
                i == 0 || j == 0 || i + 1 == r.with_boundary.nx || j + 1 == r.with_boundary.ny;
            if surface_fiber || i % s != 0 || j % s != 0 {
                return (-1, -1);
            }
            let (d, u) = r.terminations[(j / s) * key_n + i / s];
            (output::termination_code(d), output::termination_code(u))
        })
        .collect();
    if spec.output.vtk {
        files
            .push(write("fibers.vtp", &|p| output::write_fibers_vtp(p, &r.with_boundary, &codes))?);
        files.push(write("mesh.vts", &|p| output::write_vts(p, &r.mesh.mesh, &r.mesh.elements))?);
    }
    let quality = |g: &fibers::FiberGrid, file: &str| {
        let q = fibers::quality(g);
        FiberFileQuality {
            file: file.to_string(),
            total_fibers: q.total_fibers,
            valid_fibers: q.valid_fibers,
            points_per_fiber: g.n_points,
            length_variance: q.length_variance,
            angle_variance: q.angle_variance,
        }
    };
    warnings.extend(r.mesh.warnings.iter().cloned());
    let mut stage_seconds = vec![("surface".to_string(), t_surface)];
    stage_seconds.extend(r.stage_seconds.iter().cloned());
    stage_seconds.push(("output".to_string(), t_out.elapsed().as_secs_f64()));
    let mut report = FiberReport {
        with_boundary: quality(&r.with_boundary, &with_name),
        no_boundary: quality(&r.no_boundary, &without_name),
        min_scaled_jacobian: r.mesh.quality.min_scaled_jacobian,
        inverted_elements: r.mesh.quality.inverted_elements,
        traced: r.traced,
        reached_both_ends: r.reached_both_ends,
        completed: r.completed,
        repaired: r.repaired,
        clamped_points: r.clamped,
        global_searches: r.global_searches,
        laplace_unknowns: r.potential_info.unknowns,
        laplace_iterations: r.potential_info.iterations,
        laplace_residual: r.potential_info.residual,
        seconds: 0.0,
        stage_seconds,
        warnings,
    };
    report.seconds = start.elapsed().as_secs_f64();
    files.push(write("quality.json", &|p| {
        myomesh_proto::atomic::write_file(p, report.to_json().as_bytes())
    })?);
    Ok(FiberJobOutput { result: r, report, files })
}
