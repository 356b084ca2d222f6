//! Surfaces from imaging data and splines, end to end: a phantom image stack rendered from a
//! known shape comes back as a surface close to that shape, and the mesher meshes it.

use myomesh_proto::spec::MeshSpec;
use myomesh_worker::imaging::{self, PhantomParams, StackParams};
use myomesh_worker::pipeline::{MeshParams, mesh3d};
use myomesh_worker::prepare::{HausdorffParams, hausdorff};
use myomesh_worker::progress::Silent;
use myomesh_worker::spline::{self, SplineParams};
use myomesh_worker::synth::{MuscleShape, Resolution};

#[test]
fn phantom_stack_to_spline_surface_recovers_the_shape() {
    let shape = MuscleShape::fusiform();
    let (images, stack) = imaging::phantom_stack(&shape, &PhantomParams::default()).unwrap();
    let ex = imaging::extract(&images, &StackParams { ..stack.clone() }).unwrap();
    let rings = imaging::contours_to_rings(&ex.muscle, 24).unwrap();
    let params = SplineParams { rings: rings.len(), points: 24, ..SplineParams::default() };
    let fitted = spline::fit_rings(&rings, &params).unwrap();
    let seam = fitted.seam_mismatch(params.seam_samples);
    assert!(seam.max_tangent_angle_deg < 1e-6, "periodic fit: no seam kink ({seam:?})");
    let surface = fitted.to_surface(100, 60, true);
    assert!(surface.topology().closed);
    // Compare with the true shape between the first and last contour, away from the caps.
    let (z0, z1) = (rings[0][0].z, rings[rings.len() - 1][0].z);
    let lo = z0 + 0.1 * (z1 - z0);
    let hi = z1 - 0.1 * (z1 - z0);
    // One-sided, the cropped recovered surface against the whole true one: cropping both
    // keeps whole triangles past the ends, which would be measured as error.
    let truth = shape.surface(Resolution { around: 256, along: 301 });
    let recovered = surface.crop_z(lo, hi);
    let h = hausdorff(&recovered, &truth, &HausdorffParams::default());
    // Tolerance: 2 pixel sizes, the contour's half-pixel inward bias and the spline's
    // smoothing included (measured: see the assertion message).
    let tol = 2.0 * stack.pixel_size;
    assert!(
        h.a_to_b.max < tol,
        "recovered → true: max {:.3} mm, mean {:.3} mm (pixel {} mm)",
        h.a_to_b.max,
        h.a_to_b.mean,
        stack.pixel_size
    );
    eprintln!("phantom recovery: max {:.3} mm, mean {:.3} mm", h.a_to_b.max, h.a_to_b.mean);
    // The mesher runs on the recovered surface.
    let spec = MeshSpec { z_range: [lo, hi], slices: 21, ..MeshSpec::default() };
    let m = mesh3d(&surface, &spec, &MeshParams::default(), &Silent).unwrap();
    assert_eq!(m.quality.inverted_elements, 0, "{:?}", m.quality);
}
