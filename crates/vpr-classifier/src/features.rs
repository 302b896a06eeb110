//! Difference-vector features: for each (query, reference) pair, the PCA projection of the
//! difference of their base descriptors.
//!
//! During training the reference is the ground truth's first listed correct reference; at
//! inference it is the base technique's top-1 retrieval, which is all a robot has.

use ndarray::{Array2, ArrayView2, Axis};

use crate::model::Difference;
use crate::pca::Pca;
use crate::{ClassifierError, Result};

/// Features (pairs × k) of `(query, reference)` index pairs into the descriptor matrices.
pub fn difference_features(
    pca: &Pca,
    difference: Difference,
    queries: ArrayView2<'_, f32>,
    refs: ArrayView2<'_, f32>,
    pairs: &[(usize, usize)],
) -> Result<Array2<f32>> {
    for m in [queries, refs] {
        if m.ncols() != pca.input_dim() {
            return Err(ClassifierError::Dim {
                expected: pca.input_dim(),
                found: m.ncols(),
            });
        }
    }
    let mut out = Array2::<f32>::zeros((pairs.len(), pca.output_dim()));
    for (mut row, &(q, r)) in out.axis_iter_mut(Axis(0)).zip(pairs) {
        let (a, b) = match difference {
            Difference::QueryMinusRef => (queries.row(q), refs.row(r)),
            Difference::RefMinusQuery => (refs.row(r), queries.row(q)),
        };
        row.assign(&pca.transform_difference(a, b));
    }
    Ok(out)
}

/// The base technique's top-1 reference of each query (ties to the lower index, a NaN never
/// wins; [`vpr_fusion::argmax`], the toolkit's one argmax).
pub fn top1(similarity: ArrayView2<'_, f32>) -> Vec<usize> {
    similarity
        .axis_iter(Axis(0))
        .map(|row| vpr_fusion::argmax(row).unwrap_or(0))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn sign_and_pairs() {
        let pca = Pca {
            mean: array![9.0, 9.0],
            components: array![[1.0, 0.0], [0.0, 2.0]],
            variances: array![1.0, 1.0],
        };
        let q = array![[1.0f32, 1.0], [3.0, 0.0]];
        let r = array![[0.0f32, 0.0], [1.0, 1.0]];
        let f = difference_features(
            &pca,
            Difference::QueryMinusRef,
            q.view(),
            r.view(),
            &[(1, 1), (0, 0)],
        )
        .unwrap();
        assert_eq!(f, array![[2.0, -2.0], [1.0, 2.0]]);
        let g = difference_features(
            &pca,
            Difference::RefMinusQuery,
            q.view(),
            r.view(),
            &[(1, 1)],
        )
        .unwrap();
        assert_eq!(g, array![[-2.0, 2.0]]);
        assert_eq!(
            top1(array![[0.1f32, 0.5, 0.5], [2.0, 1.0, 0.0]].view()),
            vec![1, 0]
        );
    }
}
