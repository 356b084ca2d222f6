//! From slice contours to the spline fit's input and to a fallback surface: equidistant
//! rings with aligned start points, and a closed tube through them.

use super::{ImagingError, SliceContour};
use crate::boundary::{BoundaryParams, sample};
use crate::geom::{Point3, Vector3};
use crate::rings::Ring;
use crate::surface::Surface;

/// Resamples every contour to `points_per_ring` points equidistant in arc length,
/// counter-clockwise, with start points aligned from slice to slice (the first ring starts
/// below its centroid, every further ring at the point nearest the previous start), by
/// [`crate::boundary::sample`] [seed 1.4.1]. Ring k lies in the plane z = `contours[k].z`.
pub fn contours_to_rings(
    contours: &[SliceContour],
    points_per_ring: usize,
) -> Result<Vec<Vec<Point3>>, ImagingError> {
    if points_per_ring < 3 {
        return Err(ImagingError::TooFewRingPoints {
            rings: contours.len(),
            points: points_per_ring,
        });
    }
    let rings: Vec<Ring> = contours
        .iter()
        .map(|c| Ring { index: c.index, z: c.z, points: c.points.clone() })
        .collect();
    let params = BoundaryParams { points_per_ring, start_x: None, grid_corners: Vec::new() };
    // With x̂ at the first ring's centroid the start plane always cuts that ring, and m ≥ 3
    // was checked, so `sample` cannot fail; map an error anyway rather than unwrap.
    let sampled = sample(&rings, &params).map_err(|_| ImagingError::TooFewRingPoints {
        rings: contours.len(),
        points: points_per_ring,
    })?;
    Ok(sampled
        .into_iter()
        .map(|b| b.points.iter().map(|p| Point3::new(p.x, p.y, b.z)).collect())
        .collect())
}

/// A closed triangulated tube through `rings` (each counter-clockwise seen from +z, all of
/// the same length m ≥ 3, at least 2): ring k vertex j has index k·m + j, then the two cap
/// centres (the vertex means of the first and last ring). Quads between rings are split along
/// the (k, j)–(k+1, j+1) diagonal; caps are planar fans to their centres, valid when the end
/// rings are star-shaped about their mean. Rings are taken bottom to top (sorted by z if
/// given top to bottom), so the normals point outward.
pub fn rings_to_surface(rings: &[Vec<Point3>]) -> Result<Surface, ImagingError> {
    let m = rings.first().map_or(0, |r| r.len());
    if rings.len() < 2 || m < 3 {
        return Err(ImagingError::TooFewRingPoints { rings: rings.len(), points: m });
    }
    for (ring, r) in rings.iter().enumerate() {
        if r.len() != m {
            return Err(ImagingError::RingSizeMismatch { ring, points: r.len(), expected: m });
        }
    }
    let descending = rings[0][0].z > rings[rings.len() - 1][0].z;
    let ordered: Vec<&Vec<Point3>> =
        if descending { rings.iter().rev().collect() } else { rings.iter().collect() };
    let n = ordered.len();
    let mut vertices: Vec<Point3> = ordered.iter().flat_map(|r| r.iter().copied()).collect();
    for r in [ordered[0], ordered[n - 1]] {
        let sum = r.iter().fold(Vector3::zeros(), |s, p| s + p.coords);
        vertices.push(Point3::from(sum / m as f64));
    }
    Ok(crate::surface::closed_tube(vertices, m, n))
}
