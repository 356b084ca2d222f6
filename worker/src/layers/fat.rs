//! The fat and skin layer Ω_B [seed 1.1, 1.5.7; ref §4.5]: a structured hexahedral shell on
//! the whole lateral surface of the muscle mesh.
//!
//! Node (s, l, k): k the muscle's slice, s ∈ {0, …, S−1} around the boundary ring of the
//! slice grid (S = 2(n_x−1) + 2(n_y−1), periodic, counter-clockwise from grid node (0, 0) as
//! [`ring_indices`] lists it), l ∈ {0, …, L} through the thickness. Layer l = 0 *is* the
//! muscle's boundary (copied, so conforming); layer l is
//!
//! p(s, l, k) = P_s + (l / L) · t · n̂_s,
//!
//! P_s the muscle's boundary node, t the thickness and n̂_s the in-plane unit outward normal at
//! P_s: the mean of the outward unit normals of the two ring edges at P_s (for a ccw ring the
//! edge e = P_{s+1} − P_s has outward normal (e_y, −e_x)/‖e‖), then `smoothing_passes` Jacobi
//! passes n̂_s ← normalize(n̂_{s−1} + 2 n̂_s + n̂_{s+1}). Normals stay in the slice plane, so the
//! layer's slices are as planar as the muscle's (the original's direction has a z part ≈ 0 for
//! the same reason; it divides by the L1 norm, so its steps vary between t/√2 and t — here
//! every step has length exactly t/L, and the outer layer is at distance t, not (L−1)/L·t).
//!
//! Validity is checked, not assumed: every layer's ring must be a simple polygon and every
//! hexahedron must have positive scaled Jacobian ([`crate::quality::evaluate`] on the
//! right-handed index order (l, s, k): (s, l, k) with s ccw and l outward is left-handed). If
//! a check fails — offset lines of a concave stretch converge and cross within t — the
//! smoothing is doubled (smoother normals diverge less) and the layer rebuilt, up to
//! `max_smoothing_passes`; the passes used are reported. Beyond that the thickness is too
//! large for the muscle's concavity and [`LayerError::FatInvalid`] names the slice.

use super::LayerError;
use crate::geom::{Point2, Point3, Vector2, orient2d, polygon_area};
use crate::quality::{self, ElementQuality};
use crate::stack::HexMesh;
use myomesh_proto::quality::MeshQuality;
use std::time::Instant;

/// Options of [`fat_layer`].
#[derive(Debug, Clone, PartialEq)]
pub struct FatParams {
    /// Thickness t, surface units (mm). Default 10 mm, the original's 1 cm (ref §4.5).
    pub thickness: f64,
    /// Element layers L through the thickness, ≥ 1. Default 4 (the original's `y_size` = 5
    /// node layers).
    pub layers: usize,
    /// Smoothing passes of the normals before the first attempt. Default 4.
    pub smoothing_passes: usize,
    /// Largest smoothing tried when a check fails (the passes double per attempt). Default 512.
    pub max_smoothing_passes: usize,
}

impl Default for FatParams {
    fn default() -> Self {
        FatParams { thickness: 10.0, layers: 4, smoothing_passes: 4, max_smoothing_passes: 512 }
    }
}

/// The fat layer: ns × nl × nz nodes, node (s, l, k) at index (k·nl + l)·ns + s.
#[derive(Debug, Clone)]
pub struct FatMesh {
    /// Nodes around the ring, S (periodic: s = S is s = 0).
    pub ns: usize,
    /// Node layers through the thickness, L + 1.
    pub nl: usize,
    /// Slices, as the muscle.
    pub nz: usize,
    pub nodes: Vec<Point3>,
    pub quality: MeshQuality,
    /// Per element (s, l, k), index (k·(nl−1) + l)·ns + s; element s joins s and s+1 mod S.
    pub elements: ElementQuality,
    /// Smoothing passes of the normals that gave the valid layer.
    pub smoothing_passes: usize,
    /// [`fat_interface_distance`] to the muscle; 0 when conforming.
    pub interface_distance: f64,
    /// Wall time, seconds.
    pub seconds: f64,
}

impl FatMesh {
    /// Position of node (s, l, k), s taken modulo S.
    pub fn node(&self, s: usize, l: usize, k: usize) -> Point3 {
        self.nodes[(k * self.nl + l) * self.ns + s % self.ns]
    }

    /// The layer as a non-periodic structured grid with the seam duplicated: (S+1) × nl × nz
    /// nodes in (s, l, k) order (node s = S is node s = 0).
    pub fn closed_grid(&self) -> HexMesh {
        let mut nodes = Vec::with_capacity((self.ns + 1) * self.nl * self.nz);
        for k in 0..self.nz {
            for l in 0..self.nl {
                nodes.extend((0..=self.ns).map(|s| self.node(s, l, k)));
            }
        }
        HexMesh { nx: self.ns + 1, ny: self.nl, nz: self.nz, nodes }
    }

    /// The right-handed view (l, s, k), seam duplicated, that [`quality::evaluate`] rates.
    fn quality_view(&self) -> HexMesh {
        let mut nodes = Vec::with_capacity((self.ns + 1) * self.nl * self.nz);
        for k in 0..self.nz {
            for s in 0..=self.ns {
                nodes.extend((0..self.nl).map(|l| self.node(s, l, k)));
            }
        }
        HexMesh { nx: self.nl, ny: self.ns + 1, nz: self.nz, nodes }
    }
}

/// The grid indices (i, j) of the boundary ring of an nx × ny slice grid, counter-clockwise
/// from (0, 0): along j = 0, up i = nx−1, back along j = ny−1, down i = 0; 2(nx−1) + 2(ny−1)
/// entries, each boundary node once.
pub fn ring_indices(nx: usize, ny: usize) -> Vec<(usize, usize)> {
    let mut r = Vec::with_capacity(2 * (nx + ny));
    r.extend((0..nx - 1).map(|i| (i, 0)));
    r.extend((0..ny - 1).map(|j| (nx - 1, j)));
    r.extend((1..nx).rev().map(|i| (i, ny - 1)));
    r.extend((1..ny).rev().map(|j| (0, j)));
    r
}

/// Builds the fat layer on the lateral surface of `muscle` (see the module documentation).
pub fn fat_layer(muscle: &HexMesh, params: &FatParams) -> Result<FatMesh, LayerError> {
    let start = Instant::now();
    check_params(params)?;
    muscle.sanity_check().map_err(|reason| LayerError::InvalidMuscle { reason })?;
    if muscle.nx < 2 || muscle.ny < 2 || muscle.nz < 2 {
        return Err(LayerError::InvalidMuscle {
            reason: format!("{}×{}×{} nodes, need at least 2×2×2", muscle.nx, muscle.ny, muscle.nz),
        });
    }
    let ring = ring_indices(muscle.nx, muscle.ny);
    let rings: Vec<Vec<Point2>> = (0..muscle.nz)
        .map(|k| {
            ring.iter()
                .map(|&(i, j)| {
                    let p = muscle.node(i, j, k);
                    Point2::new(p.x, p.y)
                })
                .collect()
        })
        .collect();
    let base: Vec<Vec<Vector2>> =
        rings.iter().enumerate().map(|(k, r)| edge_mean_normals(r, k)).collect::<Result<_, _>>()?;
    let mut passes = params.smoothing_passes;
    loop {
        let normals: Vec<Vec<Vector2>> = base.iter().map(|n| smooth(n, passes)).collect();
        let mut fat = build(muscle, &rings, &normals, params);
        let problem = check(&fat, &rings);
        if problem.is_none() {
            fat.smoothing_passes = passes;
            fat.interface_distance = fat_interface_distance(muscle, &fat)?;
            fat.seconds = start.elapsed().as_secs_f64();
            return Ok(fat);
        }
        let next = (passes * 2).max(passes + 1);
        if next > params.max_smoothing_passes {
            let (slice, problem) = problem.unwrap_or_default();
            return Err(LayerError::FatInvalid {
                slice,
                problem,
                passes,
                thickness: params.thickness,
            });
        }
        passes = next;
    }
}

/// max over (s, k) of ‖p_B(s, 0, k) − p_M(ring(s), k)‖: the fat layer's inner nodes against
/// the muscle's boundary nodes. Errors if the sizes do not match.
pub fn fat_interface_distance(muscle: &HexMesh, fat: &FatMesh) -> Result<f64, LayerError> {
    let ring = ring_indices(muscle.nx.max(2), muscle.ny.max(2));
    if ring.len() != fat.ns || muscle.nz != fat.nz {
        return Err(LayerError::InterfaceMismatch {
            what: "fat ring nodes",
            tendon: fat.ns as f64,
            muscle: ring.len() as f64,
        });
    }
    let mut d: f64 = 0.0;
    for k in 0..fat.nz {
        for (s, &(i, j)) in ring.iter().enumerate() {
            d = d.max((fat.node(s, 0, k) - muscle.node(i, j, k)).norm());
        }
    }
    Ok(d)
}

fn check_params(p: &FatParams) -> Result<(), LayerError> {
    if !(p.thickness.is_finite() && p.thickness > 0.0) {
        return Err(LayerError::InvalidParam {
            field: "thickness",
            value: p.thickness,
            allowed: "finite and > 0",
        });
    }
    if p.layers == 0 || p.layers > 10_000 {
        return Err(LayerError::InvalidParam {
            field: "layers",
            value: p.layers as f64,
            allowed: "1..=10000",
        });
    }
    if p.max_smoothing_passes < p.smoothing_passes || p.max_smoothing_passes > 1 << 20 {
        return Err(LayerError::InvalidParam {
            field: "max_smoothing_passes",
            value: p.max_smoothing_passes as f64,
            allowed: "smoothing_passes..=2^20",
        });
    }
    Ok(())
}

/// Outward unit normal at every ring node: the normalized mean of its two edges' outward
/// unit normals. The outward side follows from the ring's orientation (sign of its area).
fn edge_mean_normals(r: &[Point2], k: usize) -> Result<Vec<Vector2>, LayerError> {
    let n = r.len();
    let area = polygon_area(r);
    let invalid = |problem: String| LayerError::FatInvalid {
        slice: k,
        problem,
        passes: 0,
        thickness: f64::NAN,
    };
    if !(area.is_finite() && area != 0.0) {
        return Err(invalid(format!("the muscle's boundary ring has area {area}")));
    }
    let sign = area.signum();
    let mut edge = Vec::with_capacity(n);
    for s in 0..n {
        let e = r[(s + 1) % n] - r[s];
        let len = e.norm();
        if len == 0.0 {
            return Err(invalid(format!("boundary nodes {s} and {} coincide", (s + 1) % n)));
        }
        edge.push(Vector2::new(e.y, -e.x) * (sign / len));
    }
    Ok((0..n).map(|s| unit(edge[(s + n - 1) % n] + edge[s], edge[s])).collect())
}

/// `v` normalized, or `fallback` where `v` vanishes (a ring turning back on itself).
fn unit(v: Vector2, fallback: Vector2) -> Vector2 {
    let len = v.norm();
    if len > 0.0 { v / len } else { fallback }
}

/// `passes` Jacobi passes n̂_s ← normalize(n̂_{s−1} + 2 n̂_s + n̂_{s+1}) on the periodic ring.
fn smooth(n: &[Vector2], passes: usize) -> Vec<Vector2> {
    let m = n.len();
    let mut cur = n.to_vec();
    for _ in 0..passes {
        cur = (0..m)
            .map(|s| unit(cur[(s + m - 1) % m] + cur[s] * 2.0 + cur[(s + 1) % m], cur[s]))
            .collect();
    }
    cur
}

fn build(
    muscle: &HexMesh,
    rings: &[Vec<Point2>],
    normals: &[Vec<Vector2>],
    p: &FatParams,
) -> FatMesh {
    let (ns, nl, nz) = (rings[0].len(), p.layers + 1, muscle.nz);
    let mut nodes = Vec::with_capacity(ns * nl * nz);
    let ring = ring_indices(muscle.nx, muscle.ny);
    for k in 0..nz {
        let z = muscle.node(0, 0, k).z;
        for l in 0..nl {
            for s in 0..ns {
                if l == 0 {
                    // Copied, not recomputed: the interface is exact.
                    let (i, j) = ring[s];
                    nodes.push(muscle.node(i, j, k));
                } else {
                    let d = p.thickness * l as f64 / p.layers as f64;
                    let q = rings[k][s] + normals[k][s] * d;
                    nodes.push(Point3::new(q.x, q.y, z));
                }
            }
        }
    }
    let mut fat = FatMesh {
        ns,
        nl,
        nz,
        nodes,
        quality: MeshQuality::default(),
        elements: ElementQuality::default(),
        smoothing_passes: 0,
        interface_distance: f64::NAN,
        seconds: 0.0,
    };
    let (quality, view) = quality::evaluate(&fat.quality_view());
    // View element (l, s, k) has index (k·ns + s)·(nl−1) + l; reorder to (s, l, k).
    let el = nl - 1;
    let reorder = |v: &[f64]| {
        let mut out = vec![0.0; v.len()];
        for k in 0..nz - 1 {
            for s in 0..ns {
                for l in 0..el {
                    out[(k * el + l) * ns + s] = v[(k * ns + s) * el + l];
                }
            }
        }
        out
    };
    fat.elements = ElementQuality {
        scaled_jacobian: reorder(&view.scaled_jacobian),
        aspect_ratio: reorder(&view.aspect_ratio),
    };
    fat.quality = quality;
    fat
}

/// The first problem found: (slice, description), or `None` if the layer is valid.
fn check(fat: &FatMesh, rings: &[Vec<Point2>]) -> Option<(usize, String)> {
    if fat.quality.inverted_elements > 0 {
        let k = (0..fat.elements.scaled_jacobian.len())
            .find(|&e| fat.elements.scaled_jacobian[e] <= 0.0)
            .map_or(0, |e| e / ((fat.nl - 1) * fat.ns));
        return Some((
            k,
            format!(
                "{} hexahedra with scaled Jacobian ≤ 0 (min {})",
                fat.quality.inverted_elements, fat.quality.min_scaled_jacobian
            ),
        ));
    }
    for k in 0..fat.nz {
        for l in 1..fat.nl {
            let r: Vec<Point2> = (0..fat.ns)
                .map(|s| {
                    let p = fat.node(s, l, k);
                    Point2::new(p.x, p.y)
                })
                .collect();
            if let Some((a, b)) = self_intersection(&r) {
                return Some((k, format!("layer {l}'s ring edges {a} and {b} intersect")));
            }
        }
        // The muscle's own ring is not the layer's to fix, but report it if it is not simple.
        if let Some((a, b)) = self_intersection(&rings[k]) {
            return Some((k, format!("the muscle's boundary ring edges {a} and {b} intersect")));
        }
    }
    None
}

/// The first pair of non-adjacent edges of the closed polygon that touch or cross
/// (orientation tests; touching counts), O(n²).
pub(super) fn self_intersection(r: &[Point2]) -> Option<(usize, usize)> {
    let n = r.len();
    for a in 0..n {
        let (p, q) = (r[a], r[(a + 1) % n]);
        for b in a + 2..n {
            if a == 0 && b == n - 1 {
                continue; // adjacent across the seam
            }
            let (u, v) = (r[b], r[(b + 1) % n]);
            let (d1, d2) = (orient2d(p, q, u), orient2d(p, q, v));
            let (d3, d4) = (orient2d(u, v, p), orient2d(u, v, q));
            if d1 * d2 <= 0.0 && d3 * d4 <= 0.0 && !(d1 == 0.0 && d2 == 0.0 && !overlap(p, q, u, v))
            {
                return Some((a, b));
            }
        }
    }
    None
}

/// Whether collinear segments pq and uv overlap (bounding boxes intersect).
fn overlap(p: Point2, q: Point2, u: Point2, v: Point2) -> bool {
    let ov = |a: f64, b: f64, c: f64, d: f64| a.min(b) <= c.max(d) && c.min(d) <= a.max(b);
    ov(p.x, q.x, u.x, v.x) && ov(p.y, q.y, u.y, v.y)
}
