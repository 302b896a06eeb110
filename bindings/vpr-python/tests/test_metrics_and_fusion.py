"""Fusion, metrics and labels on VPR-Bench's SPEDTEST matrices, imported by `vpr import`: the
known Recall@1 figures, and every figure equal to what `vpr recall --json` prints."""

from pathlib import Path

import numpy as np
import pytest

import vpr_toolkit as vt


@pytest.fixture(scope="module")
def sped(datasets: Path) -> vt.Dataset:
    return vt.Dataset(datasets / "sped-thumbs")


@pytest.fixture(scope="module")
def spedtest(shared: Path, sped: vt.Dataset, vpr, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """NetVLAD's, HOG's and CoHOG's SPEDTEST matrices as `vpr import vpr-bench` writes them."""
    out = tmp_path_factory.mktemp("spedtest")
    pre = shared / "vpr-bench/precomputed_matches/SPEDTEST"
    dataset = str(Path(sped.queries[0]).parents[1])
    paths = {}
    for t in ["NetVLAD", "HOG", "CoHOG"]:
        paths[t] = out / f"{t}.npy"
        vpr("import", "vpr-bench", str(pre / t / "precomputed_data_corrected.npy"), "--out", str(paths[t]), "--dataset", dataset)
    return paths


def test_recall_of_netvlad_and_of_its_fusion_with_hog_are_vpr_bench_s(spedtest: dict[str, Path], sped: vt.Dataset) -> None:
    netvlad, hog = (np.load(spedtest[t]) for t in ["NetVLAD", "HOG"])
    gt = sped.ground_truth
    assert len(gt) == netvlad.shape[0] == 607
    assert round(vt.recall_at_n(netvlad, gt, [1])[1], 4) == 0.6787
    assert round(vt.recall_at_n(hog, gt, [1])[1], 4) == 0.4992
    fused = vt.mpf(netvlad, hog)
    assert fused.dtype == np.float32 and fused.shape == netvlad.shape
    assert round(vt.recall_at_n(fused, gt, [1])[1], 4) == 0.7578
    # Fusion is the sum of each row min-max normalised, as numpy computes it.
    def norm(m: np.ndarray) -> np.ndarray:
        lo, hi = m.min(axis=1, keepdims=True), m.max(axis=1, keepdims=True)
        return (m - lo) / (hi - lo)
    np.testing.assert_allclose(fused, norm(netvlad) + norm(hog), atol=1e-6)
    # Two terms add the same in either order.
    assert vt.mpf(hog, netvlad).tobytes() == fused.tobytes()


def test_every_figure_equals_vpr_recall(spedtest: dict[str, Path], sped: vt.Dataset, vpr) -> None:
    dataset = str(Path(sped.queries[0]).parents[1])
    for names in [["NetVLAD"], ["NetVLAD", "HOG"], ["CoHOG"]]:
        args = ["recall", "--dataset", dataset, "--json"]
        for n in names:
            args += ["--similarity", str(spedtest[n])]
        expected = vpr.json(*args, "--n", "1,5,10,20,50")
        # Without `ns`, the figures `vpr recall` prints without `--n`.
        by_default = vpr.json(*args)
        matrices = [np.load(spedtest[n]) for n in names]
        s = matrices[0] if len(matrices) == 1 else vt.mpf(*matrices)
        got = vt.evaluate(s, sped.ground_truth, [1, 5, 10, 20, 50])
        assert got == expected
        # The ground truth given as its file reads the same.
        gt_file = Path(dataset) / "ground_truth_new.npy"
        assert vt.evaluate(s, gt_file, [1, 5, 10, 20, 50]) == expected
        assert vt.evaluate(s, gt_file) == by_default
        assert vt.pr_auc(s, gt_file) == expected["pr_auc"]
        assert vt.recall_at_100p(s, gt_file) == expected["recall@100p"]
        r = vt.recall_at_n(s, gt_file, [1, 5, 10])
        assert r == {n: expected[f"recall@{n}"] for n in [1, 5, 10]}


def test_top_k_is_the_fused_ranking(spedtest: dict[str, Path]) -> None:
    netvlad, hog = (np.load(spedtest[t]) for t in ["NetVLAD", "HOG"])
    fused = vt.mpf(netvlad, hog)
    idx, scores = vt.mpf_top_k(netvlad, hog, k=5)
    assert idx.dtype == np.int64 and idx.shape == (607, 5) and scores.shape == (607, 5)
    # Best first, ties to the lower index: numpy's stable sort of the negated scores.
    expected = np.argsort(-fused, axis=1, kind="stable")[:, :5]
    assert np.array_equal(idx, expected)
    assert np.array_equal(scores, np.take_along_axis(fused, idx, axis=1))
    # k past the references gives every reference.
    assert vt.mpf_top_k(netvlad[:3, :4], k=10)[0].shape == (3, 4)


def test_pair_labels_give_the_known_pair_recalls(spedtest: dict[str, Path], sped: vt.Dataset) -> None:
    netvlad, hog, cohog = (np.load(spedtest[t]) for t in ["NetVLAD", "HOG", "CoHOG"])
    labels = vt.pair_labels(netvlad, [hog, cohog], sped.ground_truth)
    assert labels["pairs"].shape == (607, 2) and labels["alone"].shape == (607, 3)
    assert labels["pairs"].dtype == np.uint8
    assert [round(x, 4) for x in labels["pairs"].mean(axis=0)] == [0.7578, 0.7002]
    assert [round(x, 4) for x in labels["alone"].mean(axis=0)] == [0.6787, 0.4992, 0.4942]
    assert labels["all_fused"].shape == (607,)


def test_ground_truth_files_and_rows(tmp_path: Path, datasets: Path) -> None:
    gt = vt.read_ground_truth(datasets / "corridor/ground_truth_new.npy")
    assert len(gt) == 111 and all(g.dtype == np.int64 for g in gt)
    assert [list(g) for g in gt] == [list(g) for g in vt.Dataset(datasets / "corridor").ground_truth]
    csv = tmp_path / "gt.csv"
    csv.write_text("query,refs\n0,1\n1,0 2\n")
    assert [list(g) for g in vt.read_ground_truth(csv)] == [[1], [0, 2]]
    s = np.array([[0.1, 0.9, 0.0], [0.2, 0.1, 0.8]], np.float32)
    assert vt.recall_at_n(s, [[1], [-1]], [1]) == {1: 0.5}
    assert vt.recall_at_n(s, csv, [1]) == {1: 1.0}


def test_bad_inputs_raise_the_library_s_errors(tmp_path: Path) -> None:
    s = np.zeros((2, 3), np.float32)
    with pytest.raises(ValueError, match="matrix 1: expected a 2-d float32 array, got a float64 array"):
        vt.mpf(s, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="technique 1"):
        vt.mpf(s, np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="technique 0 has a non-finite score for query 0 \\(reference 1\\)"):
        vt.mpf(np.array([[0.0, np.nan, 1.0]], np.float32))
    with pytest.raises(ValueError, match="k: 0: at least one"):
        vt.mpf_top_k(s, k=0)
    with pytest.raises(ValueError, match="k: -1: at least one"):
        vt.mpf_top_k(s, k=-1)
    with pytest.raises(ValueError, match=r"matrix 0: a broadcast array of shape \(100000, 100000\)"):
        vt.mpf(np.broadcast_to(np.float32(1), (100_000, 100_000)))
    with pytest.raises(ValueError, match="ground truth: expected a file, or per query a sequence of reference indices, got a float"):
        vt.recall_at_n(s, 5.0)
    with pytest.raises(ValueError, match="ground truth: expected a file"):
        vt.recall_at_n(s, [[0.5]])
    with pytest.raises(ValueError, match="ground truth: ground-truth row 1: negative reference index -2"):
        vt.recall_at_n(s, [[0], [-2]])
    with pytest.raises(ValueError, match="2 rows|queries"):
        vt.recall_at_n(s, [[0]])
    missing = tmp_path / "missing.npy"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        vt.read_ground_truth(missing)
    with pytest.raises(OSError, match="/dev/zero: not a regular file, not a ground-truth file"):
        vt.read_ground_truth("/dev/zero")
    junk = tmp_path / "junk.npy"
    junk.write_bytes(b"\x93NUMPY junk")
    with pytest.raises(ValueError, match=str(junk)):
        vt.read_ground_truth(junk)
