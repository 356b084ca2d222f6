//! Hexahedral volume meshes as the mesh writers take them ([`crate::vtk::write_volume_vtu`],
//! [`crate::msh::write_msh`], [`crate::inp::write_inp`]): points, linear (8-node) or
//! triquadratic (27-node) hexahedra with their nodes in **VTK order**, named groups of cells
//! (muscle, tendons, fat) and the fiber direction per cell.
//!
//! VTK order, in local coordinates (0, 1, 2 = start, middle, end of the element along a
//! direction): corners (0,0,0) (2,0,0) (2,2,0) (0,2,0) (0,0,2) (2,0,2) (2,2,2) (0,2,2) —
//! the bottom face counter-clockwise seen from +c, then the top face — then for 27 nodes
//! the edge midpoints of (0,1) (1,2) (2,3) (3,0) (4,5) (5,6) (6,7) (7,4) (0,4) (1,5) (2,6)
//! (3,7), the face centres of the faces a = 0, a = 2, b = 0, b = 2, c = 0, c = 2, and the
//! centre ([`VTK_HEX27_LOCAL`]; VTK's `vtkTriQuadraticHexahedron`). A cell is **positively
//! oriented** if its Jacobian det(∂x/∂a, ∂x/∂b, ∂x/∂c) > 0, i.e. (x₁−x₀)×(x₃−x₀)·(x₄−x₀) > 0
//! for an undistorted cell: [`VolumeMesh::non_positive_cells`] counts the cells where a corner
//! violates this.

/// Local coordinates (a, b, c) ∈ {0, 1, 2}³ of the 27 nodes of a triquadratic hexahedron in
/// VTK order (`VTK_TRIQUADRATIC_HEXAHEDRON`, 29). The first 8 (halved: {0, 1}³) are the
/// linear hexahedron's corners (`VTK_HEXAHEDRON`, 12).
pub const VTK_HEX27_LOCAL: [[u8; 3]; 27] = [
    [0, 0, 0],
    [2, 0, 0],
    [2, 2, 0],
    [0, 2, 0],
    [0, 0, 2],
    [2, 0, 2],
    [2, 2, 2],
    [0, 2, 2],
    [1, 0, 0],
    [2, 1, 0],
    [1, 2, 0],
    [0, 1, 0],
    [1, 0, 2],
    [2, 1, 2],
    [1, 2, 2],
    [0, 1, 2],
    [0, 0, 1],
    [2, 0, 1],
    [2, 2, 1],
    [0, 2, 1],
    [0, 1, 1],
    [2, 1, 1],
    [1, 0, 1],
    [1, 2, 1],
    [1, 1, 0],
    [1, 1, 2],
    [1, 1, 1],
];

/// Element order of a [`VolumeMesh`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HexOrder {
    /// 8-node trilinear hexahedra.
    Linear,
    /// 27-node triquadratic hexahedra.
    Quadratic,
}

impl HexOrder {
    /// Nodes per cell.
    pub fn nodes(self) -> usize {
        match self {
            HexOrder::Linear => 8,
            HexOrder::Quadratic => 27,
        }
    }
}

/// A named group of cells (a physical group in Gmsh, an element set in Abaqus).
#[derive(Debug, Clone, PartialEq)]
pub struct CellGroup {
    /// Name, e.g. `muscle`, `tendon_distal`, `fat`.
    pub name: String,
    /// The group's cells: `first..first + count` (groups are contiguous and in order).
    pub first: usize,
    pub count: usize,
}

/// A hexahedral volume mesh for the writers.
#[derive(Debug, Clone, PartialEq)]
pub struct VolumeMesh {
    pub points: Vec<[f64; 3]>,
    pub order: HexOrder,
    /// Node indices (0-based) of all cells, `order.nodes()` per cell, VTK order.
    pub cells: Vec<u32>,
    /// Contiguous groups covering all cells in order.
    pub groups: Vec<CellGroup>,
    /// Unit fiber direction per cell (the mean direction of its edges along the fibers).
    pub fiber_direction: Vec<[f64; 3]>,
}

impl VolumeMesh {
    /// Number of cells.
    pub fn n_cells(&self) -> usize {
        self.cells.len() / self.order.nodes()
    }

    /// The nodes of cell c.
    pub fn cell(&self, c: usize) -> &[u32] {
        let n = self.order.nodes();
        &self.cells[c * n..(c + 1) * n]
    }

    /// Checks the invariants the writers rely on; the message names the first violation:
    /// whole cells, node indices in range, finite points, groups contiguous and covering all
    /// cells with usable names, one fiber direction per cell. (Orientation is counted by
    /// [`VolumeMesh::non_positive_cells`]: real meshes may hold a few inverted cells.)
    pub fn check(&self) -> Result<(), String> {
        let n = self.order.nodes();
        if self.cells.len() % n != 0 {
            return Err(format!("{} cell nodes are not a multiple of {n}", self.cells.len()));
        }
        if let Some(p) = self.points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(format!("point {p} has a non-finite coordinate"));
        }
        if let Some(&bad) = self.cells.iter().find(|&&v| v as usize >= self.points.len()) {
            return Err(format!("a cell refers to node {bad} of {}", self.points.len()));
        }
        let mut next = 0;
        for g in &self.groups {
            if g.first != next || g.name.is_empty() || g.name.chars().any(|c| c.is_whitespace()) {
                return Err(format!("group {:?} is not contiguous or has a bad name", g.name));
            }
            next += g.count;
        }
        if next != self.n_cells() || self.fiber_direction.len() != self.n_cells() {
            return Err("groups or fiber directions do not cover the cells".into());
        }
        Ok(())
    }

    /// Appends `other`'s points, cells (renumbered), groups (after this mesh's) and fiber
    /// directions: a mesh of several parts (muscle, tendons, fat) with their own nodes —
    /// coincident where the parts touch, not merged. `Err` if the element orders differ.
    pub fn append(&mut self, other: VolumeMesh) -> Result<(), String> {
        if other.order != self.order {
            return Err(format!("cannot join {:?} and {:?} cells", self.order, other.order));
        }
        let (offset, first) = (self.points.len() as u32, self.n_cells());
        self.points.extend(other.points);
        self.cells.extend(other.cells.iter().map(|&v| v + offset));
        self.groups
            .extend(other.groups.into_iter().map(|g| CellGroup { first: g.first + first, ..g }));
        self.fiber_direction.extend(other.fiber_direction);
        Ok(())
    }

    /// Cells whose smallest Jacobian determinant is not positive (inverted, degenerate or
    /// wrongly ordered): at the 8 corners of the trilinear map ([`min_corner_det`]) for linear
    /// cells; of the triquadratic map at the 8 corners and the centre
    /// ([`min_quadratic_det`]) for 27-node cells — where Gmsh evaluates it, and a curved
    /// sampled grid can fold a quadratic cell's corner that the straight corner edges do
    /// not show. Every writer's output keeps this order, so a count of 0 here means every
    /// reader computes positive Jacobians at those points.
    pub fn non_positive_cells(&self) -> usize {
        (0..self.n_cells())
            .filter(|&c| {
                let det = match self.order {
                    HexOrder::Linear => min_corner_det(&self.points, self.cell(c)),
                    HexOrder::Quadratic => min_quadratic_det(&self.points, self.cell(c)),
                };
                det.is_nan() || det <= 0.0
            })
            .count()
    }
}

/// The smallest corner Jacobian determinant det(e_a, e_b, e_c) of a hexahedron (corner nodes
/// 0..8 in VTK order), e the edges from the corner in +a, +b, +c direction.
pub fn min_corner_det(points: &[[f64; 3]], cell: &[u32]) -> f64 {
    // Neighbours in +a, +b, +c of each corner, and whether that direction is reversed.
    const NEXT: [[usize; 3]; 8] =
        [[1, 3, 4], [0, 2, 5], [3, 1, 6], [2, 0, 7], [5, 7, 0], [4, 6, 1], [7, 5, 2], [6, 4, 3]];
    let p = |k: usize| points[cell[k] as usize];
    let mut min = f64::INFINITY;
    for c in 0..8 {
        let local = VTK_HEX27_LOCAL[c];
        let mut e = [[0.0; 3]; 3];
        for d in 0..3 {
            let sign = if local[d] == 0 { 1.0 } else { -1.0 };
            let (a, b) = (p(c), p(NEXT[c][d]));
            e[d] = [sign * (b[0] - a[0]), sign * (b[1] - a[1]), sign * (b[2] - a[2])];
        }
        min = min.min(det3(e));
    }
    min
}

/// The smallest Jacobian determinant det(∂x/∂a, ∂x/∂b, ∂x/∂c) of a triquadratic hexahedron
/// (27 nodes, VTK order) at its 8 corners and its centre, local coordinates t ∈ [0, 1] per
/// direction. With the 1D Lagrange basis on t = 0, ½, 1 — L₀ = 2(t−½)(t−1), L₁ = −4t(t−1),
/// L₂ = 2t(t−½) — only the three nodes on the line through the point in direction d count
/// for ∂x/∂d there, with weights L′(0) = (−3, 4, −1), L′(1) = (1, −4, 3), L′(½) = (−1, 0, 1).
pub fn min_quadratic_det(points: &[[f64; 3]], cell: &[u32]) -> f64 {
    let mut at = [[[0usize; 3]; 3]; 3];
    for (v, l) in VTK_HEX27_LOCAL.iter().enumerate() {
        at[l[0] as usize][l[1] as usize][l[2] as usize] = v;
    }
    let weights = |l: usize| match l {
        0 => [-3.0, 4.0, -1.0],
        2 => [1.0, -4.0, 3.0],
        _ => [-1.0, 0.0, 1.0],
    };
    let mut min = f64::INFINITY;
    let corners = [0usize, 2].into_iter();
    let points_at = corners
        .clone()
        .flat_map(|c| [0usize, 2].into_iter().flat_map(move |b| [0usize, 2].map(|a| [a, b, c])))
        .chain([[1, 1, 1]]);
    for l in points_at {
        let mut e = [[0.0f64; 3]; 3];
        for (d, ed) in e.iter_mut().enumerate() {
            for (k, w) in weights(l[d]).into_iter().enumerate() {
                let mut q = l;
                q[d] = k;
                let p = points[cell[at[q[0]][q[1]][q[2]]] as usize];
                for x in 0..3 {
                    ed[x] += w * p[x];
                }
            }
        }
        min = min.min(det3(e));
    }
    min
}

/// det(e₀, e₁, e₂) = (e₀ × e₁) · e₂.
fn det3(e: [[f64; 3]; 3]) -> f64 {
    let cross = [
        e[0][1] * e[1][2] - e[0][2] * e[1][1],
        e[0][2] * e[1][0] - e[0][0] * e[1][2],
        e[0][0] * e[1][1] - e[0][1] * e[1][0],
    ];
    cross[0] * e[2][0] + cross[1] * e[2][1] + cross[2] * e[2][2]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube as one cell of either order.
    pub(crate) fn cube(order: HexOrder) -> VolumeMesh {
        let points = VTK_HEX27_LOCAL[..order.nodes()]
            .iter()
            .map(|l| l.map(|v| f64::from(v) / 2.0))
            .collect();
        VolumeMesh {
            points,
            order,
            cells: (0..order.nodes() as u32).collect(),
            groups: vec![CellGroup { name: "muscle".into(), first: 0, count: 1 }],
            fiber_direction: vec![[0.0, 0.0, 1.0]],
        }
    }

    #[test]
    fn cubes_are_positive_and_mirrors_are_not() {
        for order in [HexOrder::Linear, HexOrder::Quadratic] {
            let mut m = cube(order);
            m.check().unwrap();
            assert_eq!(m.non_positive_cells(), 0);
            for p in &mut m.points {
                p[0] = -p[0];
            }
            assert_eq!(m.non_positive_cells(), 1);
        }
    }

    #[test]
    fn a_bent_quadratic_cell_folds_at_a_corner_its_straight_edges_do_not_show() {
        let mut m = cube(HexOrder::Quadratic);
        // Unit cube: ∂x/∂t = 1 per direction, det 1 everywhere.
        assert!((min_quadratic_det(&m.points, &m.cells) - 1.0).abs() < 1e-12);
        // Pull the midpoint of edge (0,1) (node 8) far out along −a past corner 0: the
        // corners are unchanged (min_corner_det stays 1), the quadratic map folds at corner 0.
        m.points[8][0] = -0.6;
        assert!(min_corner_det(&m.points, &m.cells) > 0.0);
        assert!(min_quadratic_det(&m.points, &m.cells) < 0.0);
        assert_eq!(m.non_positive_cells(), 1);
    }

    #[test]
    fn appended_parts_keep_their_groups_and_nodes() {
        let mut m = cube(HexOrder::Linear);
        let mut t = cube(HexOrder::Linear);
        t.groups[0].name = "tendon".into();
        m.append(t).unwrap();
        m.check().unwrap();
        assert_eq!((m.n_cells(), m.points.len(), m.groups[1].first), (2, 16, 1));
        assert_eq!(m.cell(1)[0], 8);
        assert!(m.append(cube(HexOrder::Quadratic)).is_err());
    }

    #[test]
    fn local_coordinates_are_a_permutation_with_corners_first() {
        let mut seen = std::collections::HashSet::new();
        for l in VTK_HEX27_LOCAL {
            assert!(seen.insert(l));
        }
        assert!(VTK_HEX27_LOCAL[..8].iter().all(|l| l.iter().all(|&v| v != 1)));
        assert_eq!(VTK_HEX27_LOCAL[26], [1, 1, 1]);
    }
}
