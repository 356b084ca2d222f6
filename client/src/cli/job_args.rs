//! The job options of `myomesh submit`: one flag per [`JobSpec`] field a user commonly sets.
//! Every flag is optional; what is not given keeps the value of `--spec FILE` or, without it,
//! the spec's own default (defined once, in `myomesh_proto::spec`). Any fiber option adds the
//! fiber stage (Alg. 2, or Alg. 3 with `--algorithm parallel`).

use anyhow::{Context, Result};
use clap::Args;
use myomesh_proto::args::{parse_range, parse_vec3};
use myomesh_proto::spec::{
    Domain, ElementOrder, FiberAlgorithm, FiberSpec, FlowBoundary, GradientSource, Integrator,
    JobSpec, MultipleLoops, Triangulation,
};
use serde::de::DeserializeOwned;
use std::path::Path;

#[derive(Args, Debug, Default)]
pub struct JobArgs {
    /// A job spec (JSON) to start from; its `surface` is replaced by the uploaded surface,
    /// and the flags below override its fields.
    #[arg(long, value_name = "SPEC.json")]
    pub spec: Option<std::path::PathBuf>,

    // ---- surface preparation ----
    /// Scale every coordinate by this factor first (0.1: mm → cm).
    #[arg(long, help_heading = "Surface", allow_hyphen_values = true)]
    pub scale: Option<f64>,
    /// Translation X,Y,Z added after scaling.
    #[arg(long, help_heading = "Surface", value_parser = parse_vec3, allow_hyphen_values = true)]
    pub translate: Option<[f64; 3]>,
    /// Drop zero-area triangles instead of refusing the surface.
    #[arg(long, help_heading = "Surface")]
    pub drop_degenerate: bool,
    /// Remove interior triangles (4-ray rule) before meshing.
    #[arg(long, help_heading = "Surface")]
    pub remove_interior: bool,
    /// Close small planar holes.
    #[arg(long, help_heading = "Surface")]
    pub close_holes: bool,
    /// Rotate the surface's principal axis onto +z.
    #[arg(long, help_heading = "Surface")]
    pub align_z: bool,

    // ---- 3D mesh (Alg. 1) ----
    /// Bottom and top of the meshed part, BOTTOM:TOP in surface units (default 40:260).
    #[arg(long, help_heading = "Mesh", value_parser = parse_range, allow_hyphen_values = true)]
    pub z_range: Option<[f64; 2]>,
    /// Slices (node layers along z; default 43).
    #[arg(long, help_heading = "Mesh")]
    pub slices: Option<usize>,
    /// Equidistant boundary points per ring (default 40).
    #[arg(long, help_heading = "Mesh")]
    pub points_per_ring: Option<usize>,
    /// Grid nodes per direction in every slice (default 11).
    #[arg(long, help_heading = "Mesh")]
    pub grid: Option<usize>,
    /// Slice triangulation: hull, cdt or fan (default fan).
    #[arg(long, help_heading = "Mesh", value_parser = parse_enum::<Triangulation>)]
    pub triangulation: Option<Triangulation>,
    /// Parameter domain: square1, square2, circle1 or circle2 (default circle2).
    #[arg(long, help_heading = "Mesh", value_parser = parse_enum::<Domain>)]
    pub domain: Option<Domain>,
    /// Untangle and smooth every slice grid.
    #[arg(long, help_heading = "Mesh")]
    pub improve: bool,
    /// Keep the seed's untouched pull-back of the grid (no untangling of invalid quads).
    #[arg(long, help_heading = "Mesh")]
    pub no_untangle: bool,
    /// x of the plane that fixes the first ring's start point (default: searched for the
    /// start that suits all slices best).
    #[arg(long, help_heading = "Mesh", allow_hyphen_values = true)]
    pub start_x: Option<f64>,
    /// Slices cut in several loops: error or largest (default error).
    #[arg(long, help_heading = "Mesh", value_parser = parse_enum::<MultipleLoops>)]
    pub loops: Option<MultipleLoops>,
    /// Seed of the untangling step's random deflections.
    #[arg(long, help_heading = "Mesh")]
    pub seed: Option<u64>,

    // ---- fibers (Alg. 2 / Alg. 3) ----
    /// N: N×N fibers with the boundary layer (odd; default 9). Adds the fiber stage.
    #[arg(long, help_heading = "Fibers")]
    pub fibers: Option<usize>,
    /// m: fine fibers between traced key fibers ((m+1) must divide N−1).
    #[arg(long, help_heading = "Fibers")]
    pub fine: Option<usize>,
    /// Fiber algorithm: serial (Alg. 2, one rank) or parallel (Alg. 3, 8^level ranks).
    #[arg(long, help_heading = "Fibers", value_parser = parse_enum::<FiberAlgorithm>)]
    pub algorithm: Option<FiberAlgorithm>,
    /// ℓ of the parallel algorithm: the job needs 8^ℓ ranks (default 1).
    #[arg(long, help_heading = "Fibers")]
    pub level: Option<usize>,
    /// Bottom and top of the fibers, BOTTOM:TOP (default 72:220).
    #[arg(long, help_heading = "Fibers", value_parser = parse_range, allow_hyphen_values = true)]
    pub fiber_z_range: Option<[f64; 2]>,
    /// Boundary conditions of the flow: dirichlet or neumann.
    #[arg(long, help_heading = "Fibers", value_parser = parse_enum::<FlowBoundary>)]
    pub bc: Option<FlowBoundary>,
    /// Refinement factor r of the Laplace mesh (default 2).
    #[arg(long, help_heading = "Fibers")]
    pub refinement: Option<usize>,
    /// Where ∇p comes from: solution or field.
    #[arg(long, help_heading = "Fibers", value_parser = parse_enum::<GradientSource>)]
    pub gradient: Option<GradientSource>,
    /// Integration step in surface units (default 0.01).
    #[arg(long, help_heading = "Fibers")]
    pub step: Option<f64>,
    /// Streamline integrator: hybrid (default: RK4 across element faces, error-controlled
    /// Dormand–Prince inside elements), rk4 (the reference), euler or rk45.
    #[arg(long, help_heading = "Fibers", value_parser = parse_enum::<Integrator>)]
    pub integrator: Option<Integrator>,
    /// Finite elements of the flow problem: q1 or q2.
    #[arg(long, help_heading = "Fibers", value_parser = parse_enum::<ElementOrder>)]
    pub element: Option<ElementOrder>,
    /// Fiber element length (points per fiber = length / this + 1, made odd; default 0.1).
    #[arg(long, help_heading = "Fibers")]
    pub element_length: Option<f64>,
    /// Apply the original's corner stretch to the fibers.
    #[arg(long, help_heading = "Fibers")]
    pub corner_stretch: bool,
    /// Parallel: write the traced fibers without evening out their spacing (see the worker's
    /// `fibers --help`).
    #[arg(long, help_heading = "Fibers")]
    pub no_even: bool,

    // ---- output ----
    /// Unix time written into the .bin headers (default: fixed by the server at submission).
    #[arg(long, help_heading = "Output")]
    pub timestamp: Option<i64>,
    /// Do not write the VTK files.
    #[arg(long, help_heading = "Output")]
    pub no_vtk: bool,
}

impl JobArgs {
    /// The spec: `--spec` (or the defaults) with every given flag applied; `surface` as given.
    pub fn to_spec(&self, surface: &str) -> Result<JobSpec> {
        let mut spec = match &self.spec {
            Some(p) => read_spec(p)?,
            None => JobSpec::new(surface),
        };
        spec.surface = surface.to_string();
        let s = &mut spec.surface_options;
        set(&mut s.scale, self.scale);
        if let Some(t) = self.translate {
            s.translate = t;
        }
        s.drop_degenerate |= self.drop_degenerate;
        s.remove_interior |= self.remove_interior;
        s.close_holes |= self.close_holes;
        s.align_z |= self.align_z;
        let m = &mut spec.mesh;
        set(&mut m.z_range, self.z_range);
        set(&mut m.slices, self.slices);
        set(&mut m.points_per_ring, self.points_per_ring);
        set(&mut m.grid, self.grid);
        set(&mut m.triangulation, self.triangulation);
        set(&mut m.domain, self.domain);
        m.improve |= self.improve;
        if self.no_untangle {
            m.untangle = false;
        }
        if self.start_x.is_some() {
            m.start_x = self.start_x;
        }
        set(&mut m.multiple_loops, self.loops);
        set(&mut m.seed, self.seed);
        if self.wants_fibers() {
            let f = spec.fibers.get_or_insert_with(FiberSpec::default);
            set(&mut f.fibers, self.fibers);
            set(&mut f.fine, self.fine);
            set(&mut f.algorithm, self.algorithm);
            set(&mut f.level, self.level);
            set(&mut f.z_range, self.fiber_z_range);
            set(&mut f.boundary, self.bc);
            set(&mut f.refinement, self.refinement);
            set(&mut f.gradient, self.gradient);
            set(&mut f.step, self.step);
            set(&mut f.integrator, self.integrator);
            set(&mut f.element, self.element);
            set(&mut f.element_length, self.element_length);
            f.corner_stretch |= self.corner_stretch;
            f.even_spacing &= !self.no_even;
        }
        if self.timestamp.is_some() {
            spec.output.timestamp = self.timestamp;
        }
        if self.no_vtk {
            spec.output.vtk = false;
        }
        Ok(spec)
    }

    fn wants_fibers(&self) -> bool {
        self.fibers.is_some()
            || self.fine.is_some()
            || self.algorithm.is_some()
            || self.level.is_some()
            || self.fiber_z_range.is_some()
            || self.bc.is_some()
            || self.refinement.is_some()
            || self.gradient.is_some()
            || self.step.is_some()
            || self.integrator.is_some()
            || self.element.is_some()
            || self.element_length.is_some()
            || self.corner_stretch
            || self.no_even
    }
}

fn set<T>(field: &mut T, value: Option<T>) {
    if let Some(v) = value {
        *field = v;
    }
}

fn read_spec(path: &Path) -> Result<JobSpec> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    JobSpec::from_json(&text).with_context(|| format!("{} is not a valid job spec", path.display()))
}

/// Any of the spec's enums by its JSON name, so new variants need no change here.
fn parse_enum<T: DeserializeOwned>(s: &str) -> Result<T, String> {
    serde_json::from_value(serde_json::Value::String(s.to_string()))
        .map_err(|e| format!("{s:?}: {e}").replace("unknown variant", "unknown value"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_defaults_and_fiber_flags_add_fibers() {
        let args = JobArgs { grid: Some(7), level: Some(2), ..JobArgs::default() };
        let spec = args.to_spec("s1").unwrap();
        assert_eq!((spec.surface.as_str(), spec.mesh.grid, spec.mesh.slices), ("s1", 7, 43));
        assert_eq!(spec.fibers.unwrap().level, 2);
        assert!(JobArgs::default().to_spec("s").unwrap().fibers.is_none());
        assert_eq!(parse_enum::<FiberAlgorithm>("parallel").unwrap(), FiberAlgorithm::Parallel);
        assert!(parse_enum::<Domain>("square3").unwrap_err().contains("circle2"));
        assert_eq!(parse_range("-5:7.5").unwrap(), [-5.0, 7.5]);
    }
}
