//! VLAD aggregation (Jégou et al. 2010) of local descriptors against a learned vocabulary,
//! with intra-normalisation (Arandjelović & Zisserman 2013), and PCA-whitening of the result.
//!
//! Both learned pieces are plain values: [`Vocabulary`] (k-means centres) and [`PcaWhitening`]
//! (mean and projection). The pipeline learns them on an experiment's training images and keeps
//! them as artifacts; their [`checksum`](Vocabulary::checksum)s enter the fingerprint of the
//! technique that uses them.

use nalgebra::DMatrix;
use ndarray::{Array1, Array2, ArrayView1, ArrayView2, ArrayViewMut1, Axis};
use sha2::{Digest, Sha256};

use std::sync::OnceLock;

use crate::kmeans::{self, KMeansOptions};
use crate::nearest::{NearestCentre, Scratch};
use crate::{DescriptorError, Result};

/// sha256 (hex) of a shape and f32 values, little-endian.
fn checksum_of(shape: &[usize], values: impl Iterator<Item = f32>) -> String {
    let mut h = Sha256::new();
    for s in shape {
        h.update((*s as u64).to_le_bytes());
    }
    for v in values {
        h.update(v.to_le_bytes());
    }
    hex::encode(h.finalize())
}

/// Visual words: `k × d` cluster centres.
#[derive(Debug, Clone)]
pub struct Vocabulary {
    centres: Array2<f32>,
    /// The centres prepared for hard assignment, made on first use.
    nearest: OnceLock<NearestCentre>,
}

impl PartialEq for Vocabulary {
    fn eq(&self, other: &Self) -> bool {
        self.centres == other.centres
    }
}

impl Vocabulary {
    /// Centres as given (every value finite, at least one centre of at least one value).
    pub fn new(centres: Array2<f32>) -> Result<Self> {
        if centres.nrows() == 0 || centres.ncols() == 0 {
            return Err(DescriptorError::Training {
                what: "vocabulary",
                reason: format!("{}x{} centres", centres.nrows(), centres.ncols()),
            });
        }
        if centres.iter().any(|v| !v.is_finite()) {
            return Err(DescriptorError::Training {
                what: "vocabulary",
                reason: "a centre is not finite".into(),
            });
        }
        Ok(Vocabulary {
            centres: centres.as_standard_layout().to_owned(),
            nearest: OnceLock::new(),
        })
    }

    /// Learns `options.k` words from local descriptors (rows) by seeded k-means.
    pub fn train(descriptors: ArrayView2<'_, f32>, options: &KMeansOptions) -> Result<Self> {
        Self::new(kmeans::kmeans(descriptors, options)?)
    }

    /// The centres, one per row.
    pub fn centres(&self) -> ArrayView2<'_, f32> {
        self.centres.view()
    }

    /// The centres prepared for assigning descriptors to their nearest word.
    pub fn nearest(&self) -> &NearestCentre {
        self.nearest
            .get_or_init(|| NearestCentre::new(self.centres.view()))
    }

    /// Number of words.
    pub fn words(&self) -> usize {
        self.centres.nrows()
    }

    /// Length of a local descriptor.
    pub fn descriptor_dim(&self) -> usize {
        self.centres.ncols()
    }

    /// Length of a VLAD vector: words × descriptor length.
    pub fn vlad_dim(&self) -> usize {
        self.centres.len()
    }

    /// sha256 of the centres (shape and f32 values).
    pub fn checksum(&self) -> String {
        checksum_of(self.centres.shape(), self.centres.iter().copied())
    }
}

/// How local descriptors are assigned to words.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Assignment {
    /// Each to its nearest word (ties to the lower word).
    Hard,
    /// To every word with weight `softmax(−α‖x − c‖²)` (NetVLAD's soft assignment).
    Soft {
        /// The sharpness α (> 0).
        alpha: f32,
    },
}

/// Scales `v` to unit length; a zero vector stays zero.
pub fn l2_normalise(mut v: ArrayViewMut1<'_, f32>) {
    let n = v.dot(&v).sqrt();
    if n > 0.0 {
        v.mapv_inplace(|x| x / n);
    }
}

/// The VLAD vector of `descriptors` (rows): per word the sum of residuals `x − c` of the
/// descriptors assigned to it, each word's block L2-normalised (intra-normalisation), then
/// optionally the signed square root of every value, then L2 over the whole vector. No
/// descriptors (or only zero residuals) give the zero vector.
pub fn vlad(
    descriptors: ArrayView2<'_, f32>,
    vocabulary: &Vocabulary,
    assignment: Assignment,
    signed_sqrt: bool,
    out: ArrayViewMut1<'_, f32>,
) -> Result<()> {
    let (k, d) = (vocabulary.words(), vocabulary.descriptor_dim());
    if descriptors.ncols() != d || out.len() != k * d {
        return Err(DescriptorError::Dim {
            technique: "vlad",
            found: if descriptors.ncols() != d {
                descriptors.ncols()
            } else {
                out.len()
            },
            expected: if descriptors.ncols() != d { d } else { k * d },
        });
    }
    let c = vocabulary.centres();
    let mut acc = vec![0f64; k * d];
    let mut mass = vec![0f64; k];
    match assignment {
        Assignment::Hard => {
            let mut hard = HardVlad::new(vocabulary);
            for x in descriptors.outer_iter() {
                hard.push(x.as_standard_layout().as_slice().expect("standard layout"));
            }
            hard.finish(signed_sqrt, out);
            return Ok(());
        }
        Assignment::Soft { alpha } => {
            let dots = crate::matching::dot_products(descriptors, c);
            let c_norms: Vec<f32> = c.outer_iter().map(|r| r.dot(&r)).collect();
            let mut logits = vec![0f64; k];
            for (x, drow) in descriptors.outer_iter().zip(dots.outer_iter()) {
                let xn = x.dot(&x);
                for ((l, &dot), &cn) in logits.iter_mut().zip(drow.iter()).zip(&c_norms) {
                    *l = -f64::from(alpha) * f64::from((xn - 2.0 * dot + cn).max(0.0));
                }
                let m = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let z: f64 = logits.iter().map(|l| (l - m).exp()).sum();
                for (w, l) in logits.iter().enumerate() {
                    let a = (l - m).exp() / z;
                    if a == 0.0 {
                        continue;
                    }
                    mass[w] += a;
                    for (s, &v) in acc[w * d..(w + 1) * d].iter_mut().zip(x.iter()) {
                        *s += a * f64::from(v);
                    }
                }
            }
        }
    }
    residuals(vocabulary, &acc, &mass, signed_sqrt, out);
    Ok(())
}

/// The VLAD vector from per-word sums of assigned descriptors and their assignment mass:
/// residual blocks `sum − mass·c`, intra-normalised, optionally signed-square-rooted, L2.
fn residuals(
    vocabulary: &Vocabulary,
    acc: &[f64],
    mass: &[f64],
    signed_sqrt: bool,
    out: ArrayViewMut1<'_, f32>,
) {
    let mut out = out;
    let (k, d) = (vocabulary.words(), vocabulary.descriptor_dim());
    let c = vocabulary.centres();
    out.fill(0.0);
    for w in 0..k {
        if mass[w] == 0.0 {
            continue;
        }
        let mut block = out.slice_mut(ndarray::s![w * d..(w + 1) * d]);
        for ((o, &a), &cv) in block.iter_mut().zip(&acc[w * d..]).zip(c.row(w).iter()) {
            *o = (a - mass[w] * f64::from(cv)) as f32;
        }
        l2_normalise(block);
    }
    if signed_sqrt {
        out.mapv_inplace(|v| v.signum() * v.abs().sqrt());
    }
    l2_normalise(out);
}

/// Descriptors kept before they are assigned together.
const HARD_BLOCK: usize = 256;

/// Hard-assignment VLAD built one descriptor at a time, so that a caller describing an image
/// never holds all of its local descriptors: descriptors are assigned to their nearest word
/// ([`NearestCentre`]) in blocks and summed per word in f64. [`finish`](Self::finish) gives
/// what [`vlad`] gives with [`Assignment::Hard`] for the same descriptors.
#[derive(Debug)]
pub struct HardVlad<'a> {
    vocabulary: &'a Vocabulary,
    acc: Vec<f64>,
    mass: Vec<f64>,
    /// Room for a block of descriptors, the first `rows` of them held.
    block: Vec<f32>,
    rows: usize,
    labels: Vec<usize>,
    scratch: Scratch,
}

impl<'a> HardVlad<'a> {
    /// An empty aggregate over `vocabulary`.
    pub fn new(vocabulary: &'a Vocabulary) -> Self {
        let (k, d) = (vocabulary.words(), vocabulary.descriptor_dim());
        HardVlad {
            vocabulary,
            acc: vec![0.0; k * d],
            mass: vec![0.0; k],
            block: vec![0.0; HARD_BLOCK * d],
            rows: 0,
            labels: Vec::with_capacity(HARD_BLOCK),
            scratch: Scratch::default(),
        }
    }

    /// Adds one descriptor (of the vocabulary's length).
    pub fn push(&mut self, descriptor: &[f32]) {
        assert_eq!(
            descriptor.len(),
            self.vocabulary.descriptor_dim(),
            "descriptor length"
        );
        self.push_with(&mut |slot| {
            slot.copy_from_slice(descriptor);
            true
        });
    }

    /// Adds the descriptor `fill` writes into the slot it is given (of the vocabulary's
    /// length), if it reports it kept: no copy for callers that compute descriptors in place.
    pub fn push_with(&mut self, fill: &mut dyn FnMut(&mut [f32]) -> bool) {
        let d = self.vocabulary.descriptor_dim();
        // The block keeps its full length; `rows` says how much of it is held.
        let at = self.rows * d;
        if fill(&mut self.block[at..at + d]) {
            self.rows += 1;
            if self.rows == HARD_BLOCK {
                self.flush();
            }
        }
    }

    /// Assigns and sums the held descriptors.
    fn flush(&mut self) {
        let d = self.vocabulary.descriptor_dim();
        let held = &self.block[..self.rows * d];
        let rows = ArrayView2::from_shape((self.rows, d), held).expect("whole descriptors");
        self.labels.clear();
        self.vocabulary
            .nearest()
            .assign_with(rows, &mut self.labels, &mut self.scratch);
        for (x, &w) in held.chunks_exact(d).zip(&self.labels) {
            self.mass[w] += 1.0;
            add_f64(&mut self.acc[w * d..(w + 1) * d], x);
        }
        self.rows = 0;
    }

    /// The VLAD vector (intra-normalised, optionally signed-square-rooted, L2) into `out`
    /// (of the vocabulary's VLAD length).
    pub fn finish(mut self, signed_sqrt: bool, out: ArrayViewMut1<'_, f32>) {
        self.flush();
        residuals(self.vocabulary, &self.acc, &self.mass, signed_sqrt, out);
    }
}

/// `acc[i] += x[i]` in f64, with the widest vectors the processor has.
fn add_f64(acc: &mut [f64], x: &[f32]) {
    #[inline(always)]
    fn body(acc: &mut [f64], x: &[f32]) {
        for (a, &v) in acc.iter_mut().zip(x) {
            *a += f64::from(v);
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        fn wide(acc: &mut [f64], x: &[f32]) {
            body(acc, x)
        }
        if crate::simd::detected!("avx512f") {
            // SAFETY: the processor has AVX-512F, checked just above.
            #[allow(unsafe_code)]
            return unsafe { wide(acc, x) };
        }
    }
    body(acc, x)
}

/// PCA-whitening: `y = P (x − mean)`, each row of `P` a principal axis divided by the standard
/// deviation along it, so the training rows have unit variance along every kept axis.
#[derive(Debug, Clone, PartialEq)]
pub struct PcaWhitening {
    mean: Array1<f32>,
    projection: Array2<f32>,
}

impl PcaWhitening {
    /// From a stored mean (d) and projection (k × d).
    pub fn new(mean: Array1<f32>, projection: Array2<f32>) -> Result<Self> {
        if projection.ncols() != mean.len() || projection.nrows() == 0 {
            return Err(DescriptorError::Training {
                what: "pca-whitening",
                reason: format!(
                    "a {}x{} projection for a mean of {}",
                    projection.nrows(),
                    projection.ncols(),
                    mean.len()
                ),
            });
        }
        if mean.iter().chain(projection.iter()).any(|v| !v.is_finite()) {
            return Err(DescriptorError::Training {
                what: "pca-whitening",
                reason: "a value is not finite".into(),
            });
        }
        Ok(PcaWhitening {
            mean,
            projection: projection.as_standard_layout().to_owned(),
        })
    }

    /// Fits up to `dims` whitened axes to the rows of `x` (n × d): at most n − 1, and only axes
    /// whose variance exceeds 1e-9 of the largest. Via the n × n Gram matrix, so the cost is
    /// `n²·d` and never `d²`. Deterministic; each axis's largest entry is positive.
    pub fn fit(x: ArrayView2<'_, f32>, dims: usize) -> Result<Self> {
        let (n, d) = x.dim();
        let fail = |reason: String| DescriptorError::Training {
            what: "pca-whitening",
            reason,
        };
        if n < 2 || d == 0 || dims == 0 {
            return Err(fail(format!("{dims} axes from {n} rows of {d} values")));
        }
        if x.iter().any(|v| !v.is_finite()) {
            return Err(fail("a training row is not finite".into()));
        }
        let mean64: Vec<f64> = x
            .axis_iter(Axis(1))
            .map(|c| c.iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64)
            .collect();
        let mut xc = Array2::<f32>::zeros((n, d));
        for (mut o, r) in xc.outer_iter_mut().zip(x.outer_iter()) {
            for ((o, &v), &m) in o.iter_mut().zip(r.iter()).zip(&mean64) {
                *o = (f64::from(v) - m) as f32;
            }
        }
        let gram = crate::matching::dot_products(xc.view(), xc.view());
        let g = DMatrix::<f64>::from_fn(n, n, |i, j| {
            0.5 * (f64::from(gram[[i, j]]) + f64::from(gram[[j, i]]))
        });
        let eig = g.symmetric_eigen();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let top = eig.eigenvalues[order[0]].max(0.0);
        let keep: Vec<usize> = order
            .into_iter()
            .filter(|&i| eig.eigenvalues[i] > 1e-9 * top && eig.eigenvalues[i] > 0.0)
            .take(dims.min(n - 1))
            .collect();
        if keep.is_empty() {
            return Err(fail("the training rows do not vary".into()));
        }
        // Axis i = Xcᵀ u_i / √λ_i; its standard deviation √(λ_i/(n−1)); the whitened row is
        // the axis over the deviation = Xcᵀ u_i · √(n−1)/λ_i.
        let k = keep.len();
        let mut u = Array2::<f32>::zeros((k, n));
        for (r, &i) in keep.iter().enumerate() {
            let s = ((n - 1) as f64).sqrt() / eig.eigenvalues[i];
            for j in 0..n {
                u[[r, j]] = (eig.eigenvectors[(j, i)] * s) as f32;
            }
        }
        let xct = xc.t().as_standard_layout().to_owned();
        drop(xc);
        let mut projection = crate::matching::dot_products(u.view(), xct.view());
        for mut row in projection.outer_iter_mut() {
            let (mut big, mut at) = (0f32, 0usize);
            for (j, v) in row.iter().enumerate() {
                if v.abs() > big {
                    big = v.abs();
                    at = j;
                }
            }
            if row[at] < 0.0 {
                row.mapv_inplace(|v| -v);
            }
        }
        let mean = Array1::from_iter(mean64.iter().map(|&m| m as f32));
        Self::new(mean, projection)
    }

    /// Input length.
    pub fn input_dim(&self) -> usize {
        self.mean.len()
    }

    /// Output length.
    pub fn output_dim(&self) -> usize {
        self.projection.nrows()
    }

    /// The mean (d).
    pub fn mean(&self) -> ArrayView1<'_, f32> {
        self.mean.view()
    }

    /// The projection (k × d).
    pub fn projection(&self) -> ArrayView2<'_, f32> {
        self.projection.view()
    }

    /// Whitens `x` into `out` (of [`output_dim`](Self::output_dim)). One row through the
    /// GEMM: reading the projection is the whole cost, and its kernels stream it faster than
    /// a plain matrix–vector product.
    pub fn apply(&self, x: ArrayView1<'_, f32>, mut out: ArrayViewMut1<'_, f32>) {
        let centred = &x - &self.mean;
        let y = crate::matching::dot_products(
            centred.view().insert_axis(Axis(0)),
            self.projection.view(),
        );
        out.assign(&y.row(0));
    }

    /// Whitens every row of `x` (n × [`input_dim`](Self::input_dim)) as one GEMM:
    /// `x Pᵀ − P mean`.
    pub fn apply_rows(&self, x: ArrayView2<'_, f32>) -> Array2<f32> {
        let shift = self.projection.dot(&self.mean);
        let mut out = crate::matching::dot_products(x, self.projection.view());
        for mut row in out.outer_iter_mut() {
            row -= &shift;
        }
        out
    }

    /// sha256 of the mean and projection (shapes and f32 values).
    pub fn checksum(&self) -> String {
        checksum_of(
            &[self.mean.len(), self.projection.nrows()],
            self.mean.iter().chain(self.projection.iter()).copied(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(n: usize, d: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_fn((n, d), |_| rng.random_range(-1.0f32..1.0))
    }

    #[test]
    fn vlad_is_unit_length_with_intra_normalised_blocks() {
        let voc = Vocabulary::new(random(5, 4, 1)).unwrap();
        let x = random(60, 4, 2);
        for assignment in [Assignment::Hard, Assignment::Soft { alpha: 10.0 }] {
            let mut v = Array1::<f32>::zeros(20);
            vlad(x.view(), &voc, assignment, false, v.view_mut()).unwrap();
            assert!((v.dot(&v) - 1.0).abs() < 1e-5);
            // Without the signed square root every non-empty block has the same norm.
            let norms: Vec<f32> = v
                .exact_chunks(4)
                .into_iter()
                .map(|b| b.dot(&b).sqrt())
                .filter(|n| *n > 0.0)
                .collect();
            for n in &norms {
                assert!((n - norms[0]).abs() < 1e-5, "{norms:?}");
            }
            let mut s = Array1::<f32>::zeros(20);
            vlad(x.view(), &voc, assignment, true, s.view_mut()).unwrap();
            assert!((s.dot(&s) - 1.0).abs() < 1e-5);
            for (a, b) in s.iter().zip(v.iter()) {
                assert_eq!(a.signum() * (a * a) > 0.0, *b > 0.0);
            }
        }
    }

    #[test]
    fn vlad_of_nothing_is_zero() {
        let voc = Vocabulary::new(random(3, 2, 1)).unwrap();
        let mut v = Array1::<f32>::ones(6);
        vlad(
            Array2::zeros((0, 2)).view(),
            &voc,
            Assignment::Hard,
            true,
            v.view_mut(),
        )
        .unwrap();
        assert!(v.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn hard_vlad_equals_a_hand_computation() {
        let voc = Vocabulary::new(array![[0.0f32, 0.0], [10.0, 0.0]]).unwrap();
        let x = array![[1.0f32, 1.0], [9.0, 0.0], [0.0, 3.0]];
        let mut v = Array1::<f32>::zeros(4);
        vlad(x.view(), &voc, Assignment::Hard, false, v.view_mut()).unwrap();
        // Word 0: (1, 1) + (0, 3) = (1, 4); word 1: (−1, 0); each block unit, then / √2.
        let n = 17f32.sqrt();
        let r = 2f32.sqrt();
        let want = [1.0 / n / r, 4.0 / n / r, -1.0 / r, 0.0];
        for (a, b) in v.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{v}");
        }
    }

    #[test]
    fn whitening_gives_unit_variance_and_decorrelates() {
        let mut x = random(50, 30, 3);
        // Make the columns correlated and of unequal scale.
        for mut r in x.outer_iter_mut() {
            r[1] = 3.0 * r[0] + 0.1 * r[1];
            r[2] *= 10.0;
        }
        let p = PcaWhitening::fit(x.view(), 8).unwrap();
        assert_eq!((p.output_dim(), p.input_dim()), (8, 30));
        let y = Array2::from_shape_fn((50, 8), |(i, j)| {
            let mut o = Array1::<f32>::zeros(8);
            p.apply(x.row(i), o.view_mut());
            o[j]
        });
        let cov = y.t().dot(&y) / 49.0;
        for i in 0..8 {
            for j in 0..8 {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((cov[[i, j]] - want).abs() < 1e-3, "{i} {j} {}", cov[[i, j]]);
            }
        }
        // The batched form is the per-row form.
        let rows = p.apply_rows(x.view());
        assert!((&rows - &y).iter().all(|d| d.abs() < 1e-4));
        // At most n − 1 axes.
        let small = PcaWhitening::fit(random(5, 30, 4).view(), 4096).unwrap();
        assert_eq!(small.output_dim(), 4);
        assert_eq!(small.checksum(), small.clone().checksum());
        assert!(PcaWhitening::fit(Array2::<f32>::ones((4, 3)).view(), 2).is_err());
    }
}
