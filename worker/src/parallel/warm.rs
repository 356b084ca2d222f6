//! The warm start of a level's Laplace solve from the previous level (step 03): the parent
//! level's potential interpolated onto the child level's nodes, the CG initial guess.
//!
//! Every child rank sends the node positions of its block of the refined level mesh to its
//! parent rank (the rank of the previous level whose subdomain contains it, [`parent_rank`]),
//! which still holds its subdomain's potential with the lateral ghost layers ([`Local`]). The
//! parent locates each node in that mesh (Newton inversion of the element map, the hint being
//! the previous node's element: consecutive nodes of the child grid lie at most one parent
//! element apart, so a short walk through the element grid finds it) and evaluates the
//! parent's finite-element potential there (its own basis, Q1 or Q2). A node outside the
//! parent's mesh (a surface node: the child's surface points lie on the surface, the parent's
//! mesh between its coarser border points) takes the nearest element's potential,
//! extrapolated; NaN where even that fails, and the solver keeps its linear guess there.

use super::streams::Local;
use super::{Place, tags};
use crate::comm::{Comm, bytes_to_f64s, f64s_to_bytes};
use crate::geom::Point3;
use crate::laplace::{Element, Potential};
use crate::trace::NewtonParams;
use crate::trace::field::{ElementBasis, Order};
use crate::trace::locate::{Geometry, SearchStats};

/// Whether the warm start is on (default; `MYOMESH_WARM_START=0` turns it off, to measure it).
pub fn enabled() -> bool {
    std::env::var("MYOMESH_WARM_START").map_or(true, |v| v != "0")
}

/// The rank of level `level − 1` whose subdomain contains subdomain `rank` of `level`.
pub fn parent_rank(level: usize, rank: usize) -> usize {
    let p = Place::new(level, rank);
    Place::new(level - 1, 0).rank_of(p.x / 2, p.y / 2, p.z / 2)
}

fn order(e: Element) -> Order {
    match e {
        Element::Q1 => Order::Q1,
        Element::Q2 => Order::Q2,
    }
}

/// Walks from `cell` (Newton guess `xi`) towards `p` through the element grid: Newton's ξ for
/// `p` in the current element, then the neighbour its overshoot points to, until ξ lies in
/// the element or the grid ends there (then `p` is outside and ξ extrapolates the element's
/// map). `None` if Newton does not converge (`p` more than an element from the walk).
fn walk(
    geo: &Geometry,
    p: Point3,
    mut cell: [usize; 3],
    mut xi: [f64; 3],
    np: &NewtonParams,
) -> Option<([usize; 3], [f64; 3])> {
    for _ in 0..16 {
        xi = geo.extrapolate(p, (cell, xi), f64::INFINITY, np)?.xi;
        let mut next = cell;
        for a in 0..3 {
            if xi[a] < -np.xi_snap && cell[a] > 0 {
                next[a] -= 1;
            } else if xi[a] > 1.0 + np.xi_snap && cell[a] + 1 < geo.dims[a] {
                next[a] += 1;
            }
        }
        if next == cell {
            return Some((cell, xi));
        }
        for a in 0..3 {
            xi[a] = (xi[a] + cell[a] as f64 - next[a] as f64).clamp(0.0, 1.0);
        }
        cell = next;
    }
    Some((cell, xi))
}

/// The potential `field` at the nodes of the structured `nx × ny × nz` grid `points` (i
/// fastest); NaN where no value could be found. A point outside the field's mesh takes the
/// nearest element's potential extrapolated, at most one element beyond it.
pub fn interpolate(field: &Potential, points: &[Point3], nx: usize, ny: usize) -> Vec<f64> {
    let ord = order(field.element);
    let Ok(geo) = Geometry::new(&field.mesh, ord) else {
        return vec![f64::NAN; points.len()];
    };
    let np = NewtonParams::default();
    let mut stats = SearchStats::default();
    let centre = [0.5; 3];
    let mut hints: Vec<Option<([usize; 3], [f64; 3])>> = vec![None; points.len()];
    let mut out = vec![f64::NAN; points.len()];
    let (mut outside, mut searched) = (0, 0);
    for (l, &p) in points.iter().enumerate() {
        let (i, j) = (l % nx, (l / nx) % ny);
        let hint = if i > 0 {
            hints[l - 1]
        } else if j > 0 {
            hints[l - nx]
        } else if l >= nx * ny {
            hints[l - nx * ny]
        } else {
            None
        };
        let found = hint.and_then(|(c, xi)| walk(&geo, p, c, xi, &np)).or_else(|| {
            // No usable hint: a search over all elements (the first node, or a jump).
            searched += 1;
            let loc = geo.locate(p, ([0; 3], centre), false, &np, &mut stats)?;
            Some((loc.cell, loc.xi))
        });
        let Some((cell, xi)) = found else {
            hints[l] = hint;
            continue;
        };
        if xi.iter().any(|&v| !(-1e-6..=1.0 + 1e-6).contains(&v)) {
            outside += 1;
        }
        hints[l] = Some((cell, xi.map(|v| v.clamp(0.0, 1.0))));
        let xi = xi.map(|v| v.clamp(-1.0, 2.0));
        if let Some(b) = ElementBasis::new(&field.mesh, ord, cell, xi) {
            out[l] = (0..b.n).map(|c| b.value[c] * field.values[b.nodes[c]]).sum();
        }
    }
    let missing = out.iter().filter(|v| !v.is_finite()).count();
    fill(&mut out, nx, ny);
    if std::env::var_os("MYOMESH_SOLVE_LOG").is_some() {
        eprintln!(
            "warm start: {} nodes, {outside} outside the parent's mesh, {missing} without a \
             value, {searched} searches",
            points.len(),
        );
    }
    out
}

/// Gives every NaN of the `nx × ny × nz` grid `v` the mean of its neighbours (along the grid
/// lines) that have a value, sweep by sweep until none is left or none can be filled.
fn fill(v: &mut [f64], nx: usize, ny: usize) {
    let nz = v.len() / (nx * ny).max(1);
    loop {
        let before = v.to_vec();
        let mut changed = false;
        for l in 0..v.len() {
            if before[l].is_finite() {
                continue;
            }
            let (i, j, k) = (l % nx, (l / nx) % ny, l / (nx * ny));
            let mut nb = Vec::with_capacity(6);
            if i > 0 {
                nb.push(l - 1);
            }
            if i + 1 < nx {
                nb.push(l + 1);
            }
            if j > 0 {
                nb.push(l - nx);
            }
            if j + 1 < ny {
                nb.push(l + nx);
            }
            if k > 0 {
                nb.push(l - nx * ny);
            }
            if k + 1 < nz {
                nb.push(l + nx * ny);
            }
            let vals: Vec<f64> = nb.iter().map(|&q| before[q]).filter(|x| x.is_finite()).collect();
            if !vals.is_empty() {
                v[l] = vals.iter().sum::<f64>() / vals.len() as f64;
                changed = true;
            }
        }
        if !changed {
            return;
        }
    }
}

/// Level `level`'s warm start on this rank: `nodes` (an `nx × ny × nz` grid) are the own
/// block's node positions, `parent` the previous level's potential if this rank held a
/// subdomain there. Returns the parent's potential at `nodes` (NaN where it has none), or
/// `None` if the message from the parent was malformed. Collective on the level's ranks.
///
/// The parent sends its potential (mesh and values, [`field_to_bytes`]) to its children and
/// every child interpolates at its own nodes: the same numbers as the parent interpolating
/// for all of them, but in parallel (ℓ = 1 on the biceps: rank 0 located all 8 × 29 189
/// nodes in 0.3 s of CPU while the other ranks waited).
pub fn from_parent(
    comm: &dyn Comm,
    level: usize,
    parent: Option<&Local>,
    nodes: &[Point3],
    nx: usize,
    ny: usize,
) -> Option<Vec<f64>> {
    let me = comm.rank();
    let up = parent_rank(level, me);
    let children: Vec<usize> = match parent {
        Some(_) => (0..comm.size()).filter(|&q| q != me && parent_rank(level, q) == me).collect(),
        None => Vec::new(),
    };
    let field = parent.map(|l| &l.potential);
    let message = field.map(field_to_bytes).unwrap_or_default();
    let outgoing: Vec<(usize, Vec<u8>)> = children.iter().map(|&q| (q, message.clone())).collect();
    let from = if up == me { Vec::new() } else { vec![up] };
    let got = comm.exchange(tags::WARM, &outgoing, &from);
    let values = match got.first() {
        Some(bytes) => interpolate(&field_from_bytes(bytes)?, nodes, nx, ny),
        None => interpolate(field?, nodes, nx, ny),
    };
    (values.len() == nodes.len()).then_some(values)
}

/// A potential as little-endian f64s: nx, ny, nz, the element (1: Q1, 2: Q2), the nodes
/// (x, y, z each) and the values. The solve info is not sent.
fn field_to_bytes(f: &Potential) -> Vec<u8> {
    let m = &f.mesh;
    let order = match f.element {
        Element::Q1 => 1.0,
        Element::Q2 => 2.0,
    };
    let mut v = vec![m.nx as f64, m.ny as f64, m.nz as f64, order];
    v.extend(m.nodes.iter().flat_map(|p| [p.x, p.y, p.z]));
    v.extend(&f.values);
    f64s_to_bytes(&v)
}

/// The inverse of [`field_to_bytes`]; `None` if the message is malformed.
fn field_from_bytes(bytes: &[u8]) -> Option<Potential> {
    let v = bytes_to_f64s(bytes);
    let head = v.get(..4)?;
    let (nx, ny, nz) = (head[0] as usize, head[1] as usize, head[2] as usize);
    let element = if head[3] == 1.0 {
        Element::Q1
    } else if head[3] == 2.0 {
        Element::Q2
    } else {
        return None;
    };
    let count = nx * ny * nz;
    if v.len() != 4 + 4 * count {
        return None;
    }
    let nodes =
        v[4..4 + 3 * count].chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect();
    Some(Potential {
        mesh: crate::stack::HexMesh { nx, ny, nz, nodes },
        element,
        values: v[4 + 3 * count..].to_vec(),
        info: Default::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::laplace;

    /// A linear potential is reproduced exactly at nodes of a finer grid inside the mesh.
    #[test]
    fn interpolates_a_linear_potential() {
        let mesh = laplace::distorted_box([6, 6, 8], [1.0, 1.0, 2.0], 0.1);
        let f = |p: &Point3| 0.3 * p.x - 0.2 * p.y + 0.5 * p.z + 1.0;
        let values = mesh.nodes.iter().map(f).collect();
        let field = Potential {
            mesh: mesh.clone(),
            element: Element::Q1,
            values,
            info: Default::default(),
        };
        let fine = laplace::refine(&mesh, 2);
        let got = interpolate(&field, &fine.nodes, fine.nx, fine.ny);
        for (p, v) in fine.nodes.iter().zip(&got) {
            assert!((v - f(p)).abs() < 1e-9, "{p:?}: {v} vs {}", f(p));
        }
    }

    #[test]
    fn a_field_survives_its_message() {
        let mesh = laplace::distorted_box([3, 2, 4], [1.0, 1.0, 2.0], 0.1);
        let values: Vec<f64> = (0..mesh.nodes.len()).map(|i| i as f64 * 0.25).collect();
        let field = Potential { mesh, element: Element::Q2, values, info: Default::default() };
        let back = field_from_bytes(&field_to_bytes(&field)).unwrap();
        assert_eq!(
            (back.mesh, back.element, back.values),
            (field.mesh, field.element, field.values)
        );
        assert!(field_from_bytes(&[0; 8]).is_none());
    }

    #[test]
    fn parents_of_level_two() {
        assert_eq!(parent_rank(1, 7), 0);
        // Level 2 (R = 4): subdomain (3, 2, 1) = 3 + 8 + 16 = 27 → level 1 (1, 1, 0) = 3.
        assert_eq!(parent_rank(2, 27), 3);
    }
}
