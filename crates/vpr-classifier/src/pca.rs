//! PCA of base descriptors by a randomised range finder (Halko, Martinsson & Tropp 2011):
//! a few GEMMs with the data and an eigen-decomposition of a small matrix, never a d×d one.

use nalgebra::{DMatrix, DVector};
use ndarray::{Array1, Array2, ArrayView1, ArrayView2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use vpr_descriptors::matching::dot_products;

use crate::{ClassifierError, Result};

/// Oversampling beyond the requested components, and power iterations: the usual choices that
/// make the randomised basis capture the leading subspace to near machine precision.
const OVERSAMPLE: usize = 10;
const POWER_ITERATIONS: usize = 3;

/// A fitted PCA: `transform(x) = components · (x − mean)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Pca {
    /// Mean of the training rows (d).
    pub mean: Array1<f32>,
    /// The principal axes, one per row, by decreasing variance (k × d).
    pub components: Array2<f32>,
    /// Variance along each axis (k).
    pub variances: Array1<f32>,
}

fn to_na(x: ArrayView2<'_, f32>) -> DMatrix<f64> {
    DMatrix::from_fn(x.nrows(), x.ncols(), |i, j| f64::from(x[[i, j]]))
}

impl Pca {
    /// Fits `k` components to the rows of `x` (n × d); deterministic for a `seed`.
    pub fn fit(x: ArrayView2<'_, f32>, k: usize, seed: u64) -> Result<Self> {
        let (n, d) = x.dim();
        if k == 0 || k > d || n < 2 {
            return Err(ClassifierError::TooSmall {
                what: "PCA",
                reason: format!("{k} components from {n} rows of {d} dimensions"),
            });
        }
        if let Some(((row, col), _)) = x.indexed_iter().find(|(_, v)| !v.is_finite()) {
            return Err(ClassifierError::NonFinite { row, col });
        }
        let mut xc = to_na(x);
        let mean = DVector::from_fn(d, |j, _| xc.column(j).mean());
        for mut row in xc.row_iter_mut() {
            row -= mean.transpose();
        }
        let l = (k + OVERSAMPLE).min(d).min(n);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let omega = DMatrix::<f64>::from_fn(d, l, |_, _| StandardNormal.sample(&mut rng));
        let mut q = (&xc * omega).qr().q();
        for _ in 0..POWER_ITERATIONS {
            let z = (xc.transpose() * &q).qr().q();
            q = (&xc * z).qr().q();
        }
        // B = Qᵀ X (l × d); B Bᵀ = U S² Uᵀ gives the right singular vectors V = Bᵀ U S⁻¹.
        let b = q.transpose() * &xc;
        let eig = (&b * b.transpose()).symmetric_eigen();
        let mut order: Vec<usize> = (0..l).collect();
        order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
        let mut components = Array2::<f32>::zeros((k, d));
        let mut variances = Array1::<f32>::zeros(k);
        for (c, &i) in order.iter().take(k).enumerate() {
            let s2 = eig.eigenvalues[i].max(0.0);
            let s = s2.sqrt();
            let mut v = b.transpose() * eig.eigenvectors.column(i);
            if s > 0.0 {
                v /= s;
            }
            // Sign convention: the entry of largest magnitude is positive (as scikit-learn's
            // svd_flip), so the same data always gives the same axes.
            let imax = v.iamax();
            if v[imax] < 0.0 {
                v.neg_mut();
            }
            components
                .row_mut(c)
                .iter_mut()
                .zip(v.iter())
                .for_each(|(o, &x)| *o = x as f32);
            variances[c] = (s2 / (n - 1) as f64) as f32;
        }
        let mean = Array1::from_iter(mean.iter().map(|&m| m as f32));
        Ok(Pca {
            mean,
            components,
            variances,
        })
    }

    /// Input dimension.
    pub fn input_dim(&self) -> usize {
        self.mean.len()
    }

    /// Output dimension.
    pub fn output_dim(&self) -> usize {
        self.components.nrows()
    }

    /// Projects one row (mean removed).
    pub fn transform(&self, x: ArrayView1<'_, f32>) -> Array1<f32> {
        self.project(&x - &self.mean)
    }

    /// `components · v` as a 1×k by k×d GEMM, whose runtime-dispatched SIMD kernel is several
    /// times faster than a plain matrix–vector loop built for the baseline CPU.
    fn project(&self, v: Array1<f32>) -> Array1<f32> {
        let row = v.insert_axis(ndarray::Axis(0));
        dot_products(row.view(), self.components.view()).remove_axis(ndarray::Axis(0))
    }

    /// Projects a difference of two rows: the mean cancels, so this is `components · (a − b)`.
    pub fn transform_difference(
        &self,
        a: ArrayView1<'_, f32>,
        b: ArrayView1<'_, f32>,
    ) -> Array1<f32> {
        self.project(&a - &b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Axis;

    /// Rows with variance concentrated on known directions, plus noise.
    fn data(n: usize, d: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut x = Array2::<f32>::zeros((n, d));
        // Six latent directions of clearly different scales, so the leading axes are unique.
        let scales = [10.0f32, 6.0, 4.0, 3.0, 2.0, 1.5];
        let dirs: Vec<Vec<f32>> = (0..scales.len())
            .map(|f| {
                (0..d)
                    .map(|j| ((j * (f + 1)) as f32 * 0.37 + f as f32).sin())
                    .collect()
            })
            .collect();
        for mut row in x.axis_iter_mut(Axis(0)) {
            let latent: Vec<f32> = scales
                .iter()
                .map(|s| s * Distribution::<f32>::sample(&StandardNormal, &mut rng))
                .collect();
            for (j, v) in row.iter_mut().enumerate() {
                let noise: f32 = StandardNormal.sample(&mut rng);
                *v = 5.0
                    + 0.05 * noise
                    + latent
                        .iter()
                        .zip(&dirs)
                        .map(|(l, dir)| l * dir[j])
                        .sum::<f32>();
            }
        }
        x
    }

    #[test]
    fn matches_the_exact_svd() {
        let x = data(200, 60, 1);
        let pca = Pca::fit(x.view(), 5, 7).unwrap();
        // Exact: SVD of the centred data.
        let mut xc = to_na(x.view());
        let mean = DVector::from_fn(60, |j, _| xc.column(j).mean());
        for mut row in xc.row_iter_mut() {
            row -= mean.transpose();
        }
        let svd = xc.svd(false, true);
        let vt = svd.v_t.unwrap();
        let mut idx: Vec<usize> = (0..svd.singular_values.len()).collect();
        idx.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
        for (c, &i) in idx.iter().take(5).enumerate() {
            let exact = vt.row(i);
            let dot: f64 = pca
                .components
                .row(c)
                .iter()
                .zip(exact.iter())
                .map(|(&a, &b)| f64::from(a) * b)
                .sum();
            assert!(
                dot.abs() > 1.0 - 1e-4,
                "component {c}: |cos| = {}",
                dot.abs()
            );
            let var = svd.singular_values[i].powi(2) / 199.0;
            assert!(
                (f64::from(pca.variances[c]) - var).abs() / var < 1e-4,
                "variance {c}"
            );
        }
        assert!((pca.mean[0] - mean[0] as f32).abs() < 1e-4);
    }

    #[test]
    fn is_deterministic_for_a_seed_and_rejects_bad_input() {
        let x = data(50, 20, 3);
        assert_eq!(
            Pca::fit(x.view(), 4, 1).unwrap(),
            Pca::fit(x.view(), 4, 1).unwrap()
        );
        assert!(Pca::fit(x.view(), 21, 1).is_err());
        let mut bad = x.clone();
        bad[[3, 4]] = f32::NAN;
        assert_eq!(
            Pca::fit(bad.view(), 2, 1).unwrap_err().to_string(),
            "non-finite feature at row 3, column 4"
        );
    }
}
