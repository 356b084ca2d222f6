//! Synthetic muscle surfaces: closed, outward-oriented, 2-manifold triangulated tubes along z
//! with planar caps, with an analytic cross-section to compare meshes against. Fixtures for
//! tests, benchmarks and the README's demo.
//!
//! The cross-section at height z is a polar curve around the centre c(z) = tilt·z:
//!
//! ```text
//! q(z, θ) = c(z) + s(z)·ρ(z, θ − τ(z))·(cos θ, sin θ)
//! c(z)    = tilt·z + bend·sin(πz/L)²                   the axis: tilted, optionally bent
//! s(z)    = r_end + (1 − r_end)·sin(πz/L)^p            fusiform profile, s(0) = s(L) = r_end
//! τ(z)    = twist·z/L                                  the shape rotates with z
//! ρ(z, φ) = ρ_e(z, φ)·(1 − κ·((1 + sin φ)/2)^4)·(1 − d·G(φ − φ_g, σ))·(1 + h·G(φ − φ_h, σ_h))
//! ρ_e     = a(z)·b(z) / √((b(z)·cos φ)² + (a(z)·sin φ)²)  the ellipse, half-axes a (x), b (y)
//! a(z)    = a·(1 − w_x·W(z)),  b(z) = b·(1 − w_y·W(z)),  W(z) = exp(−((z/L − z_w)/σ_w)²)
//! G(ψ, σ) = exp((cos ψ − 1)/σ²)
//! ```
//!
//! κ (`concavity`) pushes in the +y side (a bean, a kidney for large κ); the groove is a
//! periodic Gaussian (von Mises) dent G of relative depth d and width σ centred at φ_g; the
//! horn a bump of relative height h, width σ_h at φ_h; the waist W narrows and flattens the
//! section around z_w·L. With κ < 1 and d < 1, ρ > 0, so every cross-section is a simple
//! closed curve, star-shaped w.r.t. c(z): each ray from c(z) meets it once. Sampling θ
//! uniformly therefore gives rings whose fan from c(z) is a valid triangulation, however
//! concave the curve.
//!
//! Besides the five everyday presets, [`HARD_NAMES`] are the shapes that break naive meshers
//! (issue 9): a kidney section with a horn beside its notch, a deep narrow groove, a strongly
//! bent axis, a flattening with a waist, and a flat section that turns half around along z.

use crate::geom::{Point2, Point3};
use crate::surface::Surface;
use std::f64::consts::{PI, TAU};

/// The shape of a synthetic muscle. Lengths in mm, angles in radians.
#[derive(Debug, Clone, PartialEq)]
pub struct MuscleShape {
    /// The muscle spans z ∈ [0, length], mm.
    pub length: f64,
    /// Belly half-axis in x at mid height (before concavity and groove), mm.
    pub radius_x: f64,
    /// Belly half-axis in y at mid height, mm.
    pub radius_y: f64,
    /// r_end ∈ (0, 1]: radius at the ends relative to the belly; 1 gives a cylinder.
    pub end_radius_fraction: f64,
    /// p > 0 in the profile s(z) = r_end + (1 − r_end)·sin(πz/L)^p; larger is more bulbous.
    pub profile_exponent: f64,
    /// The centre moves by (tilt[0]·z, tilt[1]·z): a tilted axis (dimensionless slopes).
    pub tilt: [f64; 2],
    /// κ ∈ [0, 1): 0 is an ellipse, > 0 pushes in the +y side (bean-shaped, concave).
    pub concavity: f64,
    /// An optional narrow indentation, like the biceps' humerus groove.
    pub groove: Option<Groove>,
    /// Rotation of the cross-section over the whole length, radians.
    pub twist: f64,
    /// A narrow bump: ρ is multiplied by 1 + depth·G(φ − angle, width) (`depth` = its height
    /// relative to the local radius, ≥ 0).
    pub horn: Option<Groove>,
    /// Bend of the axis: the centre moves by bend·sin(πz/L)² on top of the tilt, mm.
    pub bend: [f64; 2],
    /// A narrowing and flattening of the section around one height.
    pub waist: Option<Waist>,
}

/// A waist: the half-axes shrink by the fractions `narrowing` ([x, y], each in [0, 1)) at
/// z = position·L, with a Gaussian profile of width `width`·L.
#[derive(Debug, Clone, PartialEq)]
pub struct Waist {
    /// Height of the narrowest section as a fraction of the length.
    pub position: f64,
    /// Gaussian width as a fraction of the length, > 0.
    pub width: f64,
    /// Fractions of the x and y half-axes removed at the waist, in [0, 1).
    pub narrowing: [f64; 2],
}

/// A narrow dent in the cross-section: ρ is multiplied by 1 − depth·exp((cos(φ − angle) − 1)/width²).
#[derive(Debug, Clone, PartialEq)]
pub struct Groove {
    /// Direction of the groove centre in the (untwisted) cross-section, radians from +x.
    pub angle: f64,
    /// Angular width σ > 0, radians (the Gaussian's standard deviation for small σ).
    pub width: f64,
    /// Depth d ∈ [0, 1) as a fraction of the local radius.
    pub depth: f64,
}

/// How finely [`MuscleShape::surface`] samples the shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Resolution {
    /// Vertices per ring (≥ 3), uniform in θ starting at θ = 0.
    pub around: usize,
    /// Rings (≥ 2), at equally spaced heights from z = 0 to z = length.
    pub along: usize,
}

impl Default for Resolution {
    /// 64 × 61: edges of about 2–5 mm on the fusiform preset, close to the real biceps (ref §7).
    fn default() -> Self {
        Resolution { around: 64, along: 61 }
    }
}

/// Why a shape or resolution cannot be generated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SynthError {
    #[error("shape parameter {field} = {value} is invalid: it must be {expected}")]
    InvalidShape { field: &'static str, value: f64, expected: &'static str },
    #[error("resolution {field} = {value} is too small: at least {min}")]
    InvalidResolution { field: &'static str, value: usize, min: usize },
}

/// The everyday presets.
pub const PRESET_NAMES: [&str; 5] = ["fusiform", "elliptic", "concave", "tilted", "grooved"];

/// The hard presets (issue 9): kidney section with a horn and a notch, a deep groove, a
/// strong bend, a flattening with a waist, a section that turns along z.
pub const HARD_NAMES: [&str; 5] = ["kidney", "deep-groove", "bent", "waisted", "twisted"];

/// Every name accepted by [`MuscleShape::named`]: [`PRESET_NAMES`] then [`HARD_NAMES`].
pub const ALL_NAMES: [&str; 10] = [
    "fusiform",
    "elliptic",
    "concave",
    "tilted",
    "grooved",
    "kidney",
    "deep-groove",
    "bent",
    "waisted",
    "twisted",
];

/// Exponent of the bean term ((1 + sin φ)/2)^4: wide enough to read as a bean, narrow enough
/// that κ ≥ 0.2 already makes the +y side concave (curvature changes sign where ρ'' > ρ).
const BEAN_EXPONENT: i32 = 4;

/// Periodic trapezoid points for ½∮ρ² dφ. The integrand is smooth and periodic, so the rule
/// converges geometrically; 4096 points put the error far below 1e-12 relative for grooves
/// down to σ = 0.05 rad.
const AREA_QUADRATURE_POINTS: usize = 4096;

/// Composite Simpson intervals for ∫ area dz in [`MuscleShape::volume`]; with p ≥ 1 the
/// error is below 1e-8 relative (checked against the closed form for p = 2).
const VOLUME_QUADRATURE_INTERVALS: usize = 4000;

/// Simpson intervals for the volume of a waisted shape: 400 put the error below 1e-8
/// relative for waists of width ≥ 0.05·L.
const WAIST_VOLUME_INTERVALS: usize = 400;

impl MuscleShape {
    /// Biceps-like: 300 mm long, belly half-axes 25 × 20 mm, r_end 0.35, p = 1.5, straight.
    pub fn fusiform() -> Self {
        MuscleShape {
            length: 300.0,
            radius_x: 25.0,
            radius_y: 20.0,
            end_radius_fraction: 0.35,
            profile_exponent: 1.5,
            tilt: [0.0, 0.0],
            concavity: 0.0,
            groove: None,
            twist: 0.0,
            horn: None,
            bend: [0.0, 0.0],
            waist: None,
        }
    }

    /// An elliptic cylinder, 200 mm long, half-axes 25 × 15 mm: area π·a·b at every height.
    pub fn elliptic() -> Self {
        MuscleShape {
            length: 200.0,
            radius_x: 25.0,
            radius_y: 15.0,
            end_radius_fraction: 1.0,
            ..Self::fusiform()
        }
    }

    /// The fusiform muscle with a bean-shaped (concave) cross-section, κ = 0.3.
    pub fn concave() -> Self {
        MuscleShape { concavity: 0.3, ..Self::fusiform() }
    }

    /// The fusiform muscle on a tilted axis with the biceps' slopes (its slice centroid
    /// moves by (46, 38) mm over 215 mm, ref §7) and a quarter-turn twist.
    pub fn tilted() -> Self {
        MuscleShape { tilt: [0.21, 0.18], twist: 0.5 * PI, ..Self::fusiform() }
    }

    /// Like the biceps: tilted axis and a humerus groove on the −y side (σ = 0.3 rad,
    /// 30 % deep).
    pub fn grooved() -> Self {
        MuscleShape {
            tilt: [0.21, 0.18],
            groove: Some(Groove { angle: -0.5 * PI, width: 0.3, depth: 0.3 }),
            ..Self::fusiform()
        }
    }

    /// A kidney: strong bean concavity (κ = 0.6) with a narrow horn (35 % high, σ = 0.15 rad)
    /// beside the notch, on a tilted axis, turning by 0.3 rad.
    pub fn kidney() -> Self {
        MuscleShape {
            concavity: 0.6,
            horn: Some(Groove { angle: 0.5 * PI + 0.75, width: 0.15, depth: 0.35 }),
            tilt: [0.15, 0.1],
            twist: 0.3,
            ..Self::fusiform()
        }
    }

    /// A deep narrow groove: 60 % deep, σ = 0.15 rad, on the −y side of a tilted muscle.
    pub fn deep_groove() -> Self {
        MuscleShape {
            groove: Some(Groove { angle: -0.5 * PI, width: 0.15, depth: 0.6 }),
            tilt: [0.21, 0.18],
            ..Self::fusiform()
        }
    }

    /// A strongly bent axis: the centre swings 60 mm in x and 30 mm in y at mid length
    /// (slopes up to 0.63 against the z axis), with a grooved section.
    pub fn bent() -> Self {
        MuscleShape {
            bend: [60.0, 30.0],
            groove: Some(Groove { angle: -0.5 * PI, width: 0.3, depth: 0.3 }),
            ..Self::fusiform()
        }
    }

    /// A flattening with a waist: 30 × 12 mm half-axes, narrowed by 30 % in x and 55 % in y
    /// around 60 % of the length, slightly concave.
    pub fn waisted() -> Self {
        MuscleShape {
            radius_x: 30.0,
            radius_y: 12.0,
            concavity: 0.25,
            waist: Some(Waist { position: 0.6, width: 0.12, narrowing: [0.3, 0.55] }),
            ..Self::fusiform()
        }
    }

    /// A flat, grooved section (30 × 12 mm) that turns by π along the length.
    pub fn twisted() -> Self {
        MuscleShape {
            radius_x: 30.0,
            radius_y: 12.0,
            twist: PI,
            groove: Some(Groove { angle: 0.5 * PI, width: 0.3, depth: 0.3 }),
            ..Self::fusiform()
        }
    }

    /// The preset called `name` (one of [`ALL_NAMES`]).
    pub fn named(name: &str) -> Option<Self> {
        match name {
            "fusiform" => Some(Self::fusiform()),
            "elliptic" => Some(Self::elliptic()),
            "concave" => Some(Self::concave()),
            "tilted" => Some(Self::tilted()),
            "grooved" => Some(Self::grooved()),
            "kidney" => Some(Self::kidney()),
            "deep-groove" => Some(Self::deep_groove()),
            "bent" => Some(Self::bent()),
            "waisted" => Some(Self::waisted()),
            "twisted" => Some(Self::twisted()),
            _ => None,
        }
    }

    /// Checks that the shape and resolution give a closed, star-shaped tube: positive
    /// finite sizes, r_end ∈ (0, 1], p > 0, κ ∈ [0, 1), groove depth ∈ [0, 1) and width > 0,
    /// at least 3 × 2 samples.
    pub fn validate(&self, res: Resolution) -> Result<(), SynthError> {
        let g = self.groove.clone().unwrap_or(Groove { angle: 0.0, width: 1.0, depth: 0.0 });
        let h = self.horn.clone().unwrap_or(Groove { angle: 0.0, width: 1.0, depth: 0.0 });
        let w =
            self.waist.clone().unwrap_or(Waist { position: 0.5, width: 1.0, narrowing: [0.0; 2] });
        let checks: [(&'static str, f64, bool, &'static str); 18] = [
            ("length", self.length, self.length > 0.0, "finite and > 0"),
            ("radius_x", self.radius_x, self.radius_x > 0.0, "finite and > 0"),
            ("radius_y", self.radius_y, self.radius_y > 0.0, "finite and > 0"),
            (
                "end_radius_fraction",
                self.end_radius_fraction,
                self.end_radius_fraction > 0.0 && self.end_radius_fraction <= 1.0,
                "in (0, 1]",
            ),
            ("profile_exponent", self.profile_exponent, self.profile_exponent > 0.0, "> 0"),
            ("tilt[0]", self.tilt[0], true, "finite"),
            ("tilt[1]", self.tilt[1], true, "finite"),
            ("concavity", self.concavity, (0.0..1.0).contains(&self.concavity), "in [0, 1)"),
            ("twist", self.twist, true, "finite"),
            ("groove.width", g.width, g.width > 0.0 && g.angle.is_finite(), "> 0 (angle finite)"),
            ("groove.depth", g.depth, (0.0..1.0).contains(&g.depth), "in [0, 1)"),
            ("horn.width", h.width, h.width > 0.0 && h.angle.is_finite(), "> 0 (angle finite)"),
            ("horn.depth", h.depth, h.depth >= 0.0, "≥ 0"),
            ("bend[0]", self.bend[0], true, "finite"),
            ("bend[1]", self.bend[1], true, "finite"),
            ("waist.position", w.position, true, "finite"),
            ("waist.width", w.width, w.width > 0.0, "> 0"),
            (
                "waist.narrowing",
                w.narrowing[0].max(w.narrowing[1]),
                w.narrowing.iter().all(|v| (0.0..1.0).contains(v)),
                "in [0, 1) for x and y",
            ),
        ];
        for (field, value, ok, expected) in checks {
            if !(ok && value.is_finite()) {
                return Err(SynthError::InvalidShape { field, value, expected });
            }
        }
        if res.around < 3 {
            return Err(SynthError::InvalidResolution {
                field: "around",
                value: res.around,
                min: 3,
            });
        }
        if res.along < 2 {
            return Err(SynthError::InvalidResolution { field: "along", value: res.along, min: 2 });
        }
        Ok(())
    }

    /// Centre c(z) = tilt·z + bend·sin(πz/L)² of the cross-section, mm.
    pub fn centre(&self, z: f64) -> Point2 {
        let b = (PI * z / self.length).sin().powi(2);
        Point2::new(self.tilt[0] * z + self.bend[0] * b, self.tilt[1] * z + self.bend[1] * b)
    }

    /// Half-axes (a(z), b(z)) of the ellipse at height z: narrowed by the waist, if any.
    fn half_axes(&self, z: f64) -> (f64, f64) {
        match &self.waist {
            None => (self.radius_x, self.radius_y),
            Some(w) => {
                let g = (-((z / self.length - w.position) / w.width).powi(2)).exp();
                (
                    self.radius_x * (1.0 - w.narrowing[0] * g),
                    self.radius_y * (1.0 - w.narrowing[1] * g),
                )
            }
        }
    }

    /// Profile factor s(z) = r_end + (1 − r_end)·sin(πz/L)^p (z clamped to [0, L]).
    pub fn radius_scale(&self, z: f64) -> f64 {
        let t = (z / self.length).clamp(0.0, 1.0);
        let r = self.end_radius_fraction;
        r + (1.0 - r) * (PI * t).sin().max(0.0).powf(self.profile_exponent)
    }

    /// Polar radius ρ(z, φ) of the unscaled cross-section, mm (see the module formula).
    fn base_radius(&self, z: f64, phi: f64) -> f64 {
        let (a, b) = self.half_axes(z);
        let (s, c) = phi.sin_cos();
        let ellipse = a * b / ((b * c).powi(2) + (a * s).powi(2)).sqrt();
        let bean = 1.0 - self.concavity * (0.5 * (1.0 + s)).powi(BEAN_EXPONENT);
        let groove = self.groove.as_ref().map_or(1.0, |g| {
            1.0 - g.depth * (((phi - g.angle).cos() - 1.0) / (g.width * g.width)).exp()
        });
        let horn = self.horn.as_ref().map_or(1.0, |h| {
            1.0 + h.depth * (((phi - h.angle).cos() - 1.0) / (h.width * h.width)).exp()
        });
        ellipse * bean * groove * horn
    }

    /// The exact boundary point q(z, θ) of the cross-section at height z in direction θ
    /// (radians from +x, seen from +z around the centre c(z)), mm.
    pub fn cross_section(&self, z: f64, theta: f64) -> Point2 {
        let phi = theta - self.twist * z / self.length;
        let r = self.radius_scale(z) * self.base_radius(z, phi);
        self.centre(z) + r * crate::geom::Vector2::new(theta.cos(), theta.sin())
    }

    /// Enclosed area of the cross-section at height z, A(z) = s(z)²·½∮ρ(φ)² dφ, mm²
    /// (periodic trapezoid rule; relative error far below 1e-6).
    pub fn area(&self, z: f64) -> f64 {
        let n = AREA_QUADRATURE_POINTS;
        let h = TAU / n as f64;
        let integral: f64 =
            (0..n).map(|k| self.base_radius(z, k as f64 * h).powi(2)).sum::<f64>() * h;
        self.radius_scale(z).powi(2) * 0.5 * integral
    }

    /// Volume ∫₀ᴸ A(z) dz of the analytic shape, mm³ (composite Simpson rule; with a waist
    /// the area does not factor into s(z)² times a constant, so it is integrated directly on
    /// [`WAIST_VOLUME_INTERVALS`] intervals).
    pub fn volume(&self) -> f64 {
        if self.waist.is_some() {
            let n = WAIST_VOLUME_INTERVALS;
            let h = self.length / n as f64;
            let a = |k: usize| self.area(k as f64 * h);
            let inner: f64 = (1..n).map(|k| if k % 2 == 1 { 4.0 } else { 2.0 } * a(k)).sum();
            return h / 3.0 * (a(0) + inner + a(n));
        }
        let n = VOLUME_QUADRATURE_INTERVALS;
        let h = self.length / n as f64;
        let a0 = self.area(0.5 * self.length) / self.radius_scale(0.5 * self.length).powi(2);
        let s2 = |k: usize| self.radius_scale(k as f64 * h).powi(2);
        let inner: f64 = (1..n).map(|k| if k % 2 == 1 { 4.0 } else { 2.0 } * s2(k)).sum();
        a0 * h / 3.0 * (s2(0) + inner + s2(n))
    }

    /// The tube as an indexed surface: `along` rings of `around` vertices at z_k = k·L/(along−1),
    /// θ_j = 2πj/around (ring k vertex j has index k·around + j), then the bottom and top cap
    /// centres c(0), c(L). Side quads are split along the (k, j)–(k+1, j+1) diagonal; caps are
    /// fans to the centres. Normals point outward. Closed, 2-manifold, χ = 2, for any shape
    /// that passes [`MuscleShape::validate`]; resolutions below 3 × 2 are raised to it.
    pub fn surface(&self, res: Resolution) -> Surface {
        let (m, n) = (res.around.max(3), res.along.max(2));
        let mut vertices = Vec::with_capacity(m * n + 2);
        for k in 0..n {
            let z = self.length * k as f64 / (n - 1) as f64;
            for j in 0..m {
                let q = self.cross_section(z, TAU * j as f64 / m as f64);
                vertices.push(Point3::new(q.x, q.y, z));
            }
        }
        for z in [0.0, self.length] {
            let c = self.centre(z);
            vertices.push(Point3::new(c.x, c.y, z));
        }
        crate::surface::closed_tube(vertices, m, n)
    }

    /// [`MuscleShape::surface`] as a triangle soup (e.g. to write an STL).
    pub fn triangles(&self, res: Resolution) -> Vec<[[f64; 3]; 3]> {
        self.surface(res).to_triangles()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::orient2d;

    fn presets() -> Vec<(&'static str, MuscleShape)> {
        ALL_NAMES.iter().map(|&n| (n, MuscleShape::named(n).unwrap())).collect()
    }

    /// Ring k of a surface built with `res`, projected to the plane.
    fn ring(s: &Surface, res: Resolution, k: usize) -> Vec<Point2> {
        (0..res.around).map(|j| s.vertices[k * res.around + j].xy()).collect()
    }

    #[test]
    fn presets_are_valid_closed_outward_spheres() {
        let res = Resolution::default();
        for (name, shape) in presets() {
            shape.validate(res).unwrap();
            let s = shape.surface(res);
            s.sanity_check().unwrap();
            let t = s.topology();
            assert!(t.closed && t.consistently_oriented, "{name}: {t:?}");
            assert_eq!(t.euler_characteristic, 2, "{name}");
            assert_eq!(t.vertices, res.around * res.along + 2, "{name}");
            assert!(s.signed_volume() > 0.0, "{name}");
            assert_eq!(s.z_range(), (0.0, shape.length), "{name}");
        }
        assert_eq!(MuscleShape::named("pennate"), None);
    }

    #[test]
    fn rings_are_planar_equally_spaced_and_on_the_analytic_curve() {
        let res = Resolution { around: 24, along: 7 };
        for (name, shape) in presets() {
            let s = shape.surface(res);
            for k in 0..res.along {
                let z = shape.length * k as f64 / 6.0;
                for j in 0..res.around {
                    let p = s.vertices[k * res.around + j];
                    assert_eq!(p.z, z, "{name}");
                    let q = shape.cross_section(z, TAU * j as f64 / 24.0);
                    assert!((p.xy() - q).norm() < 1e-12, "{name}");
                }
            }
        }
    }

    #[test]
    fn cross_sections_are_star_shaped_and_the_ends_are_blunt() {
        let res = Resolution { around: 256, along: 11 };
        for (name, shape) in presets() {
            let s = shape.surface(res);
            for k in 0..res.along {
                let z = shape.length * k as f64 / 10.0;
                let c = shape.centre(z);
                let pts = ring(&s, res, k);
                for j in 0..res.around {
                    let fan = orient2d(c, pts[j], pts[(j + 1) % res.around]);
                    assert!(fan > 0.0, "{name}: fan triangle {j} at z = {z}");
                }
                let rmin = pts.iter().map(|p| (p - c).norm()).fold(f64::INFINITY, f64::min);
                assert!(rmin > 0.2 * shape.radius_y * shape.end_radius_fraction, "{name}");
            }
        }
    }

    #[test]
    fn concave_presets_turn_right_somewhere_and_the_others_do_not() {
        let res = Resolution { around: 128, along: 3 };
        for (name, shape) in presets() {
            let pts = ring(&shape.surface(res), res, 1);
            let n = pts.len();
            let right_turns =
                (0..n).filter(|&j| orient2d(pts[(j + n - 1) % n], pts[j], pts[(j + 1) % n]) < 0.0);
            let concave = right_turns.count() > 0;
            let flat = ["fusiform", "elliptic", "tilted"];
            assert_eq!(concave, !flat.contains(&name), "{name}");
        }
    }

    #[test]
    fn area_matches_closed_forms() {
        let e = MuscleShape::elliptic();
        let exact = PI * 25.0 * 15.0;
        for z in [0.0, 50.0, 200.0] {
            assert!((e.area(z) / exact - 1.0).abs() < 1e-12);
        }
        assert!((e.volume() / (exact * 200.0) - 1.0).abs() < 1e-12);
        // Fusiform with p = 2: ∫ (r + (1 − r) sin²)² dz = L·(r² + r(1 − r) + 3(1 − r)²/8).
        let f = MuscleShape { profile_exponent: 2.0, ..MuscleShape::fusiform() };
        let r = f.end_radius_fraction;
        let mean_s2 = r * r + r * (1.0 - r) + 3.0 * (1.0 - r).powi(2) / 8.0;
        let want = PI * 25.0 * 20.0 * 300.0 * mean_s2;
        assert!((f.volume() / want - 1.0).abs() < 1e-8, "{} vs {want}", f.volume());
        // Polygon area of a fine ring converges to A(z).
        let g = MuscleShape::grooved();
        let res = Resolution { around: 4096, along: 3 };
        let ring_area = crate::geom::polygon_area(&ring(&g.surface(res), res, 1));
        assert!((ring_area / g.area(150.0) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn mesh_volume_converges_to_the_integral_of_the_area() {
        for (name, shape) in presets() {
            let exact = shape.volume();
            let errors: Vec<f64> = [8, 16, 32, 64]
                .iter()
                .map(|&m| {
                    let res = Resolution { around: 2 * m, along: m + 1 };
                    (shape.surface(res).signed_volume() / exact - 1.0).abs()
                })
                .collect();
            for w in errors.windows(2) {
                // Second order: each halving of h cuts the error by about 4.
                assert!(w[1] < w[0] / 3.0, "{name}: errors {errors:?}");
            }
            assert!(errors[3] < 2e-3, "{name}: errors {errors:?}");
        }
    }

    #[test]
    fn invalid_shapes_are_errors() {
        let res = Resolution::default();
        let bad = MuscleShape { end_radius_fraction: 0.0, ..MuscleShape::fusiform() };
        assert!(matches!(
            bad.validate(res),
            Err(SynthError::InvalidShape { field: "end_radius_fraction", .. })
        ));
        let bad = MuscleShape { concavity: f64::NAN, ..MuscleShape::fusiform() };
        assert!(bad.validate(res).is_err());
        let mut g = MuscleShape::grooved();
        g.groove.as_mut().unwrap().depth = 1.0;
        assert!(g.validate(res).is_err());
        let tiny = Resolution { around: 2, along: 5 };
        assert!(matches!(
            MuscleShape::fusiform().validate(tiny),
            Err(SynthError::InvalidResolution { field: "around", .. })
        ));
        // Generation clamps instead of failing.
        assert_eq!(MuscleShape::fusiform().surface(tiny).topology().euler_characteristic, 2);
    }

    #[test]
    fn deterministic() {
        let s = MuscleShape::grooved();
        assert_eq!(s.triangles(Resolution::default()), s.triangles(Resolution::default()));
    }
}
