//! Least-squares fit of a tubular B-spline surface to a ring grid [seed 1.3.5; Piegl &
//! Tiller A9.7, eqs. (9.63)–(9.69)].
//!
//! The data are m rings × k points Q_{r,j} (ring r, point j, counter-clockwise, start points
//! aligned). The fit is separable, as in geomdl's `approximate_surface`: first every ring is
//! approximated by a curve in u with the same knots and parameters (giving intermediate
//! control points R_{r,i}), then every column i of intermediate control points is
//! approximated by a curve in v. For a full tensor grid with common parameters this is the
//! tensor-product least-squares solution, because the collocation matrix is the Kronecker
//! product N_v ⊗ N_u.
//!
//! Parameters. Around the rings: τ_j = Σ_{l<j} |Q_{r,l+1} − Q_{r,l}|^e / Σ_{l<k} |…|^e over
//! the *closed* polygon (Q_{r,k} := Q_{r,0}), e = ½ (centripetal, the original's choice) or
//! e = 1 (chord length), averaged over the rings (eq. 9.63 averaged as in eq. 9.64). Along
//! the tube: the same on each column's open polyline, averaged over the columns.
//!
//! The three u-fits:
//! * **Plain** (the seed's first approach): data (Q_0, …, Q_{k−1}, Q_0) at (τ_0, …, τ_k),
//!   clamped knots by averaging (eq. 9.69), end control points interpolating the end data
//!   (A9.7). The surface closes in position but not in tangent: a kink along the seam.
//! * **TripleWrap** (the seed's trick): data three copies plus the first point, 3k + 1
//!   points at ((c + τ_j)/3), same fit; the spline later keeps one period of u.
//! * **Periodic**: data (Q_0, …, Q_{k−1}) at (τ_0, …, τ_{k−1}) against the uniform periodic
//!   basis with n distinct control points (basis index i ↦ i mod n), unconstrained normal
//!   equations NᵀN P = NᵀQ. C^{p−1} across the seam by construction.
//!
//! In v all three use clamped knots by averaging and interpolated end rings (A9.7), so the
//! bottom and top boundary curves S(u, 0) and S(u, 1) are the u-fits of the first and last
//! ring and lie in their planes (the basis is a partition of unity, so constant-z data give
//! constant-z control points).

use super::basis::KnotVector;
use super::tube::TubularSpline;
use super::{FitMethod, Parametrization, SplineError, SplineParams};
use crate::geom::{Point3, Vector3};

/// Fits a tubular spline to `rings` (m rings × k points, ccw, aligned start points).
pub fn fit_rings(
    rings: &[Vec<Point3>],
    params: &SplineParams,
) -> Result<TubularSpline, SplineError> {
    params.validate()?;
    validate_grid(rings)?;
    let method = params.method;
    let k = rings[0].len();
    let tau = ring_parameters(rings, params.parametrization)?;
    let sigma = column_parameters(rings, params.parametrization)?;
    let pu = params.degree_u;
    let n_u = params.control.for_method(method);
    let pivot = params.singular_pivot;

    // Stage 1: every ring → n_u intermediate control points in u.
    let (u_knots, intermediate): (KnotVector, Vec<Vec<Vector3>>) = match method {
        FitMethod::Plain | FitMethod::TripleWrap => {
            let copies = if method == FitMethod::Plain { 1 } else { 3 };
            let t: Vec<f64> = (0..copies)
                .flat_map(|c| tau[..k].iter().map(move |&x| (c as f64 + x) / copies as f64))
                .chain(std::iter::once(1.0))
                .collect();
            check_counts("u", n_u, t.len(), pu)?;
            let kv = averaged_knots(&t, n_u, pu);
            let fits = rings
                .iter()
                .map(|ring| {
                    let q: Vec<Vector3> = (0..copies * k + 1).map(|j| ring[j % k].coords).collect();
                    constrained_curve(&q, &t, &kv, pivot).map_err(|row| singular("u", row))
                })
                .collect::<Result<_, _>>()?;
            (kv, fits)
        }
        FitMethod::Periodic => {
            check_counts("u", n_u, k, pu)?;
            let kv = KnotVector::periodic(n_u, pu);
            let fits = rings
                .iter()
                .map(|ring| {
                    let q: Vec<Vector3> = ring.iter().map(|p| p.coords).collect();
                    periodic_curve(&q, &tau[..k], &kv, n_u, pivot).map_err(|row| singular("u", row))
                })
                .collect::<Result<_, _>>()?;
            (kv, fits)
        }
    };

    // Stage 2: every column of intermediate control points → n_v control points in v.
    let (pv, n_v) = (params.degree_v, params.control.v);
    check_counts("v", n_v, rings.len(), pv)?;
    let v_knots = averaged_knots(&sigma, n_v, pv);
    let mut control = vec![Point3::origin(); n_u * n_v];
    for i in 0..n_u {
        let column: Vec<Vector3> = intermediate.iter().map(|r| r[i]).collect();
        let fit = constrained_curve(&column, &sigma, &v_knots, pivot)
            .map_err(|row| singular("v", row))?;
        for (j, c) in fit.into_iter().enumerate() {
            control[i * n_v + j] = Point3::from(c);
        }
    }
    let u_window = match method {
        FitMethod::TripleWrap => (params.triple_wrap_cut, params.triple_wrap_cut + 1.0 / 3.0),
        _ => (0.0, 1.0),
    };
    Ok(TubularSpline::new(method, u_knots, v_knots, n_u, n_v, control, u_window))
}

fn singular(direction: &'static str, row: usize) -> SplineError {
    SplineError::Singular { direction, row }
}

fn check_counts(
    direction: &'static str,
    control: usize,
    data: usize,
    degree: usize,
) -> Result<(), SplineError> {
    if control < degree + 1 || control > data {
        return Err(SplineError::ControlCount { direction, control, data, degree });
    }
    Ok(())
}

/// Equal ring sizes (≥ 3), at least 2 rings, finite coordinates.
fn validate_grid(rings: &[Vec<Point3>]) -> Result<(), SplineError> {
    if rings.len() < 2 {
        return Err(SplineError::TooFewRings(rings.len()));
    }
    let k = rings[0].len();
    if k < 3 {
        return Err(SplineError::TooFewPoints(k));
    }
    for (r, ring) in rings.iter().enumerate() {
        if ring.len() != k {
            return Err(SplineError::RingSize { ring: r, points: ring.len(), expected: k });
        }
        if let Some(j) = ring.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(SplineError::NonFinite { ring: r, point: j });
        }
    }
    Ok(())
}

fn metric(d: f64, param: Parametrization) -> f64 {
    match param {
        Parametrization::Centripetal => d.sqrt(),
        Parametrization::ChordLength => d,
    }
}

/// τ_0 = 0 < … < τ_k = 1 around the closed rings, averaged over the rings.
fn ring_parameters(rings: &[Vec<Point3>], param: Parametrization) -> Result<Vec<f64>, SplineError> {
    let k = rings[0].len();
    let mut tau = vec![0.0; k + 1];
    for (r, ring) in rings.iter().enumerate() {
        let steps: Vec<f64> =
            (0..k).map(|j| metric((ring[(j + 1) % k] - ring[j]).norm(), param)).collect();
        let total: f64 = steps.iter().sum();
        // All steps positive (the coordinates are finite) implies a positive total.
        if steps.contains(&0.0) {
            return Err(SplineError::Coincident { ring: r });
        }
        let mut acc = 0.0;
        for j in 0..k {
            acc += steps[j];
            tau[j + 1] += acc / total;
        }
    }
    for t in tau.iter_mut() {
        *t /= rings.len() as f64;
    }
    tau[k] = 1.0;
    Ok(tau)
}

/// σ_0 = 0 < … < σ_{m−1} = 1 along the columns, averaged over the columns.
fn column_parameters(
    rings: &[Vec<Point3>],
    param: Parametrization,
) -> Result<Vec<f64>, SplineError> {
    let (m, k) = (rings.len(), rings[0].len());
    let mut sigma = vec![0.0; m];
    for j in 0..k {
        let steps: Vec<f64> =
            (0..m - 1).map(|r| metric((rings[r + 1][j] - rings[r][j]).norm(), param)).collect();
        let total: f64 = steps.iter().sum();
        if let Some(r) = steps.iter().position(|&s| s == 0.0) {
            return Err(SplineError::CoincidentRings { ring: r });
        }
        let mut acc = 0.0;
        for r in 0..m - 1 {
            acc += steps[r];
            sigma[r + 1] += acc / total;
        }
    }
    for s in sigma.iter_mut() {
        *s /= k as f64;
    }
    sigma[m - 1] = 1.0;
    Ok(sigma)
}

/// Clamped knots for `n` control points of degree p by averaging the parameters t_0..t_M
/// (eq. 9.69): d = (M + 1)/(n − p), and for j = 1, …, n − p − 1 with i = ⌊j d⌋, α = j d − i:
/// ξ_{p+j} = (1 − α) t_{i−1} + α t_i.
fn averaged_knots(t: &[f64], n: usize, p: usize) -> KnotVector {
    let d = t.len() as f64 / (n - p) as f64;
    let interior: Vec<f64> = (1..n - p)
        .map(|j| {
            let x = j as f64 * d;
            let i = (x.floor() as usize).clamp(1, t.len() - 1);
            let a = x - i as f64;
            (1.0 - a) * t[i - 1] + a * t[i]
        })
        .collect();
    KnotVector::clamped(p, &interior)
}

/// A9.7: least squares with the end control points fixed to the end data,
/// P_0 = Q_0, P_{n−1} = Q_M, and (NᵀN) P_{1..n−2} = Nᵀ R with
/// R_l = Q_l − N_0(t_l) Q_0 − N_{n−1}(t_l) Q_M for the interior data l = 1, …, M − 1.
/// Returns the n control points, or the row of a vanishing pivot.
fn constrained_curve(
    q: &[Vector3],
    t: &[f64],
    kv: &KnotVector,
    pivot: f64,
) -> Result<Vec<Vector3>, usize> {
    let n = kv.basis_count();
    let last = q.len() - 1;
    let (q0, qm) = (q[0], q[last]);
    let mut out = vec![q0; n];
    out[n - 1] = qm;
    let unknowns = n - 2;
    if unknowns == 0 {
        return Ok(out);
    }
    let mut ata = vec![0.0; unknowns * unknowns];
    let mut atb = vec![Vector3::zeros(); unknowns];
    for l in 1..last {
        let row = kv.basis_row(t[l]);
        let r = q[l] - q0 * row[0] - qm * row[n - 1];
        accumulate(&row[1..n - 1], r, &mut ata, &mut atb);
    }
    solve_spd(&mut ata, unknowns, &mut atb, pivot)?;
    out[1..n - 1].copy_from_slice(&atb);
    Ok(out)
}

/// Unconstrained least squares against the periodic basis with `n` distinct control points:
/// N_{l,c} = Σ_{i ≡ c (mod n)} N_{i,p}(t_l), (NᵀN) P = NᵀQ.
fn periodic_curve(
    q: &[Vector3],
    t: &[f64],
    kv: &KnotVector,
    n: usize,
    pivot: f64,
) -> Result<Vec<Vector3>, usize> {
    let mut ata = vec![0.0; n * n];
    let mut atb = vec![Vector3::zeros(); n];
    for (l, &tl) in t.iter().enumerate() {
        let full = kv.basis_row(tl);
        let mut row = vec![0.0; n];
        for (i, v) in full.into_iter().enumerate() {
            row[i % n] += v;
        }
        accumulate(&row, q[l], &mut ata, &mut atb);
    }
    solve_spd(&mut ata, n, &mut atb, pivot)?;
    Ok(atb)
}

/// ata += row rowᵀ, atb += row · r.
fn accumulate(row: &[f64], r: Vector3, ata: &mut [f64], atb: &mut [Vector3]) {
    let n = row.len();
    for a in 0..n {
        if row[a] == 0.0 {
            continue;
        }
        atb[a] += r * row[a];
        for b in 0..n {
            ata[a * n + b] += row[a] * row[b];
        }
    }
}

/// Solves A X = B in place for a symmetric positive definite n × n matrix A (row-major) by
/// Cholesky A = L Lᵀ; the systems here have at most a few dozen unknowns, so a dense
/// factorization written out is simpler than a dependency. A pivot L_ii² ≤ `pivot` · max A_ii
/// means the normal equations are singular (more control points than the data determine,
/// Schoenberg–Whitney violated): `Err(i)`.
fn solve_spd(a: &mut [f64], n: usize, b: &mut [Vector3], pivot: f64) -> Result<(), usize> {
    let scale = (0..n).map(|i| a[i * n + i]).fold(0.0, f64::max);
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        // NaN counts as singular too.
        if d.is_nan() || d <= pivot * scale {
            return Err(j);
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= b[k] * a[i * n + k];
        }
        b[i] = s / a[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= b[k] * a[k * n + i];
        }
        b[i] = s / a[i * n + i];
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_small_spd_system() {
        let mut a = vec![4.0, 2.0, 0.6, 2.0, 5.0, 1.0, 0.6, 1.0, 3.0];
        let x = [
            Vector3::new(1.0, -2.0, 0.5),
            Vector3::new(0.0, 1.0, 2.0),
            Vector3::new(3.0, 0.0, -1.0),
        ];
        let a0 = a.clone();
        let mut b: Vec<Vector3> =
            (0..3).map(|i| (0..3).map(|j| x[j] * a0[i * 3 + j]).sum()).collect();
        solve_spd(&mut a, 3, &mut b, 1e-12).unwrap();
        for i in 0..3 {
            assert!((b[i] - x[i]).norm() < 1e-12);
        }
        let mut singular = vec![1.0, 1.0, 1.0, 1.0];
        assert_eq!(solve_spd(&mut singular, 2, &mut [Vector3::zeros(); 2], 1e-12), Err(1));
    }

    #[test]
    fn averaged_knots_lie_inside_the_parameter_range() {
        let t: Vec<f64> = (0..12).map(|i| i as f64 / 11.0).collect();
        let kv = averaged_knots(&t, 9, 2);
        assert_eq!(kv.basis_count(), 9);
        assert!(kv.knots.windows(2).all(|w| w[0] <= w[1]));
        assert!(kv.knots[3..9].iter().all(|&x| x > 0.0 && x < 1.0));
    }
}
