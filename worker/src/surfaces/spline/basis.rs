//! B-spline basis functions [seed 1.3.4; Piegl & Tiller, *The NURBS Book*, A2.1–A2.3]:
//! knot vectors (clamped open and uniform periodic), knot-span search and the Cox–de Boor
//! recursion with derivatives.
//!
//! For a knot vector Ξ = (ξ₀ ≤ … ≤ ξ_r) and degree p there are ℓ = r − p basis functions
//! N_{i,p}, defined by N_{i,0}(ξ) = 1 on [ξ_i, ξ_{i+1}) and
//!
//! ```text
//! N_{i,p}(ξ) = (ξ − ξ_i)/(ξ_{i+p} − ξ_i) · N_{i,p−1}(ξ) + (ξ_{i+p+1} − ξ)/(ξ_{i+p+1} − ξ_{i+1}) · N_{i+1,p−1}(ξ)
//! ```
//!
//! with 0/0 := 0. The valid parameter domain is [ξ_p, ξ_{r−p}], where the p + 1 non-zero
//! functions of every span sum to one. A *clamped* (open) knot vector repeats its end knots
//! p + 1 times, so the curve starts and ends at its end control points; a *uniform periodic*
//! one has equidistant knots that continue p spans beyond both ends of the domain, and
//! the first p control points are repeated at the end (index i ↦ i mod n), which makes the
//! curve C^{p−1} across the closing point by construction.

/// A knot vector with its polynomial degree.
#[derive(Debug, Clone, PartialEq)]
pub struct KnotVector {
    pub degree: usize,
    pub knots: Vec<f64>,
}

impl KnotVector {
    /// The uniform periodic knot vector for `n` distinct control points of degree `p` on the
    /// domain [0, 1]: ξ_k = (k − p)/n, k = 0, …, n + 2p; n + p basis functions, the last p of
    /// which reuse the first p control points.
    pub fn periodic(n: usize, p: usize) -> KnotVector {
        let knots = (0..=n + 2 * p).map(|k| (k as f64 - p as f64) / n as f64).collect();
        KnotVector { degree: p, knots }
    }

    /// A clamped knot vector on [0, 1] for `n` control points of degree `p` whose interior
    /// knots are `interior` (n − p − 1 of them, non-decreasing in (0, 1)).
    pub fn clamped(p: usize, interior: &[f64]) -> KnotVector {
        let mut knots = vec![0.0; p + 1];
        knots.extend_from_slice(interior);
        knots.extend(std::iter::repeat_n(1.0, p + 1));
        KnotVector { degree: p, knots }
    }

    /// Number of basis functions ℓ = r − p.
    pub fn basis_count(&self) -> usize {
        self.knots.len() - self.degree - 1
    }

    /// The parameter domain [ξ_p, ξ_{ℓ}].
    pub fn domain(&self) -> (f64, f64) {
        (self.knots[self.degree], self.knots[self.basis_count()])
    }

    /// The span index s with ξ_s ≤ t < ξ_{s+1}, s ∈ [p, ℓ − 1] (A2.1); t is clamped to the
    /// domain, and t at the domain's end belongs to the last non-empty span (left limit).
    pub fn span(&self, t: f64) -> usize {
        let p = self.degree;
        let n = self.basis_count();
        let (a, b) = self.domain();
        let t = if t.is_nan() { a } else { t.clamp(a, b) };
        if t >= self.knots[n] {
            // Last non-empty span.
            let mut s = n - 1;
            while s > p && self.knots[s] >= self.knots[n] {
                s -= 1;
            }
            return s;
        }
        // Binary search on [p, n): the largest s with ξ_s ≤ t.
        let (mut lo, mut hi) = (p, n);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if t < self.knots[mid] {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        lo
    }

    /// Values and derivatives of the p + 1 non-zero basis functions at t (A2.3):
    /// `out[k][r]` = d^k/dt^k N_{s−p+r,p}(t) for k = 0, …, `order` (at most 2 here), where
    /// s = [`KnotVector::span`]`(t)` is returned as well.
    pub fn basis_derivatives(&self, t: f64, order: usize) -> (usize, [[f64; MAX_BASIS]; 3]) {
        let p = self.degree;
        let s = self.span(t);
        let (a, b) = self.domain();
        let t = if t.is_nan() { a } else { t.clamp(a, b) };
        let order = order.min(2).min(p);
        // ndu: basis values (upper triangle incl. diagonal) and knot differences (lower).
        let mut ndu = [[0.0; MAX_BASIS]; MAX_BASIS];
        let mut left = [0.0; MAX_BASIS];
        let mut right = [0.0; MAX_BASIS];
        ndu[0][0] = 1.0;
        for j in 1..=p {
            left[j] = t - self.knots[s + 1 - j];
            right[j] = self.knots[s + j] - t;
            let mut saved = 0.0;
            for r in 0..j {
                ndu[j][r] = right[r + 1] + left[j - r];
                let temp = if ndu[j][r] == 0.0 { 0.0 } else { ndu[r][j - 1] / ndu[j][r] };
                ndu[r][j] = saved + right[r + 1] * temp;
                saved = left[j - r] * temp;
            }
            ndu[j][j] = saved;
        }
        let mut out = [[0.0; MAX_BASIS]; 3];
        for j in 0..=p {
            out[0][j] = ndu[j][p];
        }
        let mut a2 = [[0.0; MAX_BASIS]; 2];
        for r in 0..=p {
            let (mut s1, mut s2) = (0usize, 1usize);
            a2[0][0] = 1.0;
            for k in 1..=order {
                let mut d = 0.0;
                let rk = r as isize - k as isize;
                let pk = p - k;
                if rk >= 0 {
                    let rk = rk as usize;
                    a2[s2][0] = div0(a2[s1][0], ndu[pk + 1][rk]);
                    d = a2[s2][0] * ndu[rk][pk];
                }
                let j1 = if rk >= -1 { 1 } else { (-rk) as usize };
                let j2 = if r as isize - 1 <= pk as isize { k - 1 } else { p - r };
                for j in j1..=j2 {
                    let idx = (rk + j as isize) as usize;
                    a2[s2][j] = div0(a2[s1][j] - a2[s1][j - 1], ndu[pk + 1][idx]);
                    d += a2[s2][j] * ndu[idx][pk];
                }
                if r <= pk {
                    a2[s2][k] = div0(-a2[s1][k - 1], ndu[pk + 1][r]);
                    d += a2[s2][k] * ndu[r][pk];
                }
                out[k][r] = d;
                std::mem::swap(&mut s1, &mut s2);
            }
        }
        let mut factor = p as f64;
        for k in 1..=order {
            for v in out[k].iter_mut().take(p + 1) {
                *v *= factor;
            }
            factor *= (p - k) as f64;
        }
        (s, out)
    }

    /// Values of all ℓ basis functions at t (a dense row of the collocation matrix).
    pub fn basis_row(&self, t: f64) -> Vec<f64> {
        let mut row = vec![0.0; self.basis_count()];
        let (s, d) = self.basis_derivatives(t, 0);
        let p = self.degree;
        for r in 0..=p {
            row[s - p + r] = d[0][r];
        }
        row
    }
}

/// Largest supported degree + 1 (fixed-size work arrays; degrees above 5 are refused by
/// the parameter check).
pub const MAX_BASIS: usize = 6;

/// a / b with 0/0 := 0 and x/0 := 0 (repeated knots) [seed 1.3.4].
fn div0(a: f64, b: f64) -> f64 {
    if b == 0.0 { 0.0 } else { a / b }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamped_basis_is_a_partition_of_unity_with_consistent_derivatives() {
        let kv = KnotVector::clamped(3, &[0.2, 0.5, 0.5, 0.8]);
        assert_eq!(kv.basis_count(), 8);
        let h = 1e-6;
        for k in 0..=100 {
            let t = k as f64 / 100.0;
            let row = kv.basis_row(t);
            let sum: f64 = row.iter().sum();
            assert!((sum - 1.0).abs() < 1e-14, "t = {t}: Σ N = {sum}");
            assert!(row.iter().all(|&v| v >= -1e-15));
            // Derivatives against central differences away from knots and ends.
            if [0.0, 0.2, 0.5, 0.8, 1.0].iter().all(|&x| (t - x).abs() > 2e-3) {
                let (s, d) = kv.basis_derivatives(t, 2);
                let (rp, rm) = (kv.basis_row(t + h), kv.basis_row(t - h));
                for r in 0..=3 {
                    let i = s - 3 + r;
                    let fd1 = (rp[i] - rm[i]) / (2.0 * h);
                    let fd2 = (rp[i] - 2.0 * row[i] + rm[i]) / (h * h);
                    assert!((d[1][r] - fd1).abs() < 1e-6, "t = {t}, i = {i}");
                    assert!((d[2][r] - fd2).abs() < 1e-2 * (1.0 + fd2.abs()), "t = {t}");
                }
            }
        }
        assert_eq!(kv.basis_row(0.0)[0], 1.0);
        assert_eq!(kv.basis_row(1.0)[7], 1.0);
    }

    #[test]
    fn periodic_basis_wraps_smoothly() {
        let (n, p) = (8, 3);
        let kv = KnotVector::periodic(n, p);
        assert_eq!(kv.domain(), (0.0, 1.0));
        // Wrapped basis: the sum over i ≡ c (mod n) at t = 0 equals that at t = 1, values and
        // first and second derivatives.
        let wrapped = |t: f64, k: usize| {
            let (s, d) = kv.basis_derivatives(t, 2);
            let mut w = vec![0.0; n];
            for r in 0..=p {
                w[(s - p + r) % n] += d[k][r];
            }
            w
        };
        for k in 0..=2 {
            let (a, b) = (wrapped(0.0, k), wrapped(1.0, k));
            for i in 0..n {
                assert!((a[i] - b[i]).abs() < 1e-11, "order {k}, i {i}: {} vs {}", a[i], b[i]);
            }
        }
    }
}
