//! The distributed Laplace solve (`parallel::solve`) against the serial solver: the same
//! global mesh (a distorted box) solved on 1 and on 8 ranks, one block per rank, agrees with
//! `laplace::solve` within the stated tolerance; and the iteration counts for ℓ = 0, 1, 2
//! (1, 8, 64 ranks) with the same block per rank (`--ignored`, slow on two cores).

use crate::support::{is_child, require_mpirun, run_child, serial};
use myomesh_worker::comm::{self, Comm, ReduceOp};
use myomesh_worker::laplace::{self, Boundary, Element, LaplaceParams};
use myomesh_worker::parallel::solve::{self, Layout, SolveParams};
use myomesh_worker::stack::HexMesh;
use std::time::Instant;

/// Relative max-norm difference allowed between the distributed and the serial potential,
/// both solved to rel_tol 1e-10 (the CG error is ≲ κ·1e-10 of ‖p‖; measured ≤ 1e-9).
const AGREE: f64 = 1e-6;

#[test]
fn laplace_agrees_on_one_and_eight_ranks() {
    let _one_at_a_time = serial();
    if !require_mpirun() {
        return;
    }
    for n in [1, 8] {
        let out = run_child(n, "laplace::child_agree");
        eprintln!("{out}");
        assert_eq!(out.matches("agree ok").count(), 3, "{out}");
    }
}

/// The ℓ = 0, 1, 2 iteration counts (one 16 × 16 × 100-element block per rank, as the biceps'
/// subdomains at refinement 1): `cargo test --release -p myomesh-worker --test mpi -- --ignored
/// laplace_iterations_scale --nocapture`.
#[test]
#[ignore]
fn laplace_iterations_scale() {
    let _one_at_a_time = serial();
    if !require_mpirun() {
        return;
    }
    for n in [1, 8, 64] {
        let out = run_child(n, "laplace::child_scale");
        for line in out.lines().filter(|l| l.contains("scale:")) {
            eprintln!("{line}");
        }
    }
}

/// The block of rank `q` of the global mesh.
fn block(global: &HexMesh, layout: &Layout, q: usize) -> HexMesh {
    let b = layout.own(q);
    let mut nodes = Vec::new();
    for k in b[2][0]..=b[2][1] {
        for j in b[1][0]..=b[1][1] {
            for i in b[0][0]..=b[0][1] {
                nodes.push(global.node(i, j, k));
            }
        }
    }
    let d = b.map(|r| r[1] - r[0] + 1);
    HexMesh { nx: d[0], ny: d[1], nz: d[2], nodes }
}

fn level_of(ranks: usize) -> usize {
    (0..4).find(|l| 8usize.pow(*l as u32) == ranks).expect("8^l ranks")
}

#[test]
fn child_agree() {
    if !is_child("laplace::child_agree") {
        return;
    }
    let world = comm::world().expect("MPI initialises once");
    let c: &dyn Comm = world.as_ref();
    let level = level_of(c.size());
    let r = 1 << level;
    let e = [16 / r, 16 / r, 24 / r];
    let layout = Layout { level, e };
    let g = layout.nodes();
    let global = laplace::distorted_box([g[0] - 1, g[1] - 1, g[2] - 1], [1.0, 1.0, 2.5], 0.1);
    for (element, boundary) in [
        (Element::Q1, Boundary::Dirichlet),
        (Element::Q1, Boundary::Neumann),
        (Element::Q2, Boundary::Dirichlet),
    ] {
        let lp = LaplaceParams { element, boundary, ..LaplaceParams::default() };
        let reference = laplace::solve(&global, &lp).expect("serial solve");
        let params = SolveParams { laplace: lp, ..SolveParams::default() };
        let solver =
            solve::setup(c, layout, block(&global, &layout, c.rank()), &params).expect("setup");
        let (values, info) = solver.solve(c).expect("distributed solve");
        let b = layout.own(c.rank());
        let mut m = [0.0f64, 0.0f64];
        let mut l = 0;
        for k in b[2][0]..=b[2][1] {
            for j in b[1][0]..=b[1][1] {
                for i in b[0][0]..=b[0][1] {
                    let want = reference.values[global.index(i, j, k)];
                    m[0] = m[0].max((values[l] - want).abs());
                    m[1] = m[1].max(want.abs());
                    l += 1;
                }
            }
        }
        c.all_reduce(&mut m, ReduceOp::Max);
        let rel = m[0] / m[1];
        if c.rank() == 0 {
            println!(
                "{element:?} {boundary:?} on {} ranks: relative max difference {rel:.2e}, {} \
                 iterations (serial {}), residual {:.1e}",
                c.size(),
                info.iterations,
                reference.info.iterations,
                info.residual
            );
        }
        assert!(rel <= AGREE, "{element:?} {boundary:?}: {rel:e}");
        // The ghost exchange reproduces the serial values on the grown block.
        let (ghosted, offset) = solver.ghosts(c, &values, 2, info);
        let mut gm = 0.0f64;
        for k in 0..ghosted.mesh.nz {
            for j in 0..ghosted.mesh.ny {
                for i in 0..ghosted.mesh.nx {
                    let gi = global.index(offset[0] + i, offset[1] + j, offset[2] + k);
                    let li = ghosted.mesh.index(i, j, k);
                    assert_eq!(ghosted.mesh.nodes[li], global.nodes[gi]);
                    gm = gm.max((ghosted.values[li] - reference.values[gi]).abs());
                }
            }
        }
        assert!(gm / m[1] <= AGREE, "ghosts: {gm:e}");
        if c.rank() == 0 {
            println!("agree ok");
        }
    }
}

/// The nodes `b` of `laplace::distorted_box(g − 1, size, a)`.
fn distorted_block(g: [usize; 3], b: [[usize; 2]; 3], size: [f64; 3], a: f64) -> HexMesh {
    use std::f64::consts::PI;
    let mut nodes = Vec::new();
    for k in b[2][0]..=b[2][1] {
        let w = k as f64 / (g[2] - 1) as f64;
        for j in b[1][0]..=b[1][1] {
            let v = j as f64 / (g[1] - 1) as f64;
            for i in b[0][0]..=b[0][1] {
                let u = i as f64 / (g[0] - 1) as f64;
                let (su, sv, sw) = ((PI * u).sin(), (PI * v).sin(), (PI * w).sin());
                nodes.push(myomesh_worker::geom::Point3::new(
                    size[0] * (u + a * sv * sw),
                    size[1] * (v + a * sw * su),
                    size[2] * (w + a * su * sv * sw),
                ));
            }
        }
    }
    let d = b.map(|r| r[1] - r[0] + 1);
    HexMesh { nx: d[0], ny: d[1], nz: d[2], nodes }
}

#[test]
fn child_scale() {
    if !is_child("laplace::child_scale") {
        return;
    }
    let world = comm::world().expect("MPI initialises once");
    let c: &dyn Comm = world.as_ref();
    let level = level_of(c.size());
    let layout = Layout { level, e: [16, 16, 100] };
    // The block of this rank of a muscle-proportioned box (40 × 40 × 148 at ℓ = 1) with the
    // distortion of `laplace::distorted_box`, generated for the block alone.
    let g = layout.nodes();
    let size = [20.0, 20.0, 74.0].map(|s: f64| s * (1 << level) as f64);
    let own = distorted_block(g, layout.own(c.rank()), size, 0.1);
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let d = SolveParams::default();
    let overlap =
        [env("LAP_OVERLAP").unwrap_or(d.overlap[0]), env("LAP_OVERLAP_Z").unwrap_or(d.overlap[1])];
    let coarses = match env("LAP_COARSE") {
        Some(c) => vec![c as usize],
        None => vec![d.coarse_elements, 0],
    };
    for coarse in coarses {
        let weighted = env("LAP_WEIGHTED").is_none_or(|w| w > 0.0);
        let coarse_size = env("LAP_COARSE_SIZE").unwrap_or(d.coarse_size);
        let params = SolveParams {
            coarse_elements: coarse,
            coarse_size,
            overlap,
            weighted,
            ..SolveParams::default()
        };
        let t = Instant::now();
        let solver = solve::setup(c, layout, own.clone(), &params).expect("setup");
        let (_, info) = solver.solve(c).expect("solve");
        if c.rank() == 0 {
            println!(
                "scale: level {level}, {} ranks, {} unknowns, overlap {overlap:?}, weighted {weighted}, coarse {coarse} \
                 per subdomain: {} iterations, residual {:.1e}, setup {:.2} s, solve {:.2} s, \
                 total {:.2} s",
                c.size(),
                info.unknowns,
                info.iterations,
                info.residual,
                info.setup_seconds,
                info.seconds,
                t.elapsed().as_secs_f64()
            );
        }
    }
}

/// A dumped subdomain mesh (`MYOMESH_PARALLEL_DUMP`: little-endian x, y, z per node) of n × n
/// nodes per slice.
fn read_mesh(path: &std::path::Path, n: usize) -> HexMesh {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let v = comm::bytes_to_f64s(&b);
    let nodes: Vec<_> =
        v.chunks_exact(3).map(|c| myomesh_worker::geom::Point3::new(c[0], c[1], c[2])).collect();
    let nz = nodes.len() / (n * n);
    HexMesh { nx: n, ny: n, nz, nodes }
}

/// The biceps' level meshes: `LAP_MESHES=dir` of a `MYOMESH_PARALLEL_DUMP` run at ℓ = 1.
/// 1 rank: the level-0 mesh; 8 ranks: the level-1 subdomains (and the serial solve of their
/// assembled mesh for comparison); 64 ranks: the level-1 subdomains refined by 4 and split in
/// 8, i.e. ℓ = 2 blocks of the ℓ = 1 size. Prints iterations and agreement.
#[test]
fn child_biceps() {
    if !is_child("laplace::child_biceps") {
        return;
    }
    let world = comm::world().expect("MPI initialises once");
    let c: &dyn Comm = world.as_ref();
    let dir = std::path::PathBuf::from(std::env::var("LAP_MESHES").expect("LAP_MESHES"));
    // The dumped subdomains have 9 × 9 × 51 nodes; the pipeline solves them refined by 2.
    let n = 9;
    let level = level_of(c.size());
    let me = c.rank();
    let own = match level {
        0 => laplace::refine(&read_mesh(&dir.join("level0_rank0_mesh.f64"), n), 2),
        1 => laplace::refine(&read_mesh(&dir.join(format!("level1_rank{me}_mesh.f64")), n), 2),
        _ => {
            let p = myomesh_worker::parallel::Place::new(level, me);
            let parent =
                myomesh_worker::parallel::Place::new(1, 0).rank_of(p.x / 2, p.y / 2, p.z / 2);
            let m = laplace::refine(
                &read_mesh(&dir.join(format!("level1_rank{parent}_mesh.f64")), n),
                4,
            );
            let (h, hz) = ((m.nx - 1) / 2, (m.nz - 1) / 2);
            let o = [p.x % 2 * h, p.y % 2 * h, p.z % 2 * hz];
            let mut nodes = Vec::new();
            for k in 0..=hz {
                for j in 0..=h {
                    for i in 0..=h {
                        nodes.push(m.node(o[0] + i, o[1] + j, o[2] + k));
                    }
                }
            }
            HexMesh { nx: h + 1, ny: h + 1, nz: hz + 1, nodes }
        }
    };
    let layout = Layout { level, e: [own.nx - 1, own.ny - 1, own.nz - 1] };
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let d = SolveParams::default();
    let params = SolveParams {
        overlap: [
            env("LAP_OVERLAP").unwrap_or(d.overlap[0]),
            env("LAP_OVERLAP_Z").unwrap_or(d.overlap[1]),
        ],
        coarse_elements: env("LAP_COARSE").map_or(d.coarse_elements, |v| v as usize),
        coarse_size: env("LAP_COARSE_SIZE").unwrap_or(d.coarse_size),
        weighted: env("LAP_WEIGHTED").is_none_or(|w| w > 0.0),
        ..d
    };
    let t = Instant::now();
    let solver = solve::setup(c, layout, own.clone(), &params).expect("setup");
    let (values, info) = solver.solve(c).expect("solve");
    let secs = t.elapsed().as_secs_f64();
    println!("rank {me}: {}", solver.hierarchy());
    let mut rel = [f64::NAN, f64::NAN];
    if level == 1 {
        let g = layout.nodes();
        let mut nodes = vec![myomesh_worker::geom::Point3::origin(); g.iter().product()];
        for q in 0..8 {
            let m =
                laplace::refine(&read_mesh(&dir.join(format!("level1_rank{q}_mesh.f64")), n), 2);
            let b = layout.own(q);
            let mut l = 0;
            for k in b[2][0]..=b[2][1] {
                for j in b[1][0]..=b[1][1] {
                    for i in b[0][0]..=b[0][1] {
                        nodes[(k * g[1] + j) * g[0] + i] = m.nodes[l];
                        l += 1;
                    }
                }
            }
        }
        let global = HexMesh { nx: g[0], ny: g[1], nz: g[2], nodes };
        let reference = laplace::solve(&global, &params.laplace).expect("serial solve");
        let b = layout.own(me);
        let mut m = [0.0f64, 0.0f64];
        let mut l = 0;
        for k in b[2][0]..=b[2][1] {
            for j in b[1][0]..=b[1][1] {
                for i in b[0][0]..=b[0][1] {
                    let want = reference.values[global.index(i, j, k)];
                    m[0] = m[0].max((values[l] - want).abs());
                    m[1] = m[1].max(want.abs());
                    l += 1;
                }
            }
        }
        c.all_reduce(&mut m, ReduceOp::Max);
        rel = [m[0] / m[1], reference.info.iterations as f64];
    }
    if me == 0 {
        println!(
            "biceps: level {level}, {} ranks, {} unknowns, {params:?}: {} iterations, residual \
             {:.1e}, setup {:.2} s, solve {:.2} s, total {secs:.2} s; vs serial: relative max \
             difference {:.2e}, serial iterations {}",
            c.size(),
            info.unknowns,
            info.iterations,
            info.residual,
            info.setup_seconds,
            info.seconds,
            rel[0],
            rel[1]
        );
    }
}
