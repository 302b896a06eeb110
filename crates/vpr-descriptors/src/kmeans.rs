//! Seeded k-means: k-means++ initialisation (Arthur & Vassilvitskii 2007) and Lloyd iterations,
//! deterministic for a seed whatever the thread count.
//!
//! (`linfa-clustering` would fit, but it is built on ndarray 0.16 and the workspace on 0.17.)
//!
//! Assignment is one GEMM per iteration (`‖x‖² − 2x·c + ‖c‖²`, ties to the lower centre) with
//! the rows split across rayon's threads; the new centres are f64 sums taken in row order, so
//! the result does not depend on the split. An empty cluster takes the row farthest from its
//! centre (the lowest such row). Iteration stops when no assignment changes or after
//! `max_iterations`. A test-only `reference` module is the same algorithm with plain loops, which the property
//! tests compare against.

use ndarray::{Array2, ArrayView2, Axis};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::{DescriptorError, Result};

/// Rows per parallel assignment block.
const BLOCK: usize = 4096;

/// What k-means needs besides the data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KMeansOptions {
    /// Number of centres.
    pub k: usize,
    /// Most Lloyd iterations.
    pub max_iterations: usize,
    /// Seed of the k-means++ draws.
    pub seed: u64,
}

fn check(data: ArrayView2<'_, f32>, options: &KMeansOptions) -> Result<()> {
    let fail = |reason: String| DescriptorError::Training {
        what: "k-means",
        reason,
    };
    if options.k == 0 {
        return Err(fail("k must be positive".into()));
    }
    if data.nrows() < options.k {
        return Err(fail(format!(
            "{} rows cannot give {} centres",
            data.nrows(),
            options.k
        )));
    }
    if let Some(((row, col), _)) = data.indexed_iter().find(|(_, v)| !v.is_finite()) {
        return Err(fail(format!("row {row}, column {col} is not finite")));
    }
    Ok(())
}

/// Squared distance in f64.
fn dist2(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = f64::from(x) - f64::from(y);
            d * d
        })
        .sum()
}

/// k-means++ seeding: the first centre uniformly, each next one with probability proportional
/// to the squared distance to the nearest chosen centre.
fn plus_plus(data: ArrayView2<'_, f32>, k: usize, seed: u64) -> Array2<f32> {
    let n = data.nrows();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rows: Vec<&[f32]> = data
        .outer_iter()
        .map(|r| r.to_slice().unwrap_or(&[]))
        .collect();
    let mut centres = Array2::<f32>::zeros((k, data.ncols()));
    let first = rng.random_range(0..n);
    centres.row_mut(0).assign(&data.row(first));
    let mut nearest: Vec<f64> = rows.par_iter().map(|r| dist2(r, rows[first])).collect();
    for c in 1..k {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 {
            let target = rng.random::<f64>() * total;
            let mut acc = 0.0;
            let mut pick = n - 1;
            for (i, &d) in nearest.iter().enumerate() {
                acc += d;
                if acc > target {
                    pick = i;
                    break;
                }
            }
            pick
        } else {
            rng.random_range(0..n)
        };
        centres.row_mut(c).assign(&data.row(pick));
        let chosen = rows[pick];
        nearest
            .par_iter_mut()
            .zip(rows.par_iter())
            .for_each(|(d, r)| *d = d.min(dist2(r, chosen)));
    }
    centres
}

/// Nearest centre of every row and its squared distance (ties to the lower centre).
pub fn assign(data: ArrayView2<'_, f32>, centres: ArrayView2<'_, f32>) -> Vec<(usize, f32)> {
    let c_norms: Vec<f32> = centres.outer_iter().map(|c| c.dot(&c)).collect();
    let blocks: Vec<_> = data.axis_chunks_iter(Axis(0), BLOCK).collect();
    blocks
        .into_par_iter()
        .flat_map_iter(|block| {
            let dots = crate::matching::dot_products(block, centres);
            let c_norms = &c_norms;
            let mut dist = vec![0f32; c_norms.len()];
            block
                .outer_iter()
                .zip(dots.outer_iter())
                .map(move |(x, d)| {
                    let xn = x.dot(&x);
                    let d = d.as_slice().expect("a fresh product is in standard layout");
                    // All distances first, then their minimum eight lanes at a time and its
                    // first position: the same result as one branchy pass, vectorised.
                    for ((o, &dot), &cn) in dist.iter_mut().zip(d).zip(c_norms) {
                        *o = (xn - 2.0 * dot + cn).max(0.0);
                    }
                    let min = min_of(&dist);
                    let j = dist.iter().position(|&v| v == min).unwrap_or(0);
                    (j, min)
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The smallest value of a non-empty slice of finite values, eight lanes at a time.
fn min_of(values: &[f32]) -> f32 {
    let mut lanes = [f32::INFINITY; 8];
    let chunks = values.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..8 {
            lanes[i] = if c[i] < lanes[i] { c[i] } else { lanes[i] };
        }
    }
    rest.iter()
        .chain(&lanes)
        .fold(f32::INFINITY, |m, &v| if v < m { v } else { m })
}

/// Means of the assigned rows; an empty cluster takes the row farthest from its centre.
fn update(data: ArrayView2<'_, f32>, labels: &[(usize, f32)], k: usize) -> Array2<f32> {
    let d = data.ncols();
    let mut sums = vec![0f64; k * d];
    let mut counts = vec![0usize; k];
    for (row, &(c, _)) in data.outer_iter().zip(labels) {
        counts[c] += 1;
        for (s, &v) in sums[c * d..(c + 1) * d].iter_mut().zip(row.iter()) {
            *s += f64::from(v);
        }
    }
    let mut centres = Array2::<f32>::zeros((k, d));
    let mut taken = vec![false; labels.len()];
    for c in 0..k {
        if counts[c] > 0 {
            for (o, s) in centres.row_mut(c).iter_mut().zip(&sums[c * d..]) {
                *o = (s / counts[c] as f64) as f32;
            }
            continue;
        }
        let far = labels.iter().enumerate().filter(|(i, _)| !taken[*i]).fold(
            None::<(usize, f32)>,
            |best, (i, &(_, dist))| match best {
                Some((_, b)) if b >= dist => best,
                _ => Some((i, dist)),
            },
        );
        if let Some((i, _)) = far {
            taken[i] = true;
            centres.row_mut(c).assign(&data.row(i));
        }
    }
    centres
}

/// k-means of the rows of `data`: `k × d` centres.
pub fn kmeans(data: ArrayView2<'_, f32>, options: &KMeansOptions) -> Result<Array2<f32>> {
    check(data, options)?;
    let data = data.as_standard_layout();
    let data = data.view();
    let mut centres = plus_plus(data, options.k, options.seed);
    let mut labels: Vec<usize> = Vec::new();
    for _ in 0..options.max_iterations {
        let assigned = assign(data, centres.view());
        let new_labels: Vec<usize> = assigned.iter().map(|a| a.0).collect();
        if new_labels == labels {
            break;
        }
        centres = update(data, &assigned, options.k);
        labels = new_labels;
    }
    Ok(centres)
}

/// The same algorithm with plain loops and f64 distances: the oracle of this module's tests,
/// compiled for them alone.
#[cfg(test)]
mod reference {
    use super::*;

    /// k-means as [`kmeans`](super::kmeans), naively.
    pub fn kmeans(data: ArrayView2<'_, f32>, options: &KMeansOptions) -> Result<Array2<f32>> {
        check(data, options)?;
        let data = data.as_standard_layout();
        let data = data.view();
        let mut centres = plus_plus(data, options.k, options.seed);
        let mut labels: Vec<usize> = Vec::new();
        for _ in 0..options.max_iterations {
            let assigned: Vec<(usize, f32)> = data
                .outer_iter()
                .map(|x| {
                    let x = x.to_vec();
                    let mut best = (0usize, f64::INFINITY);
                    for (j, c) in centres.outer_iter().enumerate() {
                        let v = dist2(&x, &c.to_vec());
                        if v < best.1 {
                            best = (j, v);
                        }
                    }
                    (best.0, best.1 as f32)
                })
                .collect();
            let new_labels: Vec<usize> = assigned.iter().map(|a| a.0).collect();
            if new_labels == labels {
                break;
            }
            centres = update(data, &assigned, options.k);
            labels = new_labels;
        }
        Ok(centres)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// `clusters` well-separated blobs of `per` points in `d` dimensions.
    fn blobs(clusters: usize, per: usize, d: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Array2::<f32>::zeros((clusters * per, d));
        for c in 0..clusters {
            let centre: Vec<f32> = (0..d).map(|_| rng.random_range(-50.0..50.0)).collect();
            for p in 0..per {
                for j in 0..d {
                    out[[c * per + p, j]] = centre[j] + rng.random_range(-0.5..0.5);
                }
            }
        }
        out
    }

    #[test]
    fn same_seed_same_centres_other_seed_other_start() {
        let x = blobs(6, 40, 8, 1);
        let o = KMeansOptions {
            k: 6,
            max_iterations: 50,
            seed: 7,
        };
        let a = kmeans(x.view(), &o).unwrap();
        let b = kmeans(x.view(), &o).unwrap();
        assert_eq!(a, b);
        // Thread count does not matter.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let c = pool.install(|| kmeans(x.view(), &o).unwrap());
        assert_eq!(a, c);
        let s1 = plus_plus(x.view(), 6, 7);
        let s2 = plus_plus(x.view(), 6, 8);
        assert_ne!(s1, s2);
    }

    #[test]
    fn finds_well_separated_blobs() {
        let x = blobs(4, 50, 3, 2);
        let o = KMeansOptions {
            k: 4,
            max_iterations: 100,
            seed: 0,
        };
        let c = kmeans(x.view(), &o).unwrap();
        // Every blob's mean is one of the centres.
        for b in 0..4 {
            let mean = x
                .slice_axis(Axis(0), (b * 50..(b + 1) * 50).into())
                .mean_axis(Axis(0))
                .unwrap();
            let best = c
                .outer_iter()
                .map(|r| dist2(r.as_slice().unwrap(), mean.as_slice().unwrap()))
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1e-6, "blob {b}: {best}");
        }
    }

    #[test]
    fn refuses_bad_input() {
        let o = KMeansOptions {
            k: 5,
            max_iterations: 10,
            seed: 0,
        };
        assert!(kmeans(Array2::<f32>::zeros((3, 2)).view(), &o).is_err());
        let mut x = Array2::<f32>::zeros((10, 2));
        x[[4, 1]] = f32::NAN;
        assert!(kmeans(x.view(), &o).is_err());
        // Identical rows: defined centres, no NaN.
        let same = Array2::<f32>::ones((10, 2));
        let c = kmeans(same.view(), &o).unwrap();
        assert!(c.iter().all(|v| *v == 1.0));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]
        #[test]
        fn matches_the_naive_reference(k in 1usize..6, per in 3usize..30, d in 1usize..12, seed in 0u64..500) {
            let x = blobs(k, per, d, seed);
            let o = KMeansOptions { k, max_iterations: 30, seed };
            let fast = kmeans(x.view(), &o).unwrap();
            let slow = reference::kmeans(x.view(), &o).unwrap();
            for (a, b) in fast.iter().zip(slow.iter()) {
                prop_assert!((a - b).abs() < 1e-4, "{} vs {}", a, b);
            }
        }
    }
}
