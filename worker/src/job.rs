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
    #[error("surface preparation: {0}")]
    Prepare(#[from] crate::prepare::PrepareError),
    #[error("spline fit: {0}")]
    Spline(#[from] crate::spline::SplineError),
    #[error("layers: {0}")]
    Layers(#[from] crate::layers::LayerError),
    #[error(
        "layers: {name} z-range [{bottom}, {top}] reaches into the muscle's [{}, {}]; a tendon may \
         only touch one of its end planes",
        muscle[0], muscle[1]
    )]
    TendonOverlap { name: &'static str, bottom: f64, top: f64, muscle: [f64; 2] },
    #[error("cannot write {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error(
        "the parallel algorithm at level {level} needs {needed} MPI ranks (8^level), this world \
         has {available}; run with mpirun -n {needed} or lower --level"
    )]
    TooFewRanks { needed: usize, available: usize, level: usize },
    /// A collective job failed on one or more ranks (every rank returns the same list).
    #[error(transparent)]
    Ranks(#[from] RankErrors),
}

impl JobError {
    /// Whether the job failed because of its input (as opposed to the machine).
    pub fn is_user_error(&self) -> bool {
        match self {
            JobError::Ranks(RankErrors(list)) => list.iter().all(|f| f.user),
            _ => {
                !matches!(self, JobError::Write { .. })
                    && !matches!(self, JobError::Stl(stl::StlError::Io { .. }))
            }
        }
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

/// Reads and prepares the spec's surface; `base` resolves a relative path. Preparation
/// (reference order: interior removal, hole closing, scale, translate, rotate, z alignment)
/// and the optional spline fit are applied; warnings say what was done.
pub fn load_surface(spec: &JobSpec, base: &Path) -> Result<(Surface, Vec<String>), JobError> {
    let path = base.join(&spec.surface);
    let o = &spec.surface_options;
    let opts = ReadOptions { drop_degenerate: o.drop_degenerate };
    let mesh = stl::read_stl_file(&path, opts)?;
    let mut warnings = Vec::new();
    if mesh.dropped_degenerate > 0 {
        warnings.push(format!("dropped {} zero-area triangles", mesh.dropped_degenerate));
    }
    let repair = o.remove_interior || o.close_holes || o.rotate.is_some() || o.align_z;
    let mut surface = if repair {
        let raw = surface::from_triangles(&mesh.triangles, &SurfaceParams::default())?;
        let params = crate::prepare::PrepareParams {
            scale: o.scale,
            translate: o.translate,
            rotate: o
                .rotate
                .map(|degrees| crate::prepare::Rotation::Euler { degrees, center: None }),
            remove_interior: o.remove_interior,
            close_holes: o.close_holes,
            align_z: o.align_z,
            ..crate::prepare::PrepareParams::default()
        };
        let (s, report) = crate::prepare::prepare(&raw, &params)?;
        if o.remove_interior {
            warnings.push(format!("removed {} interior triangles", report.removed_triangles));
        }
        if let Some(h) = &report.holes {
            let added: usize = h.holes.iter().map(|x| x.triangles_added).sum();
            warnings.push(format!("closed holes with {added} triangles"));
        }
        if o.rotate.is_some() || o.align_z {
            let t = &report.transform;
            warnings.push(format!(
                "surface transform x' = A·x + b, A = {}, b = ({}, {}, {})",
                t.linear.map(|r| format!("({}, {}, {})", r[0], r[1], r[2])).join(", "),
                t.translation[0],
                t.translation[1],
                t.translation[2]
            ));
        }
        s
    } else {
        let t = o.translate;
        let params = SurfaceParams {
            scale: o.scale,
            translate: Vector3::new(t[0], t[1], t[2]),
            ..SurfaceParams::default()
        };
        surface::from_triangles(&mesh.triangles, &params)?
    };
    if let Some(sp) = &spec.spline {
        use myomesh_proto::spec::SplineMethod;
        let method = match sp.method {
            SplineMethod::Periodic => crate::spline::FitMethod::Periodic,
            SplineMethod::TripleWrap => crate::spline::FitMethod::TripleWrap,
            SplineMethod::Plain => crate::spline::FitMethod::Plain,
        };
        let params = crate::spline::SplineParams {
            method,
            rings: sp.rings,
            points: sp.points,
            ..Default::default()
        };
        let (fitted, r) =
            crate::spline::fit_surface(&surface, (sp.z_range[0], sp.z_range[1]), &params)?;
        surface = fitted.to_surface(100, 100, true);
        warnings.push(format!(
            "meshing a {} spline fit of z ∈ [{}, {}]: data-point distance max {:.3}, rms {:.3}; seam tangent angle {:.3}°",
            match method {
                crate::spline::FitMethod::Periodic => "periodic",
                crate::spline::FitMethod::TripleWrap => "triple-wrap",
                crate::spline::FitMethod::Plain => "plain",
            },
            sp.z_range[0], sp.z_range[1], r.fit.max, r.fit.rms, r.seam.max_tangent_angle_deg
        ));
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

/// Tendon meshes attached to `muscle` and the fat layer around it (`spec`), written into
/// `out`; one report per mesh.
pub fn build_layers(
    surface: &Surface,
    muscle: &MeshResult,
    spec: &myomesh_proto::spec::LayersSpec,
    out: &Path,
    timestamp: i32,
) -> Result<(Vec<myomesh_proto::quality::LayerMeshReport>, Vec<String>), JobError> {
    use crate::layers;
    use myomesh_proto::quality::LayerMeshReport;
    use myomesh_proto::spec::MeshSpec;
    let mut reports = Vec::new();
    let mut warnings = Vec::new();
    let [z0, z1] = [muscle.mesh.node(0, 0, 0).z, muscle.mesh.node(0, 0, muscle.mesh.nz - 1).z];
    let dz = (z1 - z0) / (muscle.mesh.nz - 1) as f64;
    let slices_for = |z: [f64; 2]| (((z[1] - z[0]) / dz).round() as usize).max(2) / 2 * 2 + 1;
    let mut tendons = Vec::new();
    if let Some(z) = spec.distal {
        tendons.push(("tendon1", z, layers::Attach::MuscleBottom, None));
    }
    if let Some(z) = spec.proximal {
        tendons.push(("tendon2", z, layers::Attach::MuscleTop, None));
    }
    if let Some(z) = spec.heads {
        tendons.push((
            "tendon3",
            z,
            layers::Attach::Free,
            Some(layers::SplitPlane::biceps_proximal()),
        ));
    }
    let grid = muscle.mesh.nx;
    for (name, z, _, _) in &tendons {
        // A tendon may touch the muscle's end planes but not reach into its belly.
        if z[0] < z1 - 1e-9 * (z1 - z0) && z[1] > z0 + 1e-9 * (z1 - z0) {
            return Err(JobError::TendonOverlap {
                name,
                bottom: z[0],
                top: z[1],
                muscle: [z0, z1],
            });
        }
    }
    for (name, z, attach, split) in tendons {
        // No grid improvement on the thin tendon sections (measured: it leaves more inverted
        // quads than it removes there); 40 boundary smoothing passes.
        let mesh = MeshSpec {
            z_range: z,
            slices: slices_for(z),
            grid,
            points_per_ring: muscle.boundary[0].points.len(),
            improve: false,
            ..MeshSpec::default()
        };
        let t = layers::TendonSpec {
            name: name.to_string(),
            mesh,
            attach,
            split,
            boundary_smoothing: 40,
            ..layers::TendonSpec::default()
        };
        let tm = layers::tendon(surface, &t, Some(muscle))?;
        let files = layers::write_tendon(out, &tm, timestamp)?;
        for tube in &tm.tubes {
            warnings.extend(tube.warnings.iter().cloned());
            reports.push(LayerMeshReport {
                name: tube.name.clone(),
                nodes: [tube.mesh.nx, tube.mesh.ny, tube.mesh.nz],
                min_scaled_jacobian: tube.quality.min_scaled_jacobian,
                inverted_elements: tube.quality.inverted_elements,
                interface_distance: tube.interface.map(|i| i.max_distance),
                files: files
                    .iter()
                    .filter(|f| f.to_string_lossy().contains(&tube.name))
                    .map(|f| f.to_string_lossy().into_owned())
                    .collect(),
            });
        }
    }
    if spec.fat_thickness > 0.0 {
        let fp = layers::FatParams {
            thickness: spec.fat_thickness,
            layers: spec.fat_layers,
            ..layers::FatParams::default()
        };
        let fat = layers::fat_layer(&muscle.mesh, &fp)?;
        let files = layers::write_fat(out, "fat", &fat, timestamp)?;
        reports.push(LayerMeshReport {
            name: "fat".to_string(),
            nodes: [fat.ns, fat.nl, fat.nz],
            min_scaled_jacobian: fat.quality.min_scaled_jacobian,
            inverted_elements: fat.quality.inverted_elements,
            interface_distance: Some(fat.interface_distance),
            files: files.iter().map(|f| f.to_string_lossy().into_owned()).collect(),
        });
    }
    Ok((reports, warnings))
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
        files.push(write("quality.svg", &|p| {
            crate::toolbox::picture::write_mesh_quality_svg(p, &result.mesh, &result.elements)
        })?);
    }
    let ts = output::timestamp(spec.output.timestamp);
    files.push(write("mesh.bin", &|p| output::write_mesh_bin(p, &result.mesh, ts))?);
    let mut layers = Vec::new();
    if let Some(ls) = &spec.layers {
        // Tendons lie beyond the muscle's z-range: mesh them on the surface itself, not on a
        // spline fit of the belly.
        let full = if spec.spline.is_some() {
            load_surface(&JobSpec { spline: None, ..spec.clone() }, base)?.0
        } else {
            surface.clone()
        };
        let (reports, w) = build_layers(&full, &result, ls, out, ts)?;
        files.extend(reports.iter().flat_map(|r| r.files.iter().map(PathBuf::from)));
        warnings.extend(w);
        layers = reports;
    }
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
        layers,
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
    use myomesh_proto::quality::FiberReport;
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
    // Three independent jobs at once (the files do not depend on each other, nor the quality
    // on the files): `fibers.vtp` (number formatting, most of the time), the other files,
    // and the quality of both grids. The files list keeps the order of a serial write; the
    // first failure in that order is the one reported.
    let (files, (with_quality, without_quality)) = std::thread::scope(|scope| {
        let vtp = spec.output.vtk.then(|| {
            scope.spawn(|| {
                write("fibers.vtp", &|p| output::write_fibers_vtp(p, &r.with_boundary, &codes))
            })
        });
        let quality = scope.spawn(|| {
            // `no_boundary` is `with_boundary.without_boundary()` (fibers3d).
            fibers::file_qualities(&r.with_boundary, &with_name, &without_name)
        });
        let mut files = vec![
            write(&with_name, &|p| output::write_fibers_bin(p, &r.with_boundary, ts)),
            write(&without_name, &|p| output::write_fibers_bin(p, &r.no_boundary, ts)),
        ];
        if let Some(vtp) = vtp {
            let mesh = &r.mesh;
            let vts = write("mesh.vts", &|p| output::write_vts(p, &mesh.mesh, &mesh.elements));
            let svg = write("quality.svg", &|p| {
                crate::toolbox::picture::write_mesh_quality_svg(p, &mesh.mesh, &mesh.elements)
            });
            files.push(vtp.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
            files.extend([vts, svg]);
        }
        let quality = quality.join().unwrap_or_else(|e| std::panic::resume_unwind(e));
        (files.into_iter().collect::<Result<Vec<PathBuf>, JobError>>(), quality)
    });
    let mut files = files?;
    warnings.extend(r.mesh.warnings.iter().cloned());
    warnings.extend(r.warnings.iter().cloned());
    let mut stage_seconds = vec![("surface".to_string(), t_surface)];
    stage_seconds.extend(r.stage_seconds.iter().cloned());
    stage_seconds.push(("output".to_string(), t_out.elapsed().as_secs_f64()));
    let mut report = FiberReport {
        with_boundary: with_quality,
        no_boundary: without_quality,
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
        ..FiberReport::default()
    };
    report.seconds = start.elapsed().as_secs_f64();
    files.push(write("quality.json", &|p| {
        myomesh_proto::atomic::write_file(p, report.to_json().as_bytes())
    })?);
    Ok(FiberJobOutput { result: r, report, files })
}

/// One rank's failure in a collective job: which rank, where, and what.
#[derive(Debug, Clone, PartialEq)]
pub struct RankFailure {
    pub rank: usize,
    /// Recursion level of the parallel algorithm, if the failure happened inside one.
    pub level: Option<usize>,
    pub stage: String,
    pub message: String,
    /// Whether the input (not the machine) is at fault.
    pub user: bool,
}

impl RankFailure {
    /// Encodes the failure for [`crate::comm::agree`].
    pub fn encode(&self) -> String {
        let level = self.level.map_or(String::from("-"), |l| l.to_string());
        format!("{}\u{1f}{}\u{1f}{}\u{1f}{}", self.user as u8, level, self.stage, self.message)
    }

    /// The inverse of [`RankFailure::encode`]; anything else becomes a system failure.
    pub fn decode(rank: usize, s: &str) -> RankFailure {
        let parts: Vec<&str> = s.splitn(4, '\u{1f}').collect();
        match parts.as_slice() {
            [u, l, stage, message] => RankFailure {
                rank,
                level: l.parse().ok(),
                stage: stage.to_string(),
                message: message.to_string(),
                user: *u == "1",
            },
            _ => RankFailure {
                rank,
                level: None,
                stage: "job".into(),
                message: s.to_string(),
                user: false,
            },
        }
    }
}

impl std::fmt::Display for RankFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "rank {}", self.rank)?;
        if let Some(l) = self.level {
            write!(f, ", level {l}")?;
        }
        write!(f, ", stage {}: {}", self.stage, self.message)
    }
}

/// Why a collective job failed on some rank(s); every rank of the job returns the same list.
#[derive(Debug, thiserror::Error)]
#[error("{}", .0.iter().map(|f| f.to_string()).collect::<Vec<_>>().join("; "))]
pub struct RankErrors(pub Vec<RankFailure>);

/// Turns the result of [`crate::comm::agree`] over encoded [`RankFailure`]s into a job error.
pub fn rank_errors(errors: Vec<(usize, String)>) -> JobError {
    JobError::Ranks(RankErrors(
        errors.into_iter().map(|(r, s)| RankFailure::decode(r, &s)).collect(),
    ))
}

/// Runs a job collectively on all ranks of `comm` (every rank calls it with the same spec):
/// mesh-only jobs and serial fiber jobs run on rank 0 (the others wait for its outcome);
/// parallel fiber jobs run on the first 8^ℓ ranks (ranks beyond idle; fewer ranks than needed
/// is the same error on every rank before any work). Every rank returns the same outcome
/// kind: `Ok` everywhere, or `Err` everywhere with the same [`JobError::is_user_error`].
/// Rank 0's list is the files written into `out` (the others return an empty list).
pub fn run_job(
    spec: &JobSpec,
    base: &Path,
    out: &Path,
    progress: &dyn Progress,
    comm: &dyn crate::comm::Comm,
) -> Result<Vec<PathBuf>, JobError> {
    use myomesh_proto::spec::FiberAlgorithm;
    let parallel = spec.fibers.as_ref().is_some_and(|f| f.algorithm == FiberAlgorithm::Parallel);
    if parallel {
        let fspec = spec.fibers.as_ref().expect("parallel jobs have fibers");
        let needed = fspec.ranks_needed();
        if comm.size() < needed {
            return Err(JobError::TooFewRanks {
                needed,
                available: comm.size(),
                level: fspec.level,
            });
        }
        return match comm.first(needed) {
            Some(sub) => crate::parallel::run(spec, base, out, progress, sub.as_ref()),
            None => Ok(Vec::new()),
        };
    }
    // Rank 0 runs the job; the others learn its outcome.
    let local = if comm.rank() == 0 {
        let r = match &spec.fibers {
            Some(_) => run_fibers(spec, base, out, progress).map(|o| o.files),
            None => run(spec, base, out, progress).map(|o| o.files),
        };
        Some(r)
    } else {
        None
    };
    let mine = match &local {
        Some(Err(e)) => Err(RankFailure {
            rank: 0,
            level: None,
            stage: if spec.fibers.is_some() { "fibers" } else { "mesh" }.into(),
            message: e.to_string(),
            user: e.is_user_error(),
        }
        .encode()),
        _ => Ok(()),
    };
    let agreed = crate::comm::agree(comm, mine);
    match (local, agreed) {
        (Some(r), _) => r,
        (None, Ok(())) => Ok(Vec::new()),
        (None, Err(errors)) => Err(rank_errors(errors)),
    }
}
