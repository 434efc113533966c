//! 2x2 blocks and the block-tridiagonal solve of one implicit tether step.
//!
//! A chain's masses couple only to their neighbours, so the implicit step's matrix is block
//! tridiagonal with symmetric positive definite 2x2 blocks on the diagonal; block Thomas
//! elimination solves it in O(n) without pivoting.

/// A symmetric 2x2 matrix [[xx, xy], [xy, yy]].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Sym2 {
    pub xx: f64,
    pub xy: f64,
    pub yy: f64,
}

impl Sym2 {
    /// a * u u^T + b * (I - u u^T) for a unit vector u.
    #[inline]
    pub fn axial_transverse(u: [f64; 2], axial: f64, transverse: f64) -> Self {
        let d = axial - transverse;
        Sym2 {
            xx: transverse + d * u[0] * u[0],
            xy: d * u[0] * u[1],
            yy: transverse + d * u[1] * u[1],
        }
    }

    #[inline]
    pub fn diagonal(v: f64) -> Self {
        Sym2 {
            xx: v,
            xy: 0.0,
            yy: v,
        }
    }

    #[inline]
    pub fn add(&mut self, o: &Sym2) {
        self.xx += o.xx;
        self.xy += o.xy;
        self.yy += o.yy;
    }

    #[inline]
    pub fn sub(&mut self, o: &Sym2) {
        self.xx -= o.xx;
        self.xy -= o.xy;
        self.yy -= o.yy;
    }

    #[inline]
    pub fn scaled(&self, s: f64) -> Sym2 {
        Sym2 {
            xx: self.xx * s,
            xy: self.xy * s,
            yy: self.yy * s,
        }
    }

    #[inline]
    pub fn mul_vec(&self, v: [f64; 2]) -> [f64; 2] {
        [
            self.xx * v[0] + self.xy * v[1],
            self.xy * v[0] + self.yy * v[1],
        ]
    }
}

/// A general 2x2 matrix, row major.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Mat2([f64; 4]);

impl Mat2 {
    #[inline]
    fn mul_vec(&self, v: [f64; 2]) -> [f64; 2] {
        let m = &self.0;
        [m[0] * v[0] + m[1] * v[1], m[2] * v[0] + m[3] * v[1]]
    }
}

/// The inverse of a general 2x2 matrix given as [a b; c d], or None if it is singular or not
/// finite.
#[inline]
fn inverse(a: f64, b: f64, c: f64, d: f64) -> Option<Mat2> {
    let det = a * d - b * c;
    if !(det.is_finite() && det.abs() > f64::MIN_POSITIVE) {
        return None;
    }
    let r = 1.0 / det;
    Some(Mat2([d * r, -b * r, -c * r, a * r]))
}

/// Scratch space for the solve, sized once for the largest chain.
#[derive(Clone, Debug, Default)]
pub(crate) struct BlockTridiagonal {
    /// Diagonal blocks A[i][i].
    pub diag: Vec<Sym2>,
    /// Off-diagonal blocks A[i][i+1] (= A[i+1][i], symmetric).
    pub upper: Vec<Sym2>,
    /// Right-hand side, then the solution.
    pub rhs: Vec<[f64; 2]>,
    /// Eliminated upper blocks C'[i] = m_i^-1 A[i][i+1].
    eliminated: Vec<Mat2>,
}

impl BlockTridiagonal {
    pub fn with_capacity(n: usize) -> Self {
        Self {
            diag: Vec::with_capacity(n),
            upper: Vec::with_capacity(n),
            rhs: Vec::with_capacity(n),
            eliminated: Vec::with_capacity(n),
        }
    }

    /// Empty the system and make room for `n` unknowns (within the reserved capacity this
    /// does not allocate).
    pub fn reset(&mut self, n: usize) {
        self.diag.clear();
        self.diag.resize(n, Sym2::default());
        self.upper.clear();
        self.upper.resize(n, Sym2::default());
        self.rhs.clear();
        self.rhs.resize(n, [0.0; 2]);
        self.eliminated.clear();
        self.eliminated.resize(n, Mat2::default());
    }

    /// Solve in place: `rhs` holds the solution afterwards. False if a pivot block is
    /// singular (which a positive definite system never has).
    pub fn solve(&mut self) -> bool {
        let n = self.diag.len();
        for i in 0..n {
            // m = A[i][i] - A[i][i-1] C'[i-1];  d'[i] = m^-1 (b[i] - A[i][i-1] d'[i-1]).
            let mut m = [
                self.diag[i].xx,
                self.diag[i].xy,
                self.diag[i].xy,
                self.diag[i].yy,
            ];
            let mut b = self.rhs[i];
            if i > 0 {
                let l = self.upper[i - 1];
                let c = self.eliminated[i - 1].0;
                m[0] -= l.xx * c[0] + l.xy * c[2];
                m[1] -= l.xx * c[1] + l.xy * c[3];
                m[2] -= l.xy * c[0] + l.yy * c[2];
                m[3] -= l.xy * c[1] + l.yy * c[3];
                let prev = self.rhs[i - 1];
                let lp = l.mul_vec(prev);
                b = [b[0] - lp[0], b[1] - lp[1]];
            }
            let Some(inv) = inverse(m[0], m[1], m[2], m[3]) else {
                return false;
            };
            if i + 1 < n {
                let u = self.upper[i];
                let w = inv.0;
                self.eliminated[i] = Mat2([
                    w[0] * u.xx + w[1] * u.xy,
                    w[0] * u.xy + w[1] * u.yy,
                    w[2] * u.xx + w[3] * u.xy,
                    w[2] * u.xy + w[3] * u.yy,
                ]);
            }
            self.rhs[i] = inv.mul_vec(b);
        }
        for i in (0..n.saturating_sub(1)).rev() {
            let next = self.rhs[i + 1];
            let cx = self.eliminated[i].mul_vec(next);
            self.rhs[i] = [self.rhs[i][0] - cx[0], self.rhs[i][1] - cx[1]];
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_solve_matches_the_dense_product() {
        // A random-ish SPD block tridiagonal system: check A x = b after the solve.
        let n = 5;
        let mut s = BlockTridiagonal::with_capacity(n);
        s.reset(n);
        for i in 0..n {
            s.diag[i] = Sym2 {
                xx: 4.0 + i as f64,
                xy: 0.3,
                yy: 5.0 - 0.1 * i as f64,
            };
            s.upper[i] = Sym2 {
                xx: -1.0,
                xy: 0.2 * i as f64,
                yy: -0.7,
            };
            s.rhs[i] = [1.0 + i as f64, -2.0 + 0.5 * i as f64];
        }
        let diag = s.diag.clone();
        let upper = s.upper.clone();
        let b = s.rhs.clone();
        assert!(s.solve());
        for i in 0..n {
            let mut ax = diag[i].mul_vec(s.rhs[i]);
            if i > 0 {
                let l = upper[i - 1].mul_vec(s.rhs[i - 1]);
                ax = [ax[0] + l[0], ax[1] + l[1]];
            }
            if i + 1 < n {
                let u = upper[i].mul_vec(s.rhs[i + 1]);
                ax = [ax[0] + u[0], ax[1] + u[1]];
            }
            assert!((ax[0] - b[i][0]).abs() < 1e-12 && (ax[1] - b[i][1]).abs() < 1e-12);
        }
    }
}
