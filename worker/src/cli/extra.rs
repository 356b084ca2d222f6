//! The `spline`, `phantom`, `images`, `layers` and `fiber-study` commands: thin glue from
//! flags to the library stages, results written atomically with a JSON report beside them.

use super::{checks, exit};
use anyhow::{Context, Result, bail};
use myomesh_proto::quality::{LayerMeshReport, LayersReport, SplineFitReport};
use myomesh_proto::spec::{FiberSpec, GradientSource, JobSpec, MeshSpec};
use myomesh_proto::stl::{StlFormat, write_stl_file};
use myomesh_worker::spline::{self, FitMethod, SplineParams, TubularSpline};
use myomesh_worker::surface::Surface;
use myomesh_worker::{imaging, job, output, pipeline, progress::Silent, synth};
use std::path::{Path, PathBuf};
use std::time::Instant;

pub fn parse_method(s: &str) -> Result<FitMethod, String> {
    match s {
        "periodic" => Ok(FitMethod::Periodic),
        "triple-wrap" => Ok(FitMethod::TripleWrap),
        "plain" => Ok(FitMethod::Plain),
        _ => Err(format!("{s:?}: use periodic, triple-wrap or plain")),
    }
}

/// The fit method's command-line name.
fn method_name(m: FitMethod) -> &'static str {
    match m {
        FitMethod::Periodic => "periodic",
        FitMethod::TripleWrap => "triple-wrap",
        FitMethod::Plain => "plain",
    }
}

fn load(path: &Path) -> Result<Surface> {
    let stl = myomesh_proto::stl::read_stl_file(path, Default::default())?;
    Ok(myomesh_worker::surface::from_triangles(&stl.triangles, &Default::default())?)
}

fn json_beside(out: &Path) -> PathBuf {
    out.with_file_name(format!(
        "{}.json",
        out.file_name().map_or("out".into(), |n| n.to_string_lossy())
    ))
}

/// Writes the sampled spline surface and its report; returns the report.
fn write_spline(
    spline: &TubularSpline,
    method: FitMethod,
    rings: usize,
    points: usize,
    fit: (f64, f64),
    seam: &spline::SeamReport,
    out: &Path,
    start: Instant,
) -> Result<SplineFitReport> {
    let surface = spline.to_surface(100, 100, true);
    let triangles = surface.to_triangles();
    write_stl_file(out, &triangles, StlFormat::Binary)
        .with_context(|| format!("cannot write {}", out.display()))?;
    let topo = surface.topology();
    let report = SplineFitReport {
        method: method_name(method).to_string(),
        rings,
        points_per_ring: points,
        seam_position_gap: seam.max_position_gap,
        seam_tangent_angle_deg: seam.max_tangent_angle_deg,
        seam_curvature_jump: seam.max_curvature_jump,
        fit_max: fit.0,
        fit_rms: fit.1,
        output_triangles: triangles.len(),
        closed: topo.closed && topo.consistently_oriented,
        seconds: start.elapsed().as_secs_f64(),
        warnings: Vec::new(),
    };
    myomesh_proto::atomic::write_file(json_beside(out), report.to_json().as_bytes())?;
    Ok(report)
}

fn print_spline(quiet: bool, r: &SplineFitReport, out: &Path) {
    if !quiet {
        println!(
            "{} fit of {} rings × {} points: seam gap {:.3e}, seam tangent angle {:.3}°, fit error max {:.3} rms {:.3}; \
             {} triangles, {}; {:.3} s",
            r.method,
            r.rings,
            r.points_per_ring,
            r.seam_position_gap,
            r.seam_tangent_angle_deg,
            r.fit_max,
            r.fit_rms,
            r.output_triangles,
            if r.closed { "closed" } else { "NOT closed" },
            r.seconds
        );
        println!("wrote {} and {}", out.display(), json_beside(out).display());
    }
}

/// `spline`: fits the tubular B-spline to the surface's z-range and samples it to an STL.
pub fn spline_cmd(
    quiet: bool,
    input: &Path,
    z: (f64, f64),
    method: FitMethod,
    rings: usize,
    points: usize,
    out: &Path,
) -> Result<()> {
    let start = Instant::now();
    // The job spec's validator, for the same values as in a spec's `spline` section.
    let mut spec = JobSpec::new(input.to_string_lossy());
    spec.spline = Some(myomesh_proto::spec::SplineSpec {
        z_range: [z.0, z.1],
        rings,
        points,
        ..Default::default()
    });
    spec.validate()?;
    checks::spline(rings, points, out)?;
    let surface = load(input)?;
    let params = SplineParams { method, rings, points, ..SplineParams::default() };
    let (s, report) = spline::fit_surface(&surface, z, &params)?;
    let r = write_spline(
        &s,
        method,
        rings,
        points,
        (report.fit.max, report.fit.rms),
        &report.seam,
        out,
        start,
    )?;
    print_spline(quiet, &r, out);
    Ok(())
}

/// `phantom`: renders a synthetic muscle into a stack of coloured PNG slices.
pub fn phantom_cmd(quiet: bool, shape: &str, slices: usize, out: &Path) -> Result<()> {
    let s = synth::MuscleShape::named(shape).ok_or_else(|| {
        exit::input(format!("--shape {shape}: unknown; use {}", synth::PRESET_NAMES.join(", ")))
    })?;
    if !(2..=2000).contains(&slices) {
        return Err(exit::input(format!("--slices {slices}: an integer in [2, 2000]")));
    }
    checks::phantom(slices, out)?;
    let params = imaging::PhantomParams { slices, ..imaging::PhantomParams::default() };
    let (images, stack) = imaging::phantom_stack(&s, &params)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    for (k, img) in images.iter().enumerate() {
        imaging::write_png(&out.join(format!("slice_{k:04}.png")), img)?;
    }
    if !quiet {
        println!(
            "wrote {} slices to {}: pixel size {} mm, slice thickness {} mm, z0 {} mm, origin ({}, {})",
            images.len(),
            out.display(),
            stack.pixel_size,
            stack.slice_thickness,
            stack.z0,
            stack.origin[0],
            stack.origin[1]
        );
        println!(
            "extract with: myomesh-worker images --stack {} --pixel-size {} --slice-thickness {} --z0 {} --origin {},{} --out muscle.stl",
            out.display(),
            stack.pixel_size,
            stack.slice_thickness,
            stack.z0,
            stack.origin[0],
            stack.origin[1]
        );
    }
    Ok(())
}

/// `images`: a stack of colour slices → contours → spline fit (or a plain tube) → STL.
#[allow(clippy::too_many_arguments)] // the command's flags, one to one
pub fn images_cmd(
    quiet: bool,
    stack_dir: &Path,
    pixel_size: f64,
    slice_thickness: f64,
    z0: f64,
    origin: [f64; 2],
    points: usize,
    no_spline: bool,
    out: &Path,
) -> Result<()> {
    let start = Instant::now();
    let (lo, hi) = myomesh_proto::spec::limits::SPLINE_POINTS;
    if !(lo..=hi).contains(&points) {
        return Err(exit::input(format!(
            "--points {points}: an integer in [{lo}, {hi}] (the spline fit has {lo} control \
             points around)"
        )));
    }
    let max = myomesh_proto::spec::limits::COORDINATE;
    for (flag, v, positive) in [
        ("--pixel-size", pixel_size, true),
        ("--slice-thickness", slice_thickness, true),
        ("--z0", z0, false),
        ("--origin (x)", origin[0], false),
        ("--origin (y)", origin[1], false),
    ] {
        if !(v.is_finite() && v.abs() <= max && (!positive || v > 0.0)) {
            let what = if positive { "a positive length in mm" } else { "a position in mm" };
            let v = if v.is_finite() && v.abs() >= max { format!("{v:e}") } else { v.to_string() };
            return Err(exit::input(format!("{flag} {v}: {what}, finite, magnitude ≤ 1e9")));
        }
    }
    let files = imaging::list_stack(&[stack_dir.to_path_buf()])?;
    checks::images(&files, points, no_spline, out)?;
    let images = imaging::read_stack(&files)?;
    let params = imaging::StackParams {
        pixel_size,
        slice_thickness,
        z0,
        origin,
        ..imaging::StackParams::default()
    };
    let ex = imaging::extract(&images, &params)?;
    let rings = imaging::contours_to_rings(&ex.muscle, points)?;
    let discarded = ex.report.slices.iter().filter(|s| s.discarded.is_some()).count();
    if no_spline {
        let surface = imaging::rings_to_surface(&rings)?;
        write_stl_file(out, &surface.to_triangles(), StlFormat::Binary)
            .with_context(|| format!("cannot write {}", out.display()))?;
        if !quiet {
            println!(
                "{} contours ({} slices discarded) → tube of {} triangles; wrote {}",
                rings.len(),
                discarded,
                surface.triangles.len(),
                out.display()
            );
        }
        return Ok(());
    }
    let sp = SplineParams { rings: rings.len(), points, ..SplineParams::default() };
    let s = spline::fit_rings(&rings, &sp)?;
    let fit = s.fit_error(&rings, &sp.closest);
    let seam = s.seam_mismatch(sp.seam_samples);
    let mut r =
        write_spline(&s, sp.method, rings.len(), points, (fit.max, fit.rms), &seam, out, start)?;
    r.warnings.push(format!("{discarded} of {} slices discarded", images.len()));
    myomesh_proto::atomic::write_file(json_beside(out), r.to_json().as_bytes())?;
    print_spline(quiet, &r, out);
    Ok(())
}

/// Options of the `layers` command.
#[derive(Debug)]
pub struct LayersArgs {
    pub surface: PathBuf,
    pub muscle_z: (f64, f64),
    pub slices: usize,
    pub distal: Option<(f64, f64)>,
    pub proximal: Option<(f64, f64)>,
    pub heads: Option<(f64, f64)>,
    pub fat_thickness: f64,
    pub fat_layers: usize,
    pub loops: myomesh_proto::spec::MultipleLoops,
    pub out: PathBuf,
}

fn layer_report(
    name: &str,
    m: &myomesh_worker::stack::HexMesh,
    q: &myomesh_proto::quality::MeshQuality,
    iface: Option<f64>,
    files: Vec<PathBuf>,
) -> LayerMeshReport {
    LayerMeshReport {
        name: name.to_string(),
        nodes: [m.nx, m.ny, m.nz],
        min_scaled_jacobian: q.min_scaled_jacobian,
        inverted_elements: q.inverted_elements,
        interface_distance: iface,
        files: files.iter().map(|f| f.to_string_lossy().into_owned()).collect(),
    }
}

/// `layers`: the muscle belly, tendon meshes conforming to it, and the fat layer around it.
pub fn layers_cmd(
    quiet: bool,
    a: &LayersArgs,
    progress: &dyn myomesh_worker::progress::Progress,
) -> Result<()> {
    let start = Instant::now();
    let ls = myomesh_proto::spec::LayersSpec {
        distal: a.distal.map(|z| [z.0, z.1]),
        proximal: a.proximal.map(|z| [z.0, z.1]),
        heads: a.heads.map(|z| [z.0, z.1]),
        fat_thickness: a.fat_thickness,
        fat_layers: a.fat_layers,
    };
    // The job spec's validator and resource guard, as for `run` with a `layers` section.
    let mut job_spec = JobSpec::new(a.surface.to_string_lossy());
    job_spec.mesh.z_range = [a.muscle_z.0, a.muscle_z.1];
    job_spec.mesh.slices = a.slices;
    job_spec.mesh.improve = true;
    job_spec.mesh.multiple_loops = a.loops;
    job_spec.layers = Some(ls.clone());
    checks::job(&job_spec, Path::new("."), Some(&a.out))?;
    let surface = load(&a.surface)?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let spec = |z: (f64, f64), slices: usize, improve: bool| MeshSpec {
        z_range: [z.0, z.1],
        slices,
        improve,
        multiple_loops: a.loops,
        ..MeshSpec::default()
    };
    let muscle = pipeline::mesh3d(
        &surface,
        &spec(a.muscle_z, a.slices, true),
        &pipeline::MeshParams::default(),
        progress,
    )?;
    let ts = output::timestamp(None);
    let mut report = LayersReport::default();
    let mfile = a.out.join("muscle.vts");
    output::write_vts(&mfile, &muscle.mesh, &muscle.elements)?;
    let mbin = a.out.join("muscle.bin");
    output::write_mesh_bin(&mbin, &muscle.mesh, ts)?;
    report.meshes.push(layer_report(
        "muscle",
        &muscle.mesh,
        &muscle.quality,
        None,
        vec![mfile, mbin],
    ));
    let (meshes, warnings) = job::build_layers(&surface, &muscle, &ls, &a.out, ts)?;
    report.meshes.extend(meshes);
    report.warnings = warnings;
    report.seconds = start.elapsed().as_secs_f64();
    let json = a.out.join("layers.json");
    myomesh_proto::atomic::write_file(&json, report.to_json().as_bytes())?;
    if !quiet {
        for m in &report.meshes {
            println!(
                "{:>9}: {}×{}×{} nodes, min scaled Jacobian {:.4}, {} inverted{}",
                m.name,
                m.nodes[0],
                m.nodes[1],
                m.nodes[2],
                m.min_scaled_jacobian,
                m.inverted_elements,
                m.interface_distance.map_or(String::new(), |d| format!(", interface distance {d}"))
            );
        }
        println!("wrote {} ({:.3} s)", json.display(), report.seconds);
    }
    if report.meshes.iter().any(|m| m.inverted_elements > 0) {
        bail!("some layer meshes have inverted elements (see {})", json.display());
    }
    Ok(())
}

/// `fiber-study`: Euler vs RK4 on a field with known streamlines, and the effect of the
/// gradient source ("s"/"g") and the refinement factor r on the fibers of `surface`.
pub fn fiber_study(
    surface: &Path,
    z: (f64, f64),
    fibers: usize,
    step: f64,
    out: &Path,
) -> Result<()> {
    let spec_for = |gradient: GradientSource, r: usize| {
        let mut spec = JobSpec::new(surface.to_string_lossy());
        spec.mesh.improve = true;
        spec.fibers = Some(FiberSpec {
            z_range: [z.0, z.1],
            fibers,
            step,
            refinement: r,
            gradient,
            ..FiberSpec::default()
        });
        spec
    };
    // Validated and priced before any work: the largest case is r = 3.
    checks::job(&spec_for(GradientSource::Field, 3), Path::new("."), Some(out))?;
    let mut failed = 0;
    let mut csv = String::from("case,h,euler_error,rk4_error\n");
    println!("Euler vs RK4 on the helix ∇p = (−y, x, 1), error at the top plane:");
    println!("{:>8} {:>14} {:>14}", "h", "Euler", "RK4");
    for (h, e, r) in myomesh_worker::trace::euler_rk4_study() {
        println!("{h:>8} {e:>14.3e} {r:>14.3e}");
        csv.push_str(&format!("helix,{h},{e},{r}\n"));
    }
    csv.push_str("case,gradient,refinement,valid,length_variance,angle_variance,no_boundary_length_variance,no_boundary_angle_variance,seconds\n");
    println!(
        "\n{fibers}×{fibers} fibers on {}, z ∈ [{}, {}], RK4 step {step}:",
        surface.display(),
        z.0,
        z.1
    );
    println!(
        "{:>9} {:>3} {:>6} {:>10} {:>10} {:>12} {:>12} {:>8}",
        "gradient", "r", "valid", "len_var", "angle_var", "inner_len", "inner_angle", "seconds"
    );
    for gradient in [GradientSource::Solution, GradientSource::Field] {
        for r in [1, 2, 3] {
            let spec = spec_for(gradient, r);
            let name = if gradient == GradientSource::Solution { "solution" } else { "field" };
            let dir = out.join(format!("{name}-r{r}"));
            let g = if gradient == GradientSource::Solution { "s" } else { "g" };
            match job::run_fibers(&spec, Path::new("."), &dir, &Silent) {
                Ok(o) => {
                    let q = &o.report;
                    println!(
                        "{g:>9} {r:>3} {:>6} {:>10.5} {:>10.4} {:>12.5} {:>12.4} {:>8.2}",
                        q.with_boundary.valid_fibers,
                        q.with_boundary.length_variance,
                        q.with_boundary.angle_variance,
                        q.no_boundary.length_variance,
                        q.no_boundary.angle_variance,
                        q.seconds
                    );
                    csv.push_str(&format!(
                        "fibers,{g},{r},{},{},{},{},{},{}\n",
                        q.with_boundary.valid_fibers,
                        q.with_boundary.length_variance,
                        q.with_boundary.angle_variance,
                        q.no_boundary.length_variance,
                        q.no_boundary.angle_variance,
                        q.seconds
                    ));
                }
                Err(e) => {
                    failed += 1;
                    println!("{g:>9} {r:>3} failed: {e}");
                    csv.push_str(&format!("fibers,{g},{r},,,,,,\n"));
                }
            }
        }
    }
    std::fs::create_dir_all(out)?;
    let path = out.join("fiber_study.csv");
    myomesh_proto::atomic::write_file(&path, csv.as_bytes())?;
    println!("wrote {}", path.display());
    if failed > 0 {
        return Err(exit::partial(format!("{failed} of 6 fiber cases failed (see the table)")));
    }
    Ok(())
}
