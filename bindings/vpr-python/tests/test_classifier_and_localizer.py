"""The classifier and the online path from Python against `vpr`: a small experiment on corridor
(HOG-128 base, SAD and CoHOG-128 candidates) trained by `vpr train`; the module's predictions
equal those `vpr predict` stored, and its localisations the lines of `vpr localize`."""

import json
from pathlib import Path

import numpy as np
import pytest

import vpr_toolkit as vt

EXPERIMENT = """
name = "py-small"
datasets = [{ name = "corridor", role = "combined" }]
base = "hog-128"
candidates = ["sad", "cohog-128"]
[classifier]
pca_dims = 16
seed = 3
"""


class Trained:
    def __init__(self, vpr, datasets: Path, tmp: Path) -> None:
        exp = tmp / "py-small.toml"
        exp.write_text(EXPERIMENT)
        common = ["--data-root", str(datasets)]
        with_exp = ["--experiment", str(exp)]
        vpr(*common, "experiment", "similarity", *with_exp)
        vpr(*common, "labels", *with_exp)
        # One seed: the deployed model (the experiment's seed), the one `vpr predict` uses.
        vpr(*common, "train", "--seeds", "1", *with_exp)
        self.predicted = vpr.json(*common, "predict", "--json", *with_exp)
        artifacts = vpr.cwd / "artifacts"
        (self.model,) = artifacts.glob("_/py-small/model-*.safetensors")
        (predictions,) = artifacts.glob("corridor/py-small/predictions-*.npy")
        self.predictions = np.load(predictions)
        self.db = tmp / "db"
        vpr(*common, "index", "build", *with_exp, "--out", str(self.db))
        self.artifacts = artifacts
        self.vpr = vpr


@pytest.fixture(scope="module")
def trained(vpr, datasets: Path, tmp_path_factory: pytest.TempPathFactory) -> Trained:
    return Trained(vpr, datasets, tmp_path_factory.mktemp("experiment"))


def test_predictions_equal_vpr_predict_s(trained: Trained, datasets: Path) -> None:
    clf = vt.Classifier.load(trained.model)
    assert clf.base == "hog-128" and clf.candidates == ["sad", "cohog-128"]
    corridor = vt.Dataset(datasets / "corridor")
    base = vt.Technique.from_manifest("hog-128")
    q, r = base.describe(corridor.queries), base.describe(corridor.refs)
    assert clf.input_dim == q.shape[1]
    top1 = np.argmax(base.similarity(q, r), axis=1)
    chosen = clf.predict(q, r[top1])
    assert chosen.dtype == np.int64
    assert np.array_equal(chosen, trained.predictions)
    # One query at a time gives the same choice, and it is the largest candidate logit.
    assert clf.predict(q[7], r[top1[7]]) == chosen[7]
    logits = clf.logits(q, r[top1])
    assert np.array_equal(np.argmax(logits[:, :2], axis=1), chosen)
    # The share of each choice over the test split is what `vpr predict` printed.
    (row,) = trained.predicted
    test = chosen[-row["test_queries"]:]
    for c, (name, share) in enumerate(row["chosen_share"]):
        assert name == clf.candidates[c]
        assert abs(np.mean(test == c) - share) < 1e-12


def test_localize_equals_vpr_localize(trained: Trained, datasets: Path, repo: Path) -> None:
    db = vt.Database.open(trained.db)
    assert db.experiment == "py-small" and db.n_refs == 111 and db.base == "hog-128"
    localizer = vt.Localizer(db, artifacts=trained.artifacts, manifests=repo / "data-manifests")
    queries = vt.Dataset(datasets / "corridor").queries[:5]
    lines = trained.vpr("localize", "--db", str(trained.db), "--top", "3", *queries).splitlines()
    assert len(lines) == 5
    for path, line in zip(queries, lines):
        expected = json.loads(line)
        got = localizer.localize(path, top=3)
        assert got["query"] == expected["query"] == path
        assert got["chosen"] == expected["chosen"]
        # The same float32 scores: `vpr` prints each as the shortest decimal of its float32.
        as_f32 = lambda top: [(m["ref_idx"], np.float32(m["score"])) for m in top]  # noqa: E731
        assert as_f32(got["top"]) == as_f32(expected["top"])
        assert set(got["times"]) == set(expected["times"])
    # An array gives the line of its file, without `query`.
    from PIL import Image

    pixels = np.asarray(Image.open(queries[0]).convert("RGB"))
    got = localizer.localize(pixels, top=3)
    assert "query" not in got and as_f32(got["top"]) == as_f32(json.loads(lines[0])["top"])


def test_shortlist_and_ann_equal_vpr_localize_s(trained: Trained, datasets: Path, repo: Path) -> None:
    db = vt.Database.open(trained.db)
    ann = trained.db.parent / "base.usearch"
    if not ann.exists():
        trained.vpr("index", "ann", "--db", str(trained.db), "--out", str(ann))
    queries = vt.Dataset(datasets / "corridor").queries[:5]
    common = {"artifacts": trained.artifacts, "manifests": repo / "data-manifests"}
    for options, flags in [
        ({"fusion": "shortlist:20"}, ["--fusion", "shortlist:20"]),
        ({"fusion": "shortlist:20", "ann": ann}, ["--fusion", "shortlist:20", "--ann", str(ann)]),
    ]:
        localizer = vt.Localizer(db, **common, **options)
        lines = trained.vpr("localize", "--db", str(trained.db), "--top", "3", *flags, *queries)
        for path, line in zip(queries, lines.splitlines(), strict=True):
            expected, got = json.loads(line), localizer.localize(path, top=3)
            assert got["chosen"] == expected["chosen"] and got["certified"] == expected["certified"]
            as_f32 = lambda top: [(m["ref_idx"], np.float32(m["score"])) for m in top]  # noqa: E731
            assert as_f32(got["top"]) == as_f32(expected["top"]), options
        # An approximate shortlist is never certified.
        assert "ann" not in options or not got["certified"]
    with pytest.raises(ValueError, match="shortlist:0"):
        vt.Localizer(db, **common, fusion="shortlist:0")
    with pytest.raises(ValueError, match=str(ann)):
        vt.Localizer(db, **common, ann=ann)
    with pytest.raises(FileNotFoundError, match="missing.usearch"):
        vt.Localizer(db, **common, fusion="shortlist:20", ann=ann.parent / "missing.usearch")


def test_bad_files_raise_the_library_s_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="missing.safetensors"):
        vt.Classifier.load(tmp_path / "missing.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a model")
    with pytest.raises(ValueError, match=str(junk)):
        vt.Classifier.load(junk)
    with pytest.raises(OSError, match="/dev/zero: not a regular file, not a model"):
        vt.Classifier.load("/dev/zero")
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "nodb")):
        vt.Database.open(tmp_path / "nodb")


def test_wrong_descriptors_raise_value_error(trained: Trained) -> None:
    clf = vt.Classifier.load(trained.model)
    with pytest.raises(ValueError, match="float32"):
        clf.predict(np.zeros(clf.input_dim), np.zeros(clf.input_dim))
    with pytest.raises(ValueError, match=str(clf.input_dim)):
        clf.predict(np.zeros(3, np.float32), np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="as many rows"):
        clf.predict(np.zeros((2, clf.input_dim), np.float32), np.zeros((3, clf.input_dim), np.float32))
