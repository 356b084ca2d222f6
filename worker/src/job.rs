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
