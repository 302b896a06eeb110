"""Techniques from Python against `vpr similarity` on corridor, bit for bit; arrays against
files; fitting; and bad inputs raising the library's errors."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import vpr_toolkit as vt


@pytest.fixture(scope="module")
def corridor(datasets: Path) -> vt.Dataset:
    return vt.Dataset(datasets / "corridor")


@pytest.mark.parametrize("name", ["hog", "cohog", "sad"])
def test_similarity_equals_vpr_similarity_bit_for_bit(name: str, corridor: vt.Dataset, vpr, tmp_path: Path) -> None:
    out = tmp_path / f"{name}.npy"
    vpr("similarity", "--dataset", str(Path(corridor.queries[0]).parents[1]), "--technique", name, "--out", str(out))
    expected = np.load(out)
    t = vt.Technique.from_manifest(name)
    q = t.describe(corridor.queries)
    r = t.describe(corridor.refs)
    assert q.dtype == np.float32 and q.shape == (111, t.dim)
    s = t.similarity(q, r)
    assert s.dtype == np.float32 and s.shape == expected.shape == (111, 111)
    assert s.tobytes() == expected.tobytes()


def test_kind_and_parameters_make_the_manifest_entry() -> None:
    # techniques.toml's `hog-128` is HOG at a working size of 128.
    entry = vt.Technique.from_manifest("hog-128")
    direct = vt.Technique("hog", size=128)
    assert entry.fingerprint == direct.fingerprint
    assert entry.name == "hog-128" and direct.name == "hog" and direct.kind == "hog"
    assert vt.Technique.from_manifest("hog", size=128).fingerprint == direct.fingerprint


def test_built_in_manifests_are_the_repository_s(repo: Path) -> None:
    assert vt.technique_names() == vt.technique_names(repo / "data-manifests")
    assert {"sad", "hog", "cohog", "densevlad-128-raw"} <= set(vt.technique_names())


def test_arrays_equal_files_whatever_their_layout(corridor: vt.Dataset) -> None:
    hog = vt.Technique("hog")
    paths = corridor.queries[:4]
    # Pillow decodes JPEG with libjpeg-turbo, as the toolkit does: the same pixels.
    pixels = [np.asarray(Image.open(p).convert("RGB")) for p in paths]
    from_files = hog.describe(paths)
    assert hog.describe(pixels).tobytes() == from_files.tobytes()
    # A view with strides (every other column of a widened copy) and a Fortran-ordered copy.
    strided = [np.repeat(p, 2, axis=1)[:, ::2] for p in pixels]
    assert not strided[0].flags["C_CONTIGUOUS"]
    fortran = [np.asfortranarray(p) for p in pixels]
    assert hog.describe(strided).tobytes() == from_files.tobytes()
    assert hog.describe(fortran).tobytes() == from_files.tobytes()
    with pytest.raises(ValueError, match=r"image 0: a broadcast array of shape \(100000, 100000, 3\)"):
        hog.describe([np.broadcast_to(np.zeros(3, np.uint8), (100_000, 100_000, 3))])
    grey = np.asarray(Image.open(paths[0]).convert("L"))
    assert hog.describe([grey]).shape == (1, hog.dim)


def test_similarity_reads_views_in_place(corridor: vt.Dataset) -> None:
    sad = vt.Technique("sad")
    rows = sad.describe(corridor.queries[:6])
    full = sad.similarity(rows, rows)
    # A transposed-back, non-contiguous view gives the same matrix as a contiguous copy.
    view = np.asfortranarray(rows)
    assert not view.flags["C_CONTIGUOUS"]
    assert sad.similarity(view, rows).tobytes() == full.tobytes()
    assert np.all(np.argmax(full, axis=1) == np.arange(6))


def test_a_technique_that_learns_is_fitted_into_a_new_value(corridor: vt.Dataset) -> None:
    t = vt.Technique("densevlad", words=16, pca_dims=0, longer_side=64)
    assert t.learns and not t.fitted
    with pytest.raises(ValueError, match="call fit"):
        t.describe(corridor.queries[:1])
    fitted = t.fit(corridor.refs[:20])
    assert fitted.fitted and not t.fitted
    again = t.fit(corridor.refs[:20])
    assert fitted.fingerprint == again.fingerprint
    rows = fitted.describe(corridor.queries[:3])
    assert rows.shape == (3, fitted.dim) and np.all(np.isfinite(rows))
    with pytest.raises(ValueError, match="learns nothing"):
        vt.Technique("hog").fit(corridor.refs[:2])
    with pytest.raises(ValueError, match="fit: no training images"):
        t.fit([])


def test_a_fitted_technique_equals_vpr_similarity_bit_for_bit(corridor: vt.Dataset, vpr, tmp_path: Path) -> None:
    # Outside an experiment `vpr similarity` fits a learned technique on the dataset's references;
    # smaller than the entry (fewer words, pixels and training descriptors) to keep the test short.
    out = tmp_path / "densevlad.npy"
    sets = {"words": 32, "longer_side": 64, "training_descriptors": 20000}
    args = [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]
    vpr("similarity", "--dataset", str(Path(corridor.queries[0]).parents[1]), "--technique", "densevlad-128-raw", *args, "--out", str(out))
    t = vt.Technique.from_manifest("densevlad-128-raw", **sets).fit(corridor.refs)
    s = t.similarity(t.describe(corridor.queries), t.describe(corridor.refs))
    assert s.tobytes() == np.load(out).tobytes()


def test_bad_inputs_raise_the_library_s_errors(tmp_path: Path) -> None:
    hog = vt.Technique("hog")
    rows = np.zeros((2, hog.dim), np.float32)
    with pytest.raises(ValueError, match=r"queries: expected a 2-d float32 array, got a float64 array of shape \(2, 3\)"):
        hog.similarity(np.zeros((2, 3)), rows)
    with pytest.raises(ValueError, match=f"technique `hog`: descriptors have 3 values, expected {hog.dim}"):
        hog.similarity(np.zeros((2, 3), np.float32), rows)
    with pytest.raises(ValueError, match=r"image 1: expected \(H, W, 3\) RGB or \(H, W\) grey uint8"):
        hog.describe([np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8, 4), np.uint8)])
    with pytest.raises(ValueError, match="image 0: expected .* got a float32 array"):
        hog.describe([np.zeros((8, 8, 3), np.float32)])
    with pytest.raises(ValueError, match="image 0: 0x8 pixels"):
        hog.describe([np.zeros((0, 8, 3), np.uint8)])
    missing = tmp_path / "missing.jpg"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        hog.describe([missing])
    not_image = tmp_path / "notes.jpg"
    not_image.write_text("not an image")
    with pytest.raises(ValueError, match=str(not_image)):
        hog.describe([not_image])
    with pytest.raises(ValueError, match="unknown field `colour`"):
        vt.Technique("sad", colour=1)
    with pytest.raises(ValueError, match="unknown variant `sift`"):
        vt.Technique("sift")
    with pytest.raises(ValueError, match="`nope`"):
        vt.Technique.from_manifest("nope")
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        vt.Technique("onnx", model=str(tmp_path / "missing.onnx"), input="x", width=224, height=224, output="y")


def test_describing_releases_the_gil(corridor: vt.Dataset) -> None:
    import threading

    import sys

    cohog = vt.Technique("cohog")
    started, done = threading.Event(), threading.Event()
    result: list[np.ndarray] = []

    def work() -> None:
        started.set()
        result.append(cohog.describe(corridor.refs[:40]))
        done.set()

    # No forced hand-over of the GIL within the test: only a call that releases it lets this
    # thread run while the worker is inside it.
    interval = sys.getswitchinterval()
    sys.setswitchinterval(60)
    try:
        worker = threading.Thread(target=work)
        worker.start()
        started.wait()
        # Each turn waits on `done` (releasing the GIL, so the worker can finish); were the GIL
        # held through `describe`, this thread would first run after it and turn 0 times.
        turns = 0
        while not done.wait(0.001):
            turns += 1
        worker.join()
    finally:
        sys.setswitchinterval(interval)
    assert turns > 0
    assert result[0].tobytes() == cohog.describe(corridor.refs[:40]).tobytes()


def test_an_onnx_network_from_its_model_path(corridor: vt.Dataset, vpr, tmp_path: Path) -> None:
    import os

    model = os.environ.get("VPR_OPENNSFW_MODEL", "")
    if not Path(model).is_file():
        pytest.fail("VPR_OPENNSFW_MODEL names no model (cargo xtask setup installs open_nsfw)")
    out = tmp_path / "resnet-s2.npy"
    vpr("similarity", "--dataset", str(Path(corridor.queries[0]).parents[1]), "--technique", "resnet-s2", "--out", str(out))
    # techniques-onnx.toml's `resnet-s2`, its model given by path and left unpinned.
    t = vt.Technique(
        "onnx", model=model, input="input:0", layout="nhwc", width=224, height=224,
        resize="shorter-side-crop", resize_shorter=256, colour="bgr", mean=[104.0, 117.0, 123.0],
        output="Relu_39:0", output_layout="nchw", pooling="average", l2_normalise=True,
        matching="cosine", batch_size=8,
    )
    assert t.kind == "onnx" and t.dim == 512
    s = t.similarity(t.describe(corridor.queries), t.describe(corridor.refs))
    assert s.tobytes() == np.load(out).tobytes()
