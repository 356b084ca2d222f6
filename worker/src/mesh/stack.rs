//! Stage `stack` [seed 1.4.5, 1.1]: the slices' grids become a structured hexahedral mesh.
//!
//! Node (i, j, k) — i, j the grid indices of slice k — has index k·nx·ny + j·nx + i
//! (seed 1.1). Linear elements join corresponding nodes of neighbouring slices. With odd
//! node counts in all three directions (even element counts) the same nodes also form
//! triquadratic 27-node elements over 2 × 2 × 2 linear elements.

use crate::geom::{Point2, Point3};

/// A structured hexahedral mesh: nx × ny × nz nodes.
#[derive(Debug, Clone, PartialEq)]
pub struct HexMesh {
    pub nx: usize,
    pub ny: usize,
    pub nz: usize,
    /// Node positions, index k·nx·ny + j·nx + i.
    pub nodes: Vec<Point3>,
}

/// Why slices cannot be stacked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StackError {
    #[error("need at least 2 slices to form elements, got {0}")]
    TooFewSlices(usize),
    #[error(
        "slice {index} has {got} grid nodes, slice 0 has {want}: all slices need the same grid"
    )]
    GridMismatch { index: usize, got: usize, want: usize },
    #[error("slices {below} and {above} are not in increasing z ({z_below} ≥ {z_above})")]
    NotIncreasing { below: usize, above: usize, z_below: f64, z_above: f64 },
}

impl HexMesh {
    /// Stacks n × n slice grids (`grids[k]` at height `zs[k]`) into a mesh.
    pub fn from_slices(n: usize, grids: &[Vec<Point2>], zs: &[f64]) -> Result<HexMesh, StackError> {
        if grids.len() < 2 {
            return Err(StackError::TooFewSlices(grids.len()));
        }
        let mut nodes = Vec::with_capacity(n * n * grids.len());
        for (k, g) in grids.iter().enumerate() {
            if g.len() != n * n {
                return Err(StackError::GridMismatch { index: k, got: g.len(), want: n * n });
            }
            if k > 0 && zs[k] <= zs[k - 1] {
                return Err(StackError::NotIncreasing {
                    below: k - 1,
                    above: k,
                    z_below: zs[k - 1],
                    z_above: zs[k],
                });
            }
            nodes.extend(g.iter().map(|p| Point3::new(p.x, p.y, zs[k])));
        }
        Ok(HexMesh { nx: n, ny: n, nz: grids.len(), nodes })
    }

    /// Index of node (i, j, k).
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (k * self.ny + j) * self.nx + i
    }

    /// Position of node (i, j, k).
    #[inline]
    pub fn node(&self, i: usize, j: usize, k: usize) -> Point3 {
        self.nodes[self.index(i, j, k)]
    }

    /// Linear elements per direction.
    pub fn elements(&self) -> [usize; 3] {
        [self.nx - 1, self.ny - 1, self.nz - 1]
    }

    /// Linear hexahedra in element order (index k·ex·ey + j·ex + i), nodes in lexicographic
    /// order: (i,j,k), (i+1,j,k), (i,j+1,k), (i+1,j+1,k), then the same at k+1 (the
    /// OpenDiHu / original order, reference §3.9).
    pub fn linear_elements(&self) -> Vec<[u32; 8]> {
        let [ex, ey, ez] = self.elements();
        let mut out = Vec::with_capacity(ex * ey * ez);
        for k in 0..ez {
            for j in 0..ey {
                for i in 0..ex {
                    let mut e = [0u32; 8];
                    for (c, slot) in e.iter_mut().enumerate() {
                        *slot = self.index(i + (c & 1), j + ((c >> 1) & 1), k + (c >> 2)) as u32;
                    }
                    out.push(e);
                }
            }
        }
        out
    }

    /// Whether triquadratic elements exist: odd node counts (even element counts) in all
    /// three directions.
    pub fn has_quadratic(&self) -> bool {
        [self.nx, self.ny, self.nz].iter().all(|&n| n >= 3 && n % 2 == 1)
    }

    /// Triquadratic 27-node hexahedra over 2 × 2 × 2 linear elements, nodes in lexicographic
    /// order (x fastest), or `None` if a node count is even.
    pub fn quadratic_elements(&self) -> Option<Vec<[u32; 27]>> {
        if !self.has_quadratic() {
            return None;
        }
        let (ex, ey, ez) = ((self.nx - 1) / 2, (self.ny - 1) / 2, (self.nz - 1) / 2);
        let mut out = Vec::with_capacity(ex * ey * ez);
        for k in 0..ez {
            for j in 0..ey {
                for i in 0..ex {
                    let mut e = [0u32; 27];
                    for (c, slot) in e.iter_mut().enumerate() {
                        *slot =
                            self.index(2 * i + c % 3, 2 * j + (c / 3) % 3, 2 * k + c / 9) as u32;
                    }
                    out.push(e);
                }
            }
        }
        Some(out)
    }

    /// Nodes of slice k (index j·nx + i) as plane points.
    pub fn slice(&self, k: usize) -> Vec<Point2> {
        let s = self.nx * self.ny;
        self.nodes[k * s..(k + 1) * s].iter().map(|p| Point2::new(p.x, p.y)).collect()
    }

    /// Checks the invariants tests rely on: sizes, finite coordinates, slices at one z each
    /// and increasing.
    pub fn sanity_check(&self) -> Result<(), String> {
        if self.nodes.len() != self.nx * self.ny * self.nz {
            return Err(format!(
                "{} nodes for {}×{}×{}",
                self.nodes.len(),
                self.nx,
                self.ny,
                self.nz
            ));
        }
        if let Some(p) = self.nodes.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(format!("node {p} is not finite"));
        }
        for k in 0..self.nz {
            let z = self.node(0, 0, k).z;
            if (0..self.nx * self.ny).any(|q| self.nodes[k * self.nx * self.ny + q].z != z) {
                return Err(format!("slice {k} is not planar"));
            }
            if k > 0 && z <= self.node(0, 0, k - 1).z {
                return Err(format!("slice {k} is not above slice {}", k - 1));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(n: usize, nz: usize) -> HexMesh {
        let g: Vec<Point2> =
            (0..n * n).map(|q| Point2::new((q % n) as f64, (q / n) as f64)).collect();
        let zs: Vec<f64> = (0..nz).map(|k| k as f64).collect();
        HexMesh::from_slices(n, &vec![g; nz], &zs).unwrap()
    }

    #[test]
    fn numbering_follows_the_seed() {
        let m = cube(3, 5);
        m.sanity_check().unwrap();
        assert_eq!(m.index(1, 2, 3), 3 * 9 + 2 * 3 + 1);
        assert_eq!(m.node(1, 2, 3), Point3::new(1.0, 2.0, 3.0));
        let e = m.linear_elements();
        assert_eq!(e.len(), 2 * 2 * 4);
        assert_eq!(e[0], [0, 1, 3, 4, 9, 10, 12, 13]);
    }

    #[test]
    fn quadratic_elements_need_odd_counts() {
        let m = cube(5, 3);
        let q = m.quadratic_elements().unwrap();
        assert_eq!(q.len(), 4);
        assert_eq!(q[0][0], 0);
        assert_eq!(q[0][26], m.index(2, 2, 2) as u32);
        assert_eq!(q[0][13], m.index(1, 1, 1) as u32); // centre node
        assert!(cube(4, 3).quadratic_elements().is_none());
    }

    #[test]
    fn bad_stacks_are_errors() {
        let g = vec![Point2::origin(); 4];
        assert!(matches!(
            HexMesh::from_slices(2, std::slice::from_ref(&g), &[0.0]),
            Err(StackError::TooFewSlices(1))
        ));
        let e = HexMesh::from_slices(2, &[g.clone(), g], &[1.0, 1.0]).unwrap_err();
        assert!(e.to_string().contains("increasing"));
    }
}
