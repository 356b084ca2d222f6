//! `sample`: structured 3D meshes sampled from a fiber file with strides in x, y, z — every
//! node is a fiber point — linear or quadratic (27-node), optionally partitioned into
//! subdomains exactly as the original's `create_partitioned_meshes_for_settings.py` does
//! (reference §1.6), so an OpenDiHu settings file can use them per rank.
//!
//! Per direction with n fibers (points, in z), ns subdomains and stride s:
//! 1. granularity g = s (linear) or max(2, 2⌊s/2⌋) (quadratic); 1 or 2 with
//!    `distribute_nodes_equally`;
//! 2. nper = ⌊n/ns⌋ rounded down to a multiple of g, a1 = ⌊(n − ns·nper)/g⌋; subdomain c
//!    holds nper + g fibers if c < a1, nper if c < ns − 1, and nper + n mod g if last;
//! 3. its sampled nodes: count = ⌈n_c/s⌉ (linear) or 2⌊n_c/(2s)⌋ (quadratic) with
//!    n_c = fibers − 1 on the last subdomain, plus 1 there; node i at offset i·s, except on
//!    the last subdomain: the last node at its last fiber, the second-to-last (if i ≥ 1) at
//!    ⌊((i−1)·s + fibers − 1)/2⌋;
//! 4. linear elements = nodes (−1 on the last subdomain: elements reach into the next
//!    subdomain's first nodes), quadratic elements = half of them.
//!
//! Memory: one fiber plus the sampled nodes.

use super::{RandomReader, ToolError};
use myomesh_proto::toolbox::{PartitionedMesh, SubdomainMesh};
use std::path::Path;

/// How to sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleParams {
    /// Strides in fiber x, fiber y and along the fibers (z).
    pub strides: [usize; 3],
    /// Quadratic (27-node) elements: node counts must be odd, element counts even.
    pub quadratic: bool,
    /// Subdomains per direction (their product is the number of ranks).
    pub subdomains: [usize; 3],
    /// The original's `variables.distribute_nodes_equally`.
    pub distribute_nodes_equally: bool,
}

impl Default for SampleParams {
    fn default() -> Self {
        SampleParams {
            strides: [1, 1, 1],
            quadratic: false,
            subdomains: [1, 1, 1],
            distribute_nodes_equally: false,
        }
    }
}

/// One direction of one subdomain: its fibers and its sampled global indices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Part {
    pub first: usize,
    pub fibers: usize,
    pub indices: Vec<usize>,
    /// Linear elements owned.
    pub elements: usize,
}

/// The parts of one direction with `n` fibers (see the module docs).
pub fn partition(
    n: usize,
    ns: usize,
    stride: usize,
    quadratic: bool,
    equally: bool,
) -> Result<Vec<Part>, String> {
    let s = stride.max(1);
    if ns == 0 || n < 2 {
        return Err(format!("cannot sample {n} fibers into {ns} subdomains"));
    }
    if quadratic && n % 2 == 0 {
        return Err(format!("a quadratic mesh needs an odd number of fibers/points, got {n}"));
    }
    let g = match (quadratic, equally) {
        (false, false) => s,
        (false, true) => 1,
        (true, false) => (s / 2 * 2).max(2),
        (true, true) => 2,
    };
    let nper = (n / ns) / g * g;
    let a1 = (n - ns * nper) / g;
    let mut parts = Vec::with_capacity(ns);
    let mut first = 0;
    for c in 0..ns {
        let last = c + 1 == ns;
        let fibers = if c < a1 {
            nper + g
        } else if !last {
            nper
        } else {
            nper + n % g
        };
        let nc = if last { fibers.saturating_sub(1) } else { fibers };
        let mut count = if quadratic { nc / (2 * s) * 2 } else { nc.div_ceil(s) };
        if last {
            count += 1;
        }
        let mut indices: Vec<usize> = (0..count).map(|i| first + i * s).collect();
        if last && count >= 1 {
            indices[count - 1] = first + fibers - 1;
            if count >= 3 {
                let i = count - 2;
                indices[i] = first + ((i - 1) * s + fibers - 1) / 2;
            }
        }
        let elements = if last { count.saturating_sub(1) } else { count };
        if fibers == 0 || (quadratic && elements % 2 == 1) || count == 0 {
            return Err(format!(
                "subdomain {c} of {ns} gets {fibers} of {n} fibers and {elements} elements with \
                 stride {s}; use fewer subdomains or a smaller stride"
            ));
        }
        parts.push(Part { first, fibers, indices, elements });
        first += fibers;
    }
    if first != n {
        return Err(format!(
            "the partition covers {first} of {n} fibers (the original's rule fails here); use \
             other subdomain counts"
        ));
    }
    Ok(parts)
}

/// Samples the partitioned meshes of `input`.
pub fn sample(input: &Path, p: &SampleParams) -> Result<PartitionedMesh, ToolError> {
    let mut reader = RandomReader::open(input)?;
    let l = reader.layout();
    let dims = [l.nx, l.ny, l.n_points];
    let mut parts = Vec::with_capacity(3);
    for d in 0..3 {
        let part = partition(
            dims[d],
            p.subdomains[d],
            p.strides[d],
            p.quadratic,
            p.distribute_nodes_equally,
        )
        .map_err(|e| ToolError::Input(format!("{}: {e}", ["x", "y", "z"][d])))?;
        parts.push(part);
    }
    let mut meshes = Vec::new();
    let mut fiber = Vec::new();
    for (cz, pz) in parts[2].iter().enumerate() {
        for (cy, py) in parts[1].iter().enumerate() {
            for (cx, px) in parts[0].iter().enumerate() {
                let (nx, ny) = (px.indices.len(), py.indices.len());
                let mut nodes = vec![[0.0; 3]; nx * ny * pz.indices.len()];
                for (b, &j) in py.indices.iter().enumerate() {
                    for (a, &i) in px.indices.iter().enumerate() {
                        reader.read_fiber(i, j, &mut fiber)?;
                        for (c, &k) in pz.indices.iter().enumerate() {
                            nodes[(c * ny + b) * nx + a] = fiber[k];
                        }
                    }
                }
                let n_elements = [px.elements, py.elements, pz.elements];
                meshes.push(SubdomainMesh {
                    rank: (cz * p.subdomains[1] + cy) * p.subdomains[0] + cx,
                    coordinates: [cx, cy, cz],
                    n_elements,
                    n_elements_quadratic: p.quadratic.then(|| n_elements.map(|e| e / 2)),
                    indices: [px.indices.clone(), py.indices.clone(), pz.indices.clone()],
                    node_positions: nodes,
                });
            }
        }
    }
    Ok(PartitionedMesh {
        file: input.display().to_string(),
        subdomains: p.subdomains,
        strides: p.strides,
        quadratic: p.quadratic,
        distribute_nodes_equally: p.distribute_nodes_equally,
        meshes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn serial(n: usize, s: usize, q: bool) -> Vec<usize> {
        partition(n, 1, s, q, false).unwrap().remove(0).indices
    }

    #[test]
    fn serial_sampling_as_the_reference_examples() {
        // Reference §1.6: N = 9, s = 2 → 0,2,4,6,8; N = 13, s = 3 → 0,3,6,9,12.
        assert_eq!(serial(9, 2, false), [0, 2, 4, 6, 8]);
        assert_eq!(serial(13, 3, false), [0, 3, 6, 9, 12]);
        assert_eq!(serial(13, 3, true), [0, 3, 6, 9, 12]);
        assert_eq!(serial(11, 1, true).len(), 11);
        // The linear rule agrees with the fiber stage's stride sampling.
        for (n, s) in [(9, 2), (13, 3), (17, 4), (1481, 7), (10, 3)] {
            assert_eq!(serial(n, s, false), crate::fibers::stride_indices(n, s));
        }
    }

    #[test]
    fn partitions_cover_the_fibers_and_elements_reach_the_next_subdomain() {
        let parts = partition(33, 4, 2, false, false).unwrap();
        assert_eq!(parts.iter().map(|p| p.fibers).sum::<usize>(), 33);
        for w in parts.windows(2) {
            assert_eq!(w[0].first + w[0].fibers, w[1].first);
            // The next subdomain's first node is one stride after this one's last.
            assert_eq!(*w[0].indices.last().unwrap() + 2, w[1].indices[0]);
        }
        assert_eq!(parts.last().unwrap().indices.last(), Some(&32));
        let q = partition(33, 2, 2, true, false).unwrap();
        assert!(q.iter().all(|p| p.elements % 2 == 0));
        assert!(partition(32, 2, 2, true, false).is_err());
    }
}
