//! The job spec: what a user asks myomesh to build, as JSON.
//!
//! A spec is plain data. [`JobSpec::validate`] checks every field and reports each problem
//! with the field's path, the value and the allowed range, so that a client, the server and
//! the worker reject the same specs with the same words.
//!
//! ```json
//! { "surface": "muscle.stl",
//!   "mesh": { "z_range": [40, 260], "slices": 43, "points_per_ring": 40, "grid": 11,
//!             "triangulation": "fan", "domain": "circle2", "improve": false } }
//! ```

use serde::{Deserialize, Serialize};
use std::fmt;

/// Slice triangulation method [seed 1.4.2].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Triangulation {
    /// Delaunay triangulation of the boundary points alone (their convex hull): no interior
    /// points; fails visibly on concave slices, as the seed shows.
    Hull,
    /// Constrained Delaunay triangulation with refinement (minimum angle 20°, maximum area
    /// from the bounding box); all boundary points are kept.
    Cdt,
    /// One centre point and a fan of triangles to the boundary points ("pie chart").
    Fan,
}

/// Parameter domain and its quadrangulation scheme [seed 1.4.4, Fig. 1.14].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Domain {
    /// Unit square, equidistant grid.
    Square1,
    /// Unit square, grid pre-distorted towards the corners (tangent law).
    Square2,
    /// Unit circle, polar grid (radius × angle; the centre row collapses).
    Circle1,
    /// Unit circle, square-to-circle morph: the grid's layers go from squares at the centre
    /// to the circle at the border.
    Circle2,
}

impl Triangulation {
    /// All methods, in the seed's order.
    pub const ALL: [Triangulation; 3] =
        [Triangulation::Hull, Triangulation::Cdt, Triangulation::Fan];
    /// The name used in specs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Triangulation::Hull => "hull",
            Triangulation::Cdt => "cdt",
            Triangulation::Fan => "fan",
        }
    }
}

impl Domain {
    /// All schemes, in the seed's order (Fig. 1.14 a–d).
    pub const ALL: [Domain; 4] =
        [Domain::Square1, Domain::Square2, Domain::Circle1, Domain::Circle2];
    /// The name used in specs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Domain::Square1 => "square1",
            Domain::Square2 => "square2",
            Domain::Circle1 => "circle1",
            Domain::Circle2 => "circle2",
        }
    }
    /// Whether the parameter domain is the unit circle (else the unit square).
    pub fn is_circle(self) -> bool {
        matches!(self, Domain::Circle1 | Domain::Circle2)
    }
}

impl fmt::Display for Triangulation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for Domain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Triangulation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Triangulation::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| format!("unknown triangulation {s:?}: use hull, cdt or fan"))
    }
}

impl std::str::FromStr for Domain {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Domain::ALL.into_iter().find(|d| d.name() == s).ok_or_else(|| {
            format!("unknown domain {s:?}: use square1, square2, circle1 or circle2")
        })
    }
}

/// What to do when a slice plane cuts the surface in more than one closed loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MultipleLoops {
    /// Stop with an error naming the slice and its z (the default: a muscle that splits into
    /// two heads cannot be meshed as one structured tube).
    #[default]
    Error,
    /// Keep the loop with the largest enclosed area and report the others as dropped.
    Largest,
}

/// Surface preparation applied before meshing: units and placement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SurfaceSpec {
    /// Uniform scale factor applied to every coordinate (e.g. 0.1 for mm → cm).
    pub scale: f64,
    /// Translation added after scaling, in output units.
    pub translate: [f64; 3],
    /// Drop zero-area triangles instead of rejecting the file.
    pub drop_degenerate: bool,
    /// Remove interior triangles by the 4-ray rule (seed 1.3.3), before scaling.
    pub remove_interior: bool,
    /// Close the small planar holes left (e.g. by interior removal).
    pub close_holes: bool,
    /// Rotation by Euler angles (degrees, R = Rz·Ry·Rx) about the vertex centroid, after
    /// scaling and translation.
    pub rotate: Option<[f64; 3]>,
    /// Rotate the principal axis onto +z, last.
    pub align_z: bool,
}

impl Default for SurfaceSpec {
    fn default() -> Self {
        SurfaceSpec {
            scale: 1.0,
            translate: [0.0; 3],
            drop_degenerate: false,
            remove_interior: false,
            close_holes: false,
            rotate: None,
            align_z: false,
        }
    }
}

/// Spline fit method of the surface [seed 1.3.5].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SplineMethod {
    /// Closed periodic knot vector around: C² seam.
    #[default]
    Periodic,
    /// The seed's triple-wrap trick.
    TripleWrap,
    /// The seed's first fit, with a seam kink.
    Plain,
}

/// Replace the surface by a tubular B-spline fitted to it, sampled to triangles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SplineSpec {
    /// The part of the surface fitted (the mesh's z-range must lie inside).
    pub z_range: [f64; 2],
    pub method: SplineMethod,
    /// Rings × points of the fitted data grid (the seed: 12 × 9).
    pub rings: usize,
    pub points: usize,
}

impl Default for SplineSpec {
    fn default() -> Self {
        SplineSpec { z_range: [70.0, 222.0], method: SplineMethod::Periodic, rings: 12, points: 9 }
    }
}

/// Tendon and fat-layer meshes around the muscle mesh [seed 1.5.7].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LayersSpec {
    /// Distal tendon below the muscle (shares its bottom slice).
    pub distal: Option<[f64; 2]>,
    /// Proximal tendon above the muscle (shares its top slice).
    pub proximal: Option<[f64; 2]>,
    /// A two-headed end split into two tubes by the biceps' plane (reference §4.4).
    pub heads: Option<[f64; 2]>,
    /// Fat layer thickness (surface units); 0: no fat layer.
    pub fat_thickness: f64,
    /// Element layers through the fat.
    pub fat_layers: usize,
}

impl Default for LayersSpec {
    fn default() -> Self {
        LayersSpec { distal: None, proximal: None, heads: None, fat_thickness: 10.0, fat_layers: 4 }
    }
}

/// The serial structured mesher (Alg. 1) and its options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeshSpec {
    /// Bottom and top of the meshed part of the muscle, in surface units (after scaling and
    /// translation). The first and last slice lie exactly on these planes.
    pub z_range: [f64; 2],
    /// Number of slices (node layers in z), ≥ 2; odd gives an even element count, which a
    /// quadratic mesh needs.
    pub slices: usize,
    /// Equidistant boundary points per ring; 4·(grid − 1) makes every boundary grid node a
    /// boundary point.
    pub points_per_ring: usize,
    /// Grid nodes per direction in each slice (grid × grid nodes).
    pub grid: usize,
    /// Slice triangulation method.
    pub triangulation: Triangulation,
    /// Parameter domain and quadrangulation scheme.
    pub domain: Domain,
    /// Untangle and smooth every slice's grid [seed 1.5.2] with the optimisation-based
    /// untangler and the constrained quality pass (never worse than without).
    pub improve: bool,
    /// Untangle invalid and nearly flat quads of every slice (only they and their
    /// neighbourhood move; boundary nodes may slide along the ring). `false` keeps the seed's
    /// untouched pull-back of the parameter grid, for comparisons with the original.
    pub untangle: bool,
    /// x coordinate of the plane that fixes the first ring's start point [seed 1.4.1]; `None`
    /// uses the first ring's centroid.
    pub start_x: Option<f64>,
    /// What to do with slices that cut the surface in more than one loop.
    pub multiple_loops: MultipleLoops,
    /// Seed of the random deflections of the untangling step.
    pub seed: u64,
}

impl Default for MeshSpec {
    fn default() -> Self {
        MeshSpec {
            z_range: [40.0, 260.0],
            slices: 43,
            points_per_ring: 40,
            grid: 11,
            triangulation: Triangulation::Fan,
            domain: Domain::Circle2,
            improve: false,
            untangle: true,
            start_x: None,
            multiple_loops: MultipleLoops::Error,
            seed: 0,
        }
    }
}

/// Output options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OutputSpec {
    /// Unix time written into the `.bin` headers; `None` uses `SOURCE_DATE_EPOCH` if set,
    /// else the current time. Set it for byte-identical reruns.
    pub timestamp: Option<i64>,
    /// Write the mesh as VTK structured grid (`mesh.vts`).
    pub vtk: bool,
}

impl Default for OutputSpec {
    fn default() -> Self {
        OutputSpec { timestamp: None, vtk: true }
    }
}

/// Time integration of the streamlines [seed 1.4.7].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    /// Explicit Euler, as in the seed.
    Euler,
    /// Classical fourth-order Runge–Kutta at the fixed step `step` everywhere (the reference
    /// the other integrators are measured against).
    Rk4,
    /// Dormand–Prince 5(4) with error-controlled steps that stop at element faces
    /// (tolerance 10⁻⁵ of the fiber element length, steps up to one element edge, `step` the
    /// smallest); also `adaptive`.
    #[serde(alias = "adaptive")]
    Rk45,
    /// RK4 at `step` where a step meets an element face, the surface or an end plane,
    /// error-controlled Dormand–Prince steps of several `step`, at most three fiber element
    /// lengths, inside elements (tolerance 10⁻⁹ of the fiber element length): tracing ~10×
    /// faster; on the biceps 33 × 33 the key fibers differ from RK4's by at most 0.46 % of the
    /// element length (`bench --fibers 33`). The default of both algorithms.
    #[default]
    Hybrid,
}

/// Boundary conditions of the potential-flow problem [seed Eq. 1.9–1.10].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FlowBoundary {
    /// p = 0 at the bottom, p = 1 at the top.
    #[default]
    Dirichlet,
    /// Balanced in- and outflow at the bottom and top.
    Neumann,
}

/// Where the tracer takes ∇p from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GradientSource {
    /// From the element's ansatz functions at the point ("s", the original's default).
    #[default]
    Solution,
    /// Interpolated from a precomputed nodal gradient field ("g").
    Field,
}

/// Finite elements of the potential-flow problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ElementOrder {
    /// Trilinear, 8 nodes.
    #[default]
    Q1,
    /// Triquadratic, 27 nodes (needs odd node counts).
    Q2,
}

/// Which fiber algorithm a job runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FiberAlgorithm {
    /// Alg. 2 on one rank: one Laplace solve, one tracing pass over the whole muscle.
    #[default]
    Serial,
    /// Alg. 3: the recursive algorithm on 8^ℓ MPI ranks [seed 1.5].
    Parallel,
}

/// The fiber algorithms (Alg. 2 serial, Alg. 3 parallel) and their options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FiberSpec {
    /// Bottom and top of the fibers (and of the 3D mesh they are traced in: `mesh.z_range` is
    /// not used in a fiber job; a value other than its default that differs from this one is
    /// refused by [`JobSpec::validate`] rather than silently ignored).
    pub z_range: [f64; 2],
    /// N: N × N fibers in the file with the boundary layer, (N − 2)² in the other. Odd.
    pub fibers: usize,
    /// m: fine fibers interpolated between traced key fibers in each direction; the key grid
    /// is ((N − 1)/(m + 1) + 1)², so m + 1 must divide N − 1.
    pub fine: usize,
    pub integrator: Integrator,
    /// Integration step, surface units (the seed: 0.01).
    pub step: f64,
    pub boundary: FlowBoundary,
    /// Refinement factor r: every hexahedron is split r³ times before solving [seed 1.5.7].
    pub refinement: usize,
    pub gradient: GradientSource,
    pub element: ElementOrder,
    /// Fiber element length: points per fiber = (top − bottom)/length + 1, made odd
    /// (0.1 mm for the biceps: 1481 points between z = 72 and 220).
    pub element_length: f64,
    /// Apply the original's corner stretch (reference §2.11) to the written fibers.
    pub corner_stretch: bool,
    /// Parallel algorithm: re-choose the interior fibers inside the traced flow for even
    /// spacing over the whole length (the same bilinear offsets at every height, `fibers::even`;
    /// default true). False writes the traced fibers as the seed's algorithm leaves them.
    pub even_spacing: bool,
    /// Serial (Alg. 2) or the parallel recursive algorithm (Alg. 3).
    pub algorithm: FiberAlgorithm,
    /// ℓ_max of the parallel algorithm (the original's `maxLevel`): the job needs 8^ℓ ranks.
    pub level: usize,
    /// Elements per subdomain in x and y before the 2× refinement (`nElementsXPerSubdomain`,
    /// settings_generate.py: 4); border points per face nBPX = value + 1, forced odd.
    pub elements_x: usize,
    /// Elements per subdomain in z (`nElementsZPerSubdomain`, settings_generate.py: 50).
    pub elements_z: usize,
    /// Fix and smooth every subdomain slice mesh (`improveMesh`, default true) [seed 1.5.2].
    pub improve_mesh: bool,
    /// Largest number of integration steps per streamline (`maxIterations`, 100 000).
    pub max_steps: usize,
}

impl Default for FiberSpec {
    fn default() -> Self {
        FiberSpec {
            z_range: [72.0, 220.0],
            fibers: 9,
            fine: 0,
            integrator: Integrator::Hybrid,
            step: 0.01,
            boundary: FlowBoundary::Dirichlet,
            // The original's settings_generate.py default; measured on the biceps, 17 × 17:
            // r = 2 halves the length variance of r = 1 (0.041 vs 0.082).
            refinement: 2,
            gradient: GradientSource::Solution,
            element: ElementOrder::Q1,
            element_length: 0.1,
            corner_stretch: false,
            even_spacing: true,
            algorithm: FiberAlgorithm::Serial,
            level: 1,
            elements_x: 4,
            elements_z: 50,
            improve_mesh: true,
            max_steps: 100_000,
        }
    }
}

impl FiberSpec {
    /// MPI ranks the job needs: 1 for the serial algorithm, 8^ℓ for the parallel one.
    pub fn ranks_needed(&self) -> usize {
        match self.algorithm {
            FiberAlgorithm::Serial => 1,
            FiberAlgorithm::Parallel => 8usize.saturating_pow(self.level.min(20) as u32),
        }
    }

    /// Border points per subdomain face, nBPX = elements_x + 1 forced odd (reference §2.2).
    pub fn border_points_x(&self) -> usize {
        let n = self.elements_x + 1;
        2 * (n / 2) + 1
    }

    /// Fibers per direction in the file with the boundary layer: N for the serial algorithm;
    /// 2^ℓ·(nFibersX − 1) + 1 with nFibersX = (nBPXNew − 1)·m + nBPXNew, nBPXNew = 2·nBPX − 1
    /// for the parallel one (reference §2.2, seed Table 1.2: (ℓ, m) = (1, 0) → 17).
    pub fn fibers_with_boundary(&self) -> usize {
        match self.algorithm {
            FiberAlgorithm::Serial => self.fibers,
            FiberAlgorithm::Parallel => {
                let new = 2 * self.border_points_x() - 1;
                let per_subdomain = (new - 1) * self.fine + new;
                (1usize << self.level.min(20)) * (per_subdomain - 1) + 1
            }
        }
    }
}

impl LayersSpec {
    /// Slices of a tendon over `z` at the muscle mesh's slice spacing (odd, at least 3: the
    /// layers builder's count); `None` for a degenerate muscle range.
    pub fn tendon_slices(&self, mesh: &MeshSpec, z: [f64; 2]) -> Option<usize> {
        let [m0, m1] = mesh.z_range;
        let dz = (m1 - m0) / (mesh.slices.max(2) - 1) as f64;
        let n = ((z[1] - z[0]) / dz).round();
        (dz.is_finite() && dz > 0.0 && n.is_finite())
            .then(|| (n.clamp(0.0, 1e15) as usize).max(2) / 2 * 2 + 1)
    }
}

impl FiberSpec {
    fn check(&self, c: &mut Checker) {
        let [lo, hi] = self.z_range;
        let ok = c.finite("fibers.z_range[0]", lo) & c.finite("fibers.z_range[1]", hi);
        if ok && lo >= hi {
            c.fail("fibers.z_range", format!("[{lo}, {hi}]"), BELOW);
        }
        if self.algorithm == FiberAlgorithm::Parallel {
            self.check_parallel(c);
        } else if self.fibers < 3 || self.fibers > limits::FIBERS || self.fibers % 2 == 0 {
            c.fail(
                "fibers.fibers",
                self.fibers,
                format!("an odd integer in [3, {}]", limits::FIBERS),
            );
        } else if self.fine > 0
            && (self.fine >= self.fibers
                || (self.fibers - 1) % (self.fine + 1) != 0
                || (self.fibers - 1) / (self.fine + 1) < 2)
        {
            c.fail(
                "fibers.fine",
                self.fine,
                format!(
                    "fibers.fine + 1 must divide fibers.fibers − 1 = {} and leave at least 3 traced \
                     key fibers per direction ((fibers.fibers − 1)/(fibers.fine + 1) ≥ 2): {}",
                    self.fibers - 1,
                    fine_choices(self.fibers)
                ),
            );
        }
        if !(self.step.is_finite() && self.step > 0.0 && self.step <= 1e6) {
            c.fail("fibers.step", self.step, "a positive step length in surface units");
        }
        if self.refinement == 0 || self.refinement > limits::REFINEMENT {
            c.fail(
                "fibers.refinement",
                self.refinement,
                format!("an integer in [1, {}]", limits::REFINEMENT),
            );
        }
        let len = hi - lo;
        if self.max_steps == 0 {
            c.fail("fibers.max_steps", self.max_steps, "at least 1");
        } else if ok
            && len > 0.0
            && self.integrator != Integrator::Rk45
            && self.step.is_finite()
            && self.step > 0.0
            && self.step * (self.max_steps as f64) < len
        {
            // Fixed steps: max_steps · step is the longest streamline; one shorter than the
            // fibers' z-extent cannot reach the far end plane, so every fiber would fail after
            // all the stepping (`--step 1e-9` ran for minutes before).
            c.fail(
                "fibers.step",
                self.step,
                format!(
                    "with fibers.max_steps = {} the longest streamline is {:.3e}, shorter than \
                     the fibers' z-extent {len}; use fibers.step ≥ {:.3e}, raise fibers.max_steps \
                     to ≥ {:.0}, or fibers.integrator = rk45",
                    self.max_steps,
                    self.step * self.max_steps as f64,
                    1.05 * len / self.max_steps as f64,
                    (1.05 * len / self.step).ceil()
                ),
            );
        }
        if !(self.element_length.is_finite() && self.element_length > 0.0) {
            c.fail("fibers.element_length", self.element_length, "a positive length");
        } else if ok && len > 0.0 && self.element_length > len / 2.0 {
            c.fail(
                "fibers.element_length",
                self.element_length,
                format!("at most half the fibers' z-extent {len} (at least 3 points per fiber)"),
            );
        } else if ok && len > 0.0 && len / self.element_length > limits::POINTS_PER_FIBER as f64 {
            c.fail(
                "fibers.element_length",
                self.element_length,
                format!(
                    "at most {} points per fiber: a length ≥ {}",
                    limits::POINTS_PER_FIBER,
                    len / limits::POINTS_PER_FIBER as f64
                ),
            );
        }
    }
}

impl FiberSpec {
    /// The parallel algorithm's options. `fibers` is derived there
    /// ([`FiberSpec::fibers_with_boundary`]); the default 9 stands for "derived", any other
    /// value must equal the derived count (an inconsistent value is refused, not ignored).
    fn check_parallel(&self, c: &mut Checker) {
        if self.level > 3 {
            c.fail("fibers.level", self.level, "an integer in [0, 3] (8^level MPI ranks)");
        }
        if !(2..=64).contains(&self.elements_x) {
            c.fail("fibers.elements_x", self.elements_x, "an integer in [2, 64]");
        }
        if !(2..=2000).contains(&self.elements_z) {
            c.fail("fibers.elements_z", self.elements_z, "an integer in [2, 2000]");
        }
        if self.fine > 64 {
            c.fail("fibers.fine", self.fine, "an integer in [0, 64]");
        }
        if self.level <= 3 && (2..=64).contains(&self.elements_x) && self.fine <= 64 {
            let derived = self.fibers_with_boundary();
            if derived > limits::FIBERS {
                c.fail(
                    "fibers.fine",
                    self.fine,
                    format!(
                        "at most {} fibers per direction; these options give {derived}",
                        limits::FIBERS
                    ),
                );
            } else if self.fibers != 9 && self.fibers != derived {
                c.fail(
                    "fibers.fibers",
                    self.fibers,
                    format!(
                        "the parallel algorithm derives N = 2^level·(nBPXNew − 1)·(fine + 1) + 1 = \
                         {derived} for these options; leave fibers at its default or set {derived}"
                    ),
                );
            }
        }
    }
}

/// A whole job as submitted: where the surface comes from and what to build from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// The surface: a path to an STL file for local runs (relative to the spec file), or an
    /// uploaded surface's id on the service.
    pub surface: String,
    #[serde(default)]
    pub surface_options: SurfaceSpec,
    #[serde(default)]
    pub mesh: MeshSpec,
    #[serde(default)]
    pub output: OutputSpec,
    /// Fibers in the mesh (Alg. 2); `None`: the 3D mesh only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fibers: Option<FiberSpec>,
    /// Mesh a spline fit of the surface instead of the surface itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spline: Option<SplineSpec>,
    /// Tendon and fat-layer meshes with the muscle mesh.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layers: Option<LayersSpec>,
}

/// One problem found in a spec: which field, what it holds, what is allowed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FieldError {
    /// Dotted path of the field, e.g. `mesh.grid`.
    pub field: String,
    /// The offending value as written.
    pub value: String,
    /// What would be accepted.
    pub allowed: String,
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {}: {}", self.field, self.value, self.allowed)
    }
}

/// All problems of a spec at once, so a user fixes them in one round.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, Serialize, Deserialize)]
pub struct SpecError {
    pub errors: Vec<FieldError>,
}

impl fmt::Display for SpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "invalid job spec:")?;
        for e in &self.errors {
            write!(f, "\n  {e}")?;
        }
        Ok(())
    }
}

/// Bounds of the numeric fields. They keep a job within what one machine can mesh and what
/// the algorithms are defined for.
pub mod limits {
    /// Slices: at least the two end planes; at most one per 0.01 mm of a 10 m muscle.
    pub const SLICES: (usize, usize) = (2, 100_000);
    /// Boundary points: fewer than 8 cannot describe a cross-section.
    pub const POINTS_PER_RING: (usize, usize) = (8, 100_000);
    /// Grid nodes per direction: 3 is the smallest grid with an interior node.
    pub const GRID: (usize, usize) = (3, 2_001);
    /// Fibers per direction.
    pub const FIBERS: usize = 4_097;
    /// Refinement factor of the Laplace mesh.
    pub const REFINEMENT: usize = 16;
    /// Points per fiber.
    pub const POINTS_PER_FIBER: usize = 1_000_000;
    /// Largest absolute coordinate / scale accepted.
    pub const COORDINATE: f64 = 1e9;
    /// Rings of a spline fit: at least its 9 control points along the muscle.
    pub const SPLINE_RINGS: (usize, usize) = (9, 1000);
    /// Points per ring of a spline fit: at least its 8 control points around.
    pub const SPLINE_POINTS: (usize, usize) = (8, 1000);
}

/// What a reversed or empty range is told.
const BELOW: &str = "the bottom must lie below the top";

/// The values of `fibers.fine` that suit `fibers` fibers per direction.
fn fine_choices(fibers: usize) -> String {
    let ok: Vec<String> = (0..fibers)
        .filter(|m| (fibers - 1) % (m + 1) == 0 && (fibers - 1) / (m + 1) >= 2)
        .map(|m| m.to_string())
        .collect();
    format!("one of {}", ok.join(", "))
}

/// Every field path of a job spec (`mesh.slices`, `fibers.step`, …), taken from the
/// serialized spec with every optional section present; messages name fields by these.
pub fn field_paths() -> Vec<String> {
    fn walk(prefix: &str, v: &serde_json::Value, out: &mut Vec<String>) {
        if let serde_json::Value::Object(map) = v {
            for (k, child) in map {
                let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                walk(&path, child, out);
                out.push(path);
            }
        }
    }
    let mut spec = JobSpec::new("s");
    spec.fibers = Some(FiberSpec::default());
    spec.spline = Some(SplineSpec::default());
    spec.layers = Some(LayersSpec::default());
    let mut value = serde_json::to_value(&spec).expect("a spec always serializes");
    // Optional fields serialize as null: give them a value so that they are listed.
    value["surface_options"]["rotate"] = serde_json::json!([0, 0, 0]);
    let mut out = Vec::new();
    walk("", &value, &mut out);
    out
}

struct Checker {
    errors: Vec<FieldError>,
}

impl Checker {
    fn fail(&mut self, field: &str, value: impl fmt::Display, allowed: impl Into<String>) {
        self.errors.push(FieldError {
            field: field.to_string(),
            value: value.to_string(),
            allowed: allowed.into(),
        });
    }

    fn range(&mut self, field: &str, value: usize, (lo, hi): (usize, usize)) {
        if value < lo || value > hi {
            self.fail(field, value, format!("an integer in [{lo}, {hi}]"));
        }
    }

    fn finite(&mut self, field: &str, value: f64) -> bool {
        if !value.is_finite() || value.abs() > limits::COORDINATE {
            self.fail(
                field,
                value,
                format!("a finite number with magnitude ≤ {:e}", limits::COORDINATE),
            );
            return false;
        }
        true
    }
}

impl SurfaceSpec {
    fn check(&self, c: &mut Checker) {
        if c.finite("surface_options.scale", self.scale) && self.scale <= 0.0 {
            c.fail("surface_options.scale", self.scale, "a positive factor (e.g. 0.1 for mm → cm)");
        }
        for (i, t) in self.translate.iter().enumerate() {
            c.finite(&format!("surface_options.translate[{i}]"), *t);
        }
        if let Some(r) = self.rotate {
            for (i, a) in r.iter().enumerate() {
                c.finite(&format!("surface_options.rotate[{i}]"), *a);
            }
        }
    }
}

impl MeshSpec {
    /// Checks every field; see [`JobSpec::validate`].
    pub fn validate(&self) -> Result<(), SpecError> {
        let mut c = Checker { errors: Vec::new() };
        self.check(&mut c);
        if c.errors.is_empty() { Ok(()) } else { Err(SpecError { errors: c.errors }) }
    }

    fn check(&self, c: &mut Checker) {
        let [lo, hi] = self.z_range;
        let ok = c.finite("mesh.z_range[0]", lo) & c.finite("mesh.z_range[1]", hi);
        if ok && lo >= hi {
            c.fail("mesh.z_range", format!("[{lo}, {hi}]"), BELOW);
        }
        c.range("mesh.slices", self.slices, limits::SLICES);
        c.range("mesh.points_per_ring", self.points_per_ring, limits::POINTS_PER_RING);
        c.range("mesh.grid", self.grid, limits::GRID);
        if let Some(x) = self.start_x {
            c.finite("mesh.start_x", x);
        }
        if self.points_per_ring >= limits::POINTS_PER_RING.0
            && self.grid >= limits::GRID.0
            && self.points_per_ring < 4 * (self.grid - 1)
            && matches!(self.domain, Domain::Square1 | Domain::Square2 | Domain::Circle2)
        {
            c.fail(
                "mesh.points_per_ring",
                self.points_per_ring,
                format!(
                    "at least 4·(mesh.grid − 1) = {} boundary points for a {}×{} grid, so that \
                     every boundary grid node has its own boundary point",
                    4 * (self.grid - 1),
                    self.grid,
                    self.grid
                ),
            );
        }
    }
}

impl JobSpec {
    /// A spec for `surface` with every other field at its default.
    pub fn new(surface: impl Into<String>) -> JobSpec {
        JobSpec {
            surface: surface.into(),
            surface_options: SurfaceSpec::default(),
            mesh: MeshSpec::default(),
            output: OutputSpec::default(),
            fibers: None,
            spline: None,
            layers: None,
        }
    }

    /// Parses a spec from JSON; unknown fields are rejected so that typos do not pass silently.
    pub fn from_json(text: &str) -> Result<JobSpec, serde_json::Error> {
        serde_json::from_str(text)
    }

    /// The spec as pretty JSON (all defaults written out: the resolved spec).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a spec always serializes")
    }

    /// Checks every field and returns all problems at once.
    pub fn validate(&self) -> Result<(), SpecError> {
        let mut c = Checker { errors: Vec::new() };
        if self.surface.trim().is_empty() {
            c.fail("surface", "\"\"", "a path to an STL file or an uploaded surface id");
        }
        self.surface_options.check(&mut c);
        self.mesh.check(&mut c);
        if let Some(f) = &self.fibers {
            f.check(&mut c);
            // A step longer than an element's height skips elements: the tracer refuses it
            // after meshing and solving; refuse it here, before any work.
            let height = (f.z_range[1] - f.z_range[0])
                / ((self.mesh.slices.max(2) - 1) as f64 * f.refinement.max(1) as f64);
            if f.step.is_finite() && height.is_finite() && height > 0.0 && f.step > height {
                c.fail(
                    "fibers.step",
                    f.step,
                    format!(
                        "at most the element height of the refined mesh, (top − bottom)/((mesh.slices \
                         − 1)·fibers.refinement) = {height:.4}; a longer step skips elements"
                    ),
                );
            }
            // The 3D mesh of a fiber job spans the fibers' z-range; a different mesh.z_range
            // would be ignored, so it is refused (the default counts as not given).
            let z = self.mesh.z_range;
            if z != MeshSpec::default().z_range && z != f.z_range {
                c.fail(
                    "mesh.z_range",
                    format!("[{}, {}]", z[0], z[1]),
                    format!(
                        "in a fiber job the 3D mesh spans fibers.z_range = [{}, {}]; leave \
                         mesh.z_range out or set it equal",
                        f.z_range[0], f.z_range[1]
                    ),
                );
            }
        }
        if let Some(sp) = &self.spline {
            let [lo, hi] = sp.z_range;
            if c.finite("spline.z_range[0]", lo) & c.finite("spline.z_range[1]", hi) && lo >= hi {
                c.fail("spline.z_range", format!("[{lo}, {hi}]"), BELOW);
            }
            // The fit's control points (9 along the muscle, 8 around for the periodic and
            // the triple-wrap fit, 9 for the plain one over points + 1 data points) need as
            // many data points: fewer failed inside the fit.
            c.range("spline.rings", sp.rings, limits::SPLINE_RINGS);
            c.range("spline.points", sp.points, limits::SPLINE_POINTS);
        }
        if let Some(l) = &self.layers {
            for (name, r) in [
                ("layers.distal", l.distal),
                ("layers.proximal", l.proximal),
                ("layers.heads", l.heads),
            ] {
                if let Some([lo, hi]) = r {
                    if c.finite(&format!("{name}[0]"), lo) & c.finite(&format!("{name}[1]"), hi)
                        && lo >= hi
                    {
                        c.fail(name, format!("[{lo}, {hi}]"), BELOW);
                    } else if let Some(n) = l.tendon_slices(&self.mesh, [lo, hi]) {
                        // A tendon is sliced at the muscle's spacing.
                        if n > limits::SLICES.1 {
                            let [m0, m1] = self.mesh.z_range;
                            let dz = (m1 - m0) / (self.mesh.slices.max(2) - 1) as f64;
                            c.fail(
                                name,
                                format!("[{lo}, {hi}]"),
                                format!(
                                    "at the muscle's slice spacing {dz:.4} this tendon needs {n} \
                                     slices, more than {}; a tendon at most {:.1} long",
                                    limits::SLICES.1,
                                    dz * (limits::SLICES.1 - 1) as f64
                                ),
                            );
                        }
                    }
                }
            }
            if !(l.fat_thickness.is_finite() && l.fat_thickness >= 0.0) {
                c.fail(
                    "layers.fat_thickness",
                    l.fat_thickness,
                    "a thickness ≥ 0 (0: no fat layer)",
                );
            }
            c.range("layers.fat_layers", l.fat_layers, (1, 100));
        }
        if let Some(t) = self.output.timestamp {
            if !(0..=i64::from(i32::MAX)).contains(&t) {
                c.fail("output.timestamp", t, format!("Unix seconds in [0, {}]", i32::MAX));
            }
        }
        if c.errors.is_empty() { Ok(()) } else { Err(SpecError { errors: c.errors }) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_spec_is_valid_and_round_trips() {
        let spec = JobSpec::new("muscle.stl");
        spec.validate().unwrap();
        let back = JobSpec::from_json(&spec.to_json()).unwrap();
        assert_eq!(back, spec);
    }

    #[test]
    fn minimal_json_takes_defaults() {
        let spec = JobSpec::from_json(
            r#"{"surface": "a.stl", "mesh": {"grid": 7, "points_per_ring": 24}}"#,
        )
        .unwrap();
        assert_eq!(spec.mesh.grid, 7);
        assert_eq!(spec.mesh.slices, 43);
        spec.validate().unwrap();
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let err = JobSpec::from_json(r#"{"surface": "a.stl", "mesh": {"gird": 7}}"#).unwrap_err();
        assert!(err.to_string().contains("gird"), "{err}");
    }

    #[test]
    fn every_bad_field_is_named() {
        let mut spec = JobSpec::new("a.stl");
        spec.mesh.grid = 2;
        spec.mesh.points_per_ring = 3;
        spec.mesh.z_range = [10.0, f64::NAN];
        spec.surface_options.scale = -1.0;
        let err = spec.validate().unwrap_err();
        let fields: Vec<&str> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(
            fields,
            ["surface_options.scale", "mesh.z_range[1]", "mesh.points_per_ring", "mesh.grid"]
        );
        assert!(err.to_string().contains("mesh.grid = 2: an integer in [3, 2001]"), "{err}");
    }

    #[test]
    fn too_few_boundary_points_for_the_grid() {
        let mut spec = JobSpec::new("a.stl");
        spec.mesh.grid = 21;
        spec.mesh.points_per_ring = 40;
        let err = spec.validate().unwrap_err();
        assert_eq!(err.errors[0].field, "mesh.points_per_ring");
        assert!(err.errors[0].allowed.contains("80"));
    }

    #[test]
    fn a_fiber_job_refuses_a_conflicting_mesh_z_range_and_a_step_longer_than_an_element() {
        let mut spec = JobSpec::new("a.stl");
        spec.fibers = Some(FiberSpec::default());
        spec.validate().unwrap();
        spec.mesh.z_range = spec.fibers.as_ref().unwrap().z_range;
        spec.validate().unwrap();
        spec.mesh.z_range = [50.0, 250.0];
        let err = spec.validate().unwrap_err();
        assert_eq!(err.errors[0].field, "mesh.z_range");
        assert!(err.errors[0].allowed.contains("fibers.z_range = [72, 220]"), "{err}");
        spec.mesh.z_range = MeshSpec::default().z_range;
        spec.fibers.as_mut().unwrap().step = 50.0;
        let err = spec.validate().unwrap_err();
        assert_eq!(err.errors[0].field, "fibers.step");
        assert!(err.errors[0].allowed.contains("1.7619"), "{err}");
    }

    #[test]
    fn field_paths_list_every_field() {
        let paths = field_paths();
        for p in ["mesh.slices", "fibers.fine", "layers.fat_thickness", "surface_options.rotate"] {
            assert!(paths.iter().any(|x| x == p), "{p} missing");
        }
    }

    #[test]
    fn enum_names_parse() {
        for t in Triangulation::ALL {
            assert_eq!(t.name().parse::<Triangulation>().unwrap(), t);
        }
        for d in Domain::ALL {
            assert_eq!(d.name().parse::<Domain>().unwrap(), d);
        }
        assert!("square3".parse::<Domain>().unwrap_err().contains("circle2"));
    }
}
