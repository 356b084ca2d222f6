//! Affine transforms of a surface: [`Transform`] (p ↦ L·p + t with plain arrays, so it can be
//! recorded and reversed), rotations by Euler angles or axis–angle like the original's
//! `rotate_stl.py` (ref §4.2), a box crop like `stl_extract_cuboid.py`, and `align_z`: the
//! surface's principal axis rotated onto +z.

use crate::geom::{Point3, Vector3};
use crate::surface::Surface;

/// 3×3 matrices for rotations and the covariance; `geom` has no alias for them, and only
/// this module needs one.
type Matrix3 = nalgebra::Matrix3<f64>;

/// The affine map p ↦ L·p + t. `linear` is row-major: `linear[r][c]` is L_rc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    pub linear: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

impl Default for Transform {
    fn default() -> Self {
        Transform::identity()
    }
}

impl Transform {
    /// L = I, t = 0.
    pub fn identity() -> Transform {
        Transform::from_parts(Matrix3::identity(), Vector3::zeros())
    }

    /// p ↦ s·p + t.
    pub fn scale_translate(scale: f64, translate: [f64; 3]) -> Transform {
        Transform::from_parts(Matrix3::identity() * scale, Vector3::from(translate))
    }

    /// The rotation R about the point c: p ↦ R·(p − c) + c.
    pub fn rotation_about(r: &[[f64; 3]; 3], c: [f64; 3]) -> Transform {
        let m = to_matrix(r);
        let c = Vector3::from(c);
        Transform::from_parts(m, c - m * c)
    }

    fn from_parts(m: Matrix3, t: Vector3) -> Transform {
        Transform { linear: from_matrix(&m), translation: [t.x, t.y, t.z] }
    }

    fn matrix(&self) -> Matrix3 {
        to_matrix(&self.linear)
    }

    /// L·p + t.
    pub fn apply(&self, p: Point3) -> Point3 {
        Point3::from(self.matrix() * p.coords + Vector3::from(self.translation))
    }

    /// det L (negative for a reflection, which reverses triangle orientation).
    pub fn determinant(&self) -> f64 {
        self.matrix().determinant()
    }

    /// The map `self ∘ first`: first `first`, then `self`; L = L_s·L_f, t = L_s·t_f + t_s.
    pub fn compose(&self, first: &Transform) -> Transform {
        let (ls, lf) = (self.matrix(), first.matrix());
        Transform::from_parts(
            ls * lf,
            ls * Vector3::from(first.translation) + Vector3::from(self.translation),
        )
    }

    /// `next ∘ self`: `self` first, then `next`.
    pub fn then(&self, next: &Transform) -> Transform {
        next.compose(self)
    }

    /// p ↦ L⁻¹·(p − t); `None` if L is singular (|det L| ≤ 1e-14·‖L‖³, relative).
    pub fn inverse(&self) -> Option<Transform> {
        let m = self.matrix();
        let scale = m.norm().powi(3);
        let det = m.determinant().abs();
        if !(det.is_finite() && scale.is_finite()) || det <= 1e-14 * scale {
            return None;
        }
        let inv = m.try_inverse()?;
        Some(Transform::from_parts(inv, -(inv * Vector3::from(self.translation))))
    }

    /// The surface with every vertex mapped; if det L < 0 each triangle's vertex order is
    /// reversed so outward normals stay outward.
    pub fn apply_surface(&self, surface: &Surface) -> Surface {
        let vertices = surface.vertices.iter().map(|p| self.apply(*p)).collect();
        let flip = self.determinant() < 0.0;
        let triangles = surface
            .triangles
            .iter()
            .map(|&[a, b, c]| if flip { [a, c, b] } else { [a, b, c] })
            .collect();
        Surface { vertices, triangles }
    }
}

fn to_matrix(a: &[[f64; 3]; 3]) -> Matrix3 {
    Matrix3::from_fn(|r, c| a[r][c])
}

fn from_matrix(m: &Matrix3) -> [[f64; 3]; 3] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// A rotation, as `rotate_stl.py` takes it (ref §4.2). The centre defaults to the vertex
/// centroid of the surface being rotated.
#[derive(Debug, Clone, PartialEq)]
pub enum Rotation {
    /// Angles about x, y, z in degrees; R = Rz(γ)·Ry(β)·Rx(α) (x first).
    Euler { degrees: [f64; 3], center: Option<[f64; 3]> },
    /// Right-handed rotation by `degrees` about `axis` (any non-zero length), Rodrigues:
    /// R = I + sin θ·K + (1 − cos θ)·K², K the cross-product matrix of the unit axis.
    AxisAngle { axis: [f64; 3], degrees: f64, center: Option<[f64; 3]> },
}

impl Rotation {
    /// The rotation matrix (row-major); `None` if an input is not finite or the axis is 0.
    pub fn matrix(&self) -> Option<[[f64; 3]; 3]> {
        let m = match self {
            Rotation::Euler { degrees, .. } => {
                if !degrees.iter().all(|x| x.is_finite()) {
                    return None;
                }
                let [a, b, c] = degrees.map(f64::to_radians);
                let rx = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), a);
                let ry = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), b);
                let rz = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), c);
                (rz * ry * rx).into_inner()
            }
            Rotation::AxisAngle { axis, degrees, .. } => {
                let k = Vector3::from(*axis);
                let n = k.norm();
                if !(n.is_finite() && n > 0.0 && degrees.is_finite()) {
                    return None;
                }
                rodrigues(k / n, degrees.to_radians())
            }
        };
        Some(from_matrix(&m))
    }

    /// The given centre, if any.
    pub fn center(&self) -> Option<[f64; 3]> {
        match self {
            Rotation::Euler { center, .. } | Rotation::AxisAngle { center, .. } => *center,
        }
    }
}

/// R = I + sin θ·K + (1 − cos θ)·K² for the unit axis k.
fn rodrigues(k: Vector3, theta: f64) -> Matrix3 {
    let kx = k.cross_matrix();
    Matrix3::identity() + kx * theta.sin() + kx * kx * (1.0 - theta.cos())
}

/// Mean of the vertices (the origin for none).
pub fn vertex_centroid(surface: &Surface) -> [f64; 3] {
    let n = surface.vertices.len().max(1) as f64;
    let s = surface.vertices.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    [s.x, s.y, s.z]
}

/// Which triangles [`crop_box`] keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CropMode {
    /// The centroid (a + b + c)/3 is in the box (the original's mode 0 uses (a + b + c)/2,
    /// a bug, ref §4.2).
    #[default]
    Centroid,
    /// Some vertex is in the box (mode 1).
    AnyVertex,
    /// The whole triangle (its bounding box) is in the box (mode 2).
    Inside,
}

/// The triangles selected by `mode` for the closed box [min, max], vertices compacted.
pub fn crop_box(surface: &Surface, min: [f64; 3], max: [f64; 3], mode: CropMode) -> Surface {
    let inside = |p: &Point3| (0..3).all(|k| min[k] <= p[k] && p[k] <= max[k]);
    let kept = surface
        .triangles
        .iter()
        .filter(|t| {
            let c = t.map(|v| surface.vertices[v as usize]);
            match mode {
                CropMode::Centroid => {
                    inside(&Point3::from((c[0].coords + c[1].coords + c[2].coords) / 3.0))
                }
                CropMode::AnyVertex => c.iter().any(inside),
                CropMode::Inside => c.iter().all(inside),
            }
        })
        .copied()
        .collect();
    super::compact(&surface.vertices, kept)
}

/// What [`align_z`] measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// The rigid transform applied (rotation about the area centroid).
    pub transform: Transform,
    /// The principal axis before alignment (unit, sign as chosen).
    pub axis: [f64; 3],
    /// Area centroid, the rotation centre.
    pub centroid: [f64; 3],
    /// Eigenvalues of the area-weighted covariance, descending (surface units²).
    pub eigenvalues: [f64; 3],
}

/// Why [`align_z`] cannot align.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlignError {
    #[error("the surface has zero area: no principal axis")]
    ZeroArea,
    #[error(
        "the principal axis is not defined: the two largest covariance eigenvalues \
         {0:.6e} and {1:.6e} are equal within 1e-9 (a rotationally symmetric shape?)"
    )]
    Ambiguous(f64, f64),
}

/// Rotates the surface about its area centroid so that its principal axis becomes +z.
///
/// The covariance is that of the uniform area measure on the triangles:
/// C = (1/A)·Σ_T ∫_T (x − m)(x − m)ᵀ dA with ∫_T x xᵀ dA = A_T/12·(Σᵢ vᵢvᵢᵀ + s sᵀ),
/// s = v₀ + v₁ + v₂; unlike the vertex covariance it does not depend on how finely each part
/// is meshed. The principal axis is the eigenvector e of the largest eigenvalue (the longest
/// extent). Its sign is chosen with e_z > 0 (ties: e_x > 0, then e_y > 0), so a roughly
/// z-aligned muscle keeps its up direction; R is the smallest rotation taking e to +z
/// (Rodrigues about e × z). Returns the transformed surface and the transform, whose
/// [`Transform::inverse`] undoes it.
pub fn align_z(surface: &Surface) -> Result<(Surface, Alignment), AlignError> {
    let (area, m, c) = area_moments(surface);
    if !(area.is_finite() && area > 0.0) {
        return Err(AlignError::ZeroArea);
    }
    let eig = nalgebra::SymmetricEigen::new(c);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let ev = idx.map(|i| eig.eigenvalues[i]);
    if ev[0] - ev[1] <= 1e-9 * ev[0].abs() {
        return Err(AlignError::Ambiguous(ev[0], ev[1]));
    }
    let mut e: Vector3 = eig.eigenvectors.column(idx[0]).into_owned().normalize();
    let key = if e.z.abs() > 1e-12 {
        e.z
    } else if e.x.abs() > 1e-12 {
        e.x
    } else {
        e.y
    };
    if key < 0.0 {
        e = -e;
    }
    let z = Vector3::z();
    let axis = e.cross(&z);
    let angle = axis.norm().atan2(e.dot(&z));
    let r =
        if axis.norm() > 0.0 { rodrigues(axis.normalize(), angle) } else { Matrix3::identity() };
    let transform = Transform::rotation_about(&from_matrix(&r), [m.x, m.y, m.z]);
    let out = transform.apply_surface(surface);
    Ok((
        out,
        Alignment { transform, axis: [e.x, e.y, e.z], centroid: [m.x, m.y, m.z], eigenvalues: ev },
    ))
}

/// (area, area centroid, area-weighted covariance about the centroid). Computed relative to
/// the first vertex, for accuracy far from the origin.
fn area_moments(surface: &Surface) -> (f64, Vector3, Matrix3) {
    let o = surface.vertices.first().map(|p| p.coords).unwrap_or_else(Vector3::zeros);
    let (mut area, mut first, mut second) = (0.0, Vector3::zeros(), Matrix3::zeros());
    for t in &surface.triangles {
        let v = t.map(|i| surface.vertices[i as usize].coords - o);
        let a = 0.5 * (v[1] - v[0]).cross(&(v[2] - v[0])).norm();
        let s = v[0] + v[1] + v[2];
        area += a;
        first += s * (a / 3.0);
        second += (v[0] * v[0].transpose()
            + v[1] * v[1].transpose()
            + v[2] * v[2].transpose()
            + s * s.transpose())
            * (a / 12.0);
    }
    if !(area.is_finite() && area > 0.0) {
        return (0.0, o, Matrix3::zeros());
    }
    let mean = first / area;
    let cov = second / area - mean * mean.transpose();
    (area, mean + o, cov)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{MuscleShape, Resolution};

    fn close(a: [[f64; 3]; 3], b: [[f64; 3]; 3], tol: f64) -> bool {
        (0..3).all(|r| (0..3).all(|c| (a[r][c] - b[r][c]).abs() <= tol))
    }

    #[test]
    fn euler_is_rz_ry_rx_and_axis_angle_agrees() {
        // A single angle about z equals the axis–angle rotation about z.
        let e = Rotation::Euler { degrees: [0.0, 0.0, 90.0], center: None }.matrix().unwrap();
        let a = Rotation::AxisAngle { axis: [0.0, 0.0, 2.0], degrees: 90.0, center: None }
            .matrix()
            .unwrap();
        assert!(close(e, a, 1e-15));
        // x first: Rz(90)·Rx(90) maps y ↦ (Rx) z ↦ (Rz) z.
        let m = Rotation::Euler { degrees: [90.0, 0.0, 90.0], center: None }.matrix().unwrap();
        let y = Transform::rotation_about(&m, [0.0; 3]).apply(Point3::new(0.0, 1.0, 0.0));
        assert!((y - Point3::new(0.0, 0.0, 1.0)).norm() < 1e-15);
        assert!(
            Rotation::AxisAngle { axis: [0.0; 3], degrees: 1.0, center: None }.matrix().is_none()
        );
    }

    #[test]
    fn rotation_round_trip_and_inverse() {
        let r = Rotation::Euler { degrees: [17.0, -33.0, 101.0], center: None }.matrix().unwrap();
        let t = Transform::rotation_about(&r, [3.0, -4.0, 5.0])
            .then(&Transform::scale_translate(0.1, [1.0, 2.0, 3.0]));
        let inv = t.inverse().unwrap();
        let p = Point3::new(36.4, 120.5, -635.0);
        assert!((inv.apply(t.apply(p)) - p).norm() < 1e-12);
        assert!(close(t.compose(&inv).linear, Transform::identity().linear, 1e-14));
        assert!(Transform::scale_translate(0.0, [0.0; 3]).inverse().is_none());
    }

    #[test]
    fn align_z_recovers_the_tilted_axis() {
        let shape = MuscleShape::tilted();
        let soup = shape.triangles(Resolution { around: 48, along: 60 });
        let s = crate::surface::from_triangles(&soup, &Default::default()).unwrap();
        let (aligned, info) = align_z(&s).unwrap();
        let want = Vector3::new(shape.tilt[0], shape.tilt[1], 1.0).normalize();
        let got = Vector3::from(info.axis);
        let angle = got.dot(&want).clamp(-1.0, 1.0).acos().to_degrees();
        // The cross-sections are horizontal, not normal to the axis (a sheared tube), so the
        // principal axis differs slightly from the centre line: 0.33° measured.
        assert!(angle < 1.0, "axis off by {angle}°");
        // After alignment the principal axis is z and the volume is unchanged.
        let (_, again) = align_z(&aligned).unwrap();
        assert!(Vector3::from(again.axis).dot(&Vector3::z()) > 1.0 - 1e-10);
        assert!((aligned.signed_volume() - s.signed_volume()).abs() < 1e-9 * s.signed_volume());
        let back = info.transform.inverse().unwrap().apply_surface(&aligned);
        let err =
            back.vertices.iter().zip(&s.vertices).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        assert!(err < 1e-9, "{err}");
    }

    #[test]
    fn crop_modes() {
        let s = Surface {
            vertices: vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(2.0, 0.0, 0.0),
                Point3::new(0.0, 2.0, 0.0),
            ],
            triangles: vec![[0, 1, 2]],
        };
        let (lo, hi) = ([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]);
        assert_eq!(crop_box(&s, lo, hi, CropMode::Centroid).triangles.len(), 1);
        assert_eq!(crop_box(&s, lo, hi, CropMode::AnyVertex).triangles.len(), 1);
        assert_eq!(crop_box(&s, lo, hi, CropMode::Inside).triangles.len(), 0);
    }
}
