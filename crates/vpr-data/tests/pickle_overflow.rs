//! Regression test: a pickled numpy array whose shape's product overflows `usize` is a clear
//! error naming the file, not an arithmetic overflow panic (found while fuzzing `precomputed`).

use std::path::Path;

use vpr_data::DataError;

#[test]
fn pickled_shape_whose_product_overflows_is_an_error_not_a_panic() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pickle_shape_overflow.npy");
    let bytes = std::fs::read(&path).unwrap();
    let err = vpr_data::precomputed_from_bytes(&path, bytes).unwrap_err();
    let DataError::UnexpectedContent {
        path: named,
        expected,
        found,
    } = &err
    else {
        panic!("{err:?}");
    };
    assert_eq!(named, &path);
    assert_eq!(*expected, "a numeric numpy array");
    assert_eq!(found, "16 bytes for shape [4294967296, 4294967296, 2]");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: expected a numeric numpy array, found 16 bytes for shape [4294967296, 4294967296, 2]",
            path.display()
        )
    );
}
