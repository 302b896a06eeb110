#!/usr/bin/env python3
"""Writes the bad-input corpus (needs numpy): small broken datasets, ground truth, matrices, models and
manifests, one case each, beside this script. The files are committed; rerun after changing a
case (python3 tests/corpus/generate.py). cases.toml lists each case, the command and the exact
error it must give; tests/tests/bad_input_corpus.rs runs them through `vpr`."""
import hashlib, io, json, os, pathlib, shutil, struct, zlib

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
for sub in ["datasets", "ground-truth", "matrices", "models", "manifests", "imports", "stores"]:
    shutil.rmtree(HERE / sub, ignore_errors=True)
    (HERE / sub).mkdir()


def png(path, value, w=8, h=6):
    """A tiny grey PNG without any imaging library."""
    raw = b"".join(b"\0" + bytes([value]) * w for _ in range(h))
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def npy(descr, shape, body, fortran=False):
    header = "{'descr': %r, 'fortran_order': %s, 'shape': %s, }" % (descr, fortran, repr(tuple(shape)))
    while (10 + len(header) + 1) % 64:
        header += " "
    header += "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + body


def f4(values):
    return b"".join(struct.pack("<f", v) for v in values)


GOOD_CSV = "query,refs\n0,0\n1,1\n2,2 1\n"


def dataset(name, queries=3, refs=3, gt=GOOD_CSV, gt_name="ground_truth.csv"):
    d = HERE / "datasets" / name
    for sub, n in [("query", queries), ("ref", refs)]:
        (d / sub).mkdir(parents=True, exist_ok=True)
        for i in range(n):
            png(d / sub / f"{i:07}.png", 40 * i)
    if gt is not None:
        (d / gt_name).write_bytes(gt.encode() if isinstance(gt, str) else gt)
    return d


# A valid dataset the matrix cases are checked against.
dataset("good")

# Datasets.
d = dataset("missing-ref"); shutil.rmtree(d / "ref")
d = dataset("empty-query"); shutil.rmtree(d / "query"); (d / "query").mkdir()
(d / "query" / ".keep").write_text("")  # git keeps no empty folder; hidden files are skipped
d = dataset("not-an-image"); (d / "query" / "notes.txt").write_text("hello")
d = dataset("corrupt-png"); (d / "ref" / "0000001.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
d = dataset("empty-jpg"); (d / "ref" / "0000003.jpg").write_bytes(b"")
d = dataset("no-index"); (d / "query" / "0000002.png").rename(d / "query" / "last.png")
d = dataset("duplicate-index"); shutil.copy(d / "query" / "0000001.png", d / "query" / "1.png")
dataset("no-ground-truth", gt=None)

# Ground truth in the project's CSV format, checked with its dataset.
dataset("gt-not-integer", gt="query,refs\n0,0\n1,x\n2,2\n")
dataset("gt-no-comma", gt="query,refs\n0,0\n1 1\n2,2\n")
dataset("gt-twice", gt="query,refs\n0,0\n0,1\n2,2\n")
dataset("gt-query-out-of-range", gt="query,refs\n0,0\n9,1\n2,2\n")
dataset("gt-negative-ref", gt="query,refs\n0,0\n1,-5\n2,2\n")
dataset("gt-ref-out-of-range", gt="query,refs\n0,0\n1,7\n2,2\n")
dataset("gt-too-few-rows", gt="query,refs\n0,0\n1,1\n")

# VPR-Bench ground-truth files (.npy holding a pickled object array), checked alone.
gt = HERE / "ground-truth"
(gt / "numeric.npy").write_bytes(npy("<f4", (3, 2), f4([0] * 6)))
(gt / "bad-pickle.npy").write_bytes(npy("|O", (3, 2), b"\x80\x02this is no pickle"))
(gt / "text.npy").write_text("query,refs\n0,0\n")
(gt / "truncated-header.npy").write_bytes(npy("|O", (3, 2), b"")[:40])


def object_array(shape, items):
    """An object array as numpy saves it (a pickle after the header)."""
    a = np.empty(len(items), dtype=object)
    for i, v in enumerate(items):
        a[i] = v
    buf = io.BytesIO()
    np.save(buf, a.reshape(shape), allow_pickle=True)
    return buf.getvalue()


(gt / "wrong-shape.npy").write_bytes(object_array((3, 3), [0, [0], 1] * 3))
(gt / "query-is-text.npy").write_bytes(object_array((2, 2), ["zero", [0], 1, [1]]))
(gt / "refs-are-text.npy").write_bytes(object_array((2, 2), [0, "all", 1, [1]]))
(gt / "query-twice.npy").write_bytes(object_array((2, 2), [0, [0], 0, [1]]))

# Similarity matrices, read by `vpr recall --dataset datasets/good`.
m = HERE / "matrices"
full = npy("<f4", (3, 3), f4([0.5] * 9))
(m / "truncated.npy").write_bytes(full[:-5])
(m / "text.npy").write_text("a,b\n1,2\n")
(m / "wrong-shape.npy").write_bytes(npy("<f4", (2, 3), f4([0.5] * 6)))
(m / "nan.npy").write_bytes(npy("<f4", (3, 3), f4([0.5, 0.1, float("nan")] + [0.0] * 6)))
(m / "one-dimensional.npy").write_bytes(npy("<f4", (9,), f4([0.5] * 9)))
(m / "huge-header.npy").write_bytes(npy("<f4", (1000000, 1000000), f4([0.0] * 4)))
# The header the npy fuzz target found: brackets nested 14 deep stalled the header parser.
nested = b"{'dr, #;hape': (0,       (0,    (             [ {   [ [ {'de _oe': (0,           {'de _oe': (0,            [ {       \n"
(m / "nested-header.npy").write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(nested)) + nested)
(m / "complex.npy").write_bytes(npy("<c8", (3, 3), b"\0" * 72))
(m / "big-endian.npy").write_bytes(npy(">f4", (3, 3), b"\0" * 36))
(m / "fortran.npy").write_bytes(npy("<f4", (3, 3), f4([0.5] * 9), fortran=True))
(m / "object.npy").write_bytes(object_array((3, 3), [0.5] * 9))
(m / "two-by-two.npy").write_bytes(npy("<f4", (2, 2), f4([0, 1, 1, 0])))
(m / "two-by-three.npy").write_bytes(npy("<f4", (2, 3), f4([0] * 6)))
(m / "infinite.npy").write_bytes(npy("<f4", (2, 2), f4([0, float("inf"), 1, 0])))
(m / "precomputed-five-items.npy").write_bytes(object_array((5,), [0, 1, 2, 3, 4]))

# Models, inside otherwise valid databases of `vpr localize --db`.
def safetensors(tensors, meta):
    header, data = {"__metadata__": meta}, b""
    for name, (shape, values) in tensors.items():
        b = f4(values)
        header[name] = {"dtype": "F32", "shape": list(shape), "data_offsets": [len(data), len(data) + len(b)]}
        data += b
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + data


CONFIG = {"base": "sad", "candidates": ["hog"], "none_class": False, "hidden": [2], "dropout": 0.1,
          "difference": "query-minus-ref"}
TENSORS = {
    "pca.mean": ((4,), [0] * 4), "pca.components": ((2, 4), [1, 0, 0, 0, 0, 1, 0, 0]), "pca.variances": ((2,), [1, 1]),
    "layers.0.weight": ((2, 2), [1, 0, 0, 1]), "layers.0.bias": ((2,), [0, 0]),
    "layers.1.weight": ((1, 2), [1, 1]), "layers.1.bias": ((1,), [0]),
}


def meta(fmt=1, config=CONFIG):
    return {"vpr-classifier": json.dumps({"format": fmt, "config": config})}


def database(name, model):
    d = HERE / "models" / name
    d.mkdir(parents=True)
    refs = npy("<f4", (3, 4), f4([0.0] * 12))
    techniques = []
    for t in ["sad", "hog"]:
        (d / f"{t}.npy").write_bytes(refs)
        techniques.append({"name": t, "fingerprint": {"technique": t}, "dim": 4, "file": f"{t}.npy",
                           "sha256": hashlib.sha256(refs).hexdigest()})
    (d / "model.safetensors").write_bytes(model)
    index = {"format": 1, "experiment": "corpus", "dataset": "good", "dataset_checksum": "0" * 64, "n_refs": 3,
             "base": "sad", "features": "sad", "candidates": ["hog"], "static_pair": "hog",
             "techniques": techniques, "model_sha256": hashlib.sha256(model).hexdigest()}
    (d / "index.json").write_text(json.dumps(index, indent=2) + "\n")


good_model = safetensors(TENSORS, meta())
database("not-safetensors", b"not a model at all")
database("truncated-model", good_model[: len(good_model) // 2])
database("model-format-2", safetensors(TENSORS, meta(fmt=2)))
database("model-missing-tensor", safetensors({k: v for k, v in TENSORS.items() if k != "layers.1.bias"}, meta()))
database("model-misfit-layers", safetensors({**TENSORS, "layers.1.weight": ((1, 3), [1, 1, 1])}, meta()))
database("model-no-metadata", safetensors(TENSORS, {}))

# Manifests: folders with datasets.toml, techniques.toml and experiments/.
DATASET = """[[dataset]]
name = "good"
folder = "good"
description = "three frames"
provenance = "generated"
licence = "CC0"
condition = "none"
source = "user"
obtain = "generate it"
"""
TECHNIQUES = """[[technique]]
name = "sad"
kind = "sad"

[[technique]]
name = "hog"
kind = "hog"
"""
EXPERIMENT = """name = "corpus"
datasets = [{ name = "good", role = "combined" }]
base = "sad"
candidates = ["hog"]
"""


def manifests(name, datasets=DATASET, techniques=TECHNIQUES, experiment=EXPERIMENT):
    d = HERE / "manifests" / name
    (d / "experiments").mkdir(parents=True)
    (d / "datasets.toml").write_text(datasets)
    (d / "techniques.toml").write_text(techniques)
    (d / "experiments" / "corpus.toml").write_text(experiment)


manifests("not-toml", datasets=DATASET + "name = \n")
manifests("unknown-field", datasets=DATASET + 'colour = "blue"\n')
manifests("dataset-twice", datasets=DATASET + "\n" + DATASET)
manifests("no-checksum", datasets=DATASET.replace('source = "user"\nobtain = "generate it"\n', ""))
manifests("bad-checksum", datasets=DATASET + 'checksum = "abc"\n')
manifests("technique-twice", techniques=TECHNIQUES + '\n[[technique]]\nname = "sad"\nkind = "sad"\n')
manifests("unknown-technique", experiment=EXPERIMENT.replace('["hog"]', '["hog", "nope"]'))
manifests("base-is-candidate", experiment=EXPERIMENT.replace('["hog"]', '["hog", "sad"]'))
manifests("no-datasets", experiment=EXPERIMENT.replace('[{ name = "good", role = "combined" }]', "[]"))
manifests("bad-dropout", experiment=EXPERIMENT + "[classifier]\ndropout = 1.5\n")
manifests("bad-role", experiment=EXPERIMENT.replace('"combined"', '"training"'))
manifests("bad-difference", experiment=EXPERIMENT + '[classifier]\ndifference = "sideways"\n')
manifests("bad-train-reference", experiment=EXPERIMENT + '[classifier]\ntrain_reference = "nearest"\n')
manifests("unknown-dataset", experiment=EXPERIMENT.replace('name = "good"', 'name = "elsewhere"'))

# --- Second round (issue #24): images, layouts, hostile pickles, imports, parameters. ---

# Images, each the one broken file of an otherwise good dataset.
from PIL import Image  # Pillow writes the JPEGs; only this generator needs it

def jpeg_bytes(w=16, h=12):
    buf = io.BytesIO()
    Image.fromarray(np.arange(w * h * 3, dtype=np.uint8).reshape(h, w, 3)).save(buf, "JPEG", quality=90)
    return buf.getvalue()

good_png = (HERE / "datasets" / "good" / "ref" / "0000001.png").read_bytes()
def image_case(name, data, file_name="0000001.png"):
    d = dataset("image-" + name)
    (d / "ref" / "0000001.png").unlink()
    (d / "ref" / file_name).write_bytes(data)
    return d

jpg = jpeg_bytes()
image_case("truncated-jpeg", jpg[: len(jpg) // 2], "0000001.jpg")
image_case("jpeg-no-end", jpg[:-2], "0000001.jpg")
# A JPEG whose frame header claims 65,500 x 65,500 pixels: 12 GB decoded.
sof = jpg.index(b"\xff\xc0")
image_case("jpeg-huge-frame", jpg[: sof + 5] + struct.pack(">HH", 65500, 65500) + jpg[sof + 9 :], "0000001.jpg")
def png_chunks(data):
    pos, out = 8, []
    while pos < len(data):
        n = struct.unpack(">I", data[pos : pos + 4])[0]
        out.append((data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]))
        pos += 12 + n
    return out
def png_from(chunks):
    return b"\x89PNG\r\n\x1a\n" + b"".join(
        struct.pack(">I", len(c)) + k + c + struct.pack(">I", zlib.crc32(k + c)) for k, c in chunks)
chunks = png_chunks(good_png)
image_case("png-huge-header", png_from([(b"IHDR", struct.pack(">IIBBBBB", 100000, 100000, 8, 0, 0, 0, 0))] + chunks[1:]))
image_case("png-zero-width", png_from([(b"IHDR", struct.pack(">IIBBBBB", 0, 6, 8, 0, 0, 0, 0))] + chunks[1:]))
bad_crc = bytearray(good_png); bad_crc[-20] ^= 0xFF
image_case("png-bad-crc", bytes(bad_crc))
image_case("png-truncated", good_png[: len(good_png) - 16])
image_case("gif-named-png", b"GIF89a\x01\x00\x01\x00\x00\x00\x00;")
d = dataset("image-folder-named-png"); (d / "ref" / "0000001.png").unlink(); (d / "ref" / "0000001.png").mkdir()
(d / "ref" / "0000001.png" / ".keep").write_text("")
d = dataset("image-symlink-loop"); (d / "ref" / "0000001.png").unlink(); os.symlink("0000001.png", d / "ref" / "0000001.png")
d = dataset("image-dangling-symlink"); (d / "ref" / "0000001.png").unlink(); os.symlink("gone.png", d / "ref" / "0000001.png")

# Layouts.
d = dataset("layout-gap", refs=4, gt="query,refs\n0,0\n1,1\n2,3\n"); (d / "ref" / "0000002.png").unlink()
dataset("layout-ref-past-end-kept-row", gt="query,refs\n0,0\n1,1\n2,2 9\n")
d = dataset("layout-nested-folder"); (d / "query" / "more").mkdir(); (d / "query" / "more" / ".keep").write_text("")
d = dataset("layout-query-is-file"); shutil.rmtree(d / "query"); (d / "query").write_text("not a folder")

# Hostile pickles (VPR-Bench ground truth and precomputed files are pickles inside .npy).
def object_npy(pickle_body, shape=(1,)):
    return npy("|O", shape, pickle_body)
def nested_pickle(depth):
    return b"\x80\x02" + b"]" * depth + b"a" * (depth - 1) + b"."
def memo_bomb_pickle(levels, width=10):
    body = b"\x80\x02](" + b"K\x00" * 1000 + b"eq\x00"
    for level in range(1, levels + 1):
        body += b"(" + (b"h" + bytes([level - 1])) * width + b"lq" + bytes([level])
    return body + b"."
(gt / "deep-nesting.npy").write_bytes(object_npy(nested_pickle(20000)))
(gt / "memo-bomb.npy").write_bytes(object_npy(memo_bomb_pickle(8)))
(gt / "memo-reused.npy").write_bytes(object_npy(b"\x80\x02]q\x00]q\x00."))
(gt / "marks-only.npy").write_bytes(object_npy(b"\x80\x02" + b"(" * 100000 + b"."))
# `os.system("touch pwned")` as Python's pickle would run it: never executed, only refused.
(gt / "runs-code.npy").write_bytes(object_npy(b"\x80\x02cos\nsystem\nq\x00X\x0b\x00\x00\x00touch pwnedq\x01\x85q\x02Rq\x03."))
(gt / "trailing-bytes.npy").write_bytes(object_array((1, 2), [0, [0]]) + b"garbage")
dataset("gt-npy-empty", gt=object_array((0, 2), []), gt_name="ground_truth_new.npy")
a = np.empty((2, 2), dtype=object); a[0, 0] = np.array([0]); a[0, 1] = np.array([0]); a[1, 0] = np.array([1]); a[1, 1] = np.array([1])
buf = io.BytesIO(); np.save(buf, a, allow_pickle=True); (gt / "query-as-array.npy").write_bytes(buf.getvalue())
(gt / "negative-ref.npy").write_bytes(object_array((2, 2), [0, [0], 1, [-3]]))

# VPR-Bench precomputed files whose items disagree, imported with `vpr import vpr-bench`.
imp = HERE / "imports"
def precomputed(q=None, r=None, s=None, m=None, enc=0.5, match=1e-5):
    m = np.array([[0.9, 0.1, 0.2], [0.3, 0.8, 0.1], [0.2, 0.3, 0.7]], dtype="<f4") if m is None else m
    q = np.arange(len(m), dtype=np.int64) if q is None else q
    r = np.argmax(m, axis=1).astype(np.int64) if r is None else r
    s = m[np.arange(len(m)), np.clip(r.astype(int), 0, m.shape[1] - 1)].astype(np.float64) if s is None else s
    a = np.empty(6, dtype=object)
    for i, v in enumerate([q, r, s, m, enc, match]):
        a[i] = v
    buf = io.BytesIO(); np.save(buf, a, allow_pickle=True)
    return buf.getvalue()
(imp / "good.npy").write_bytes(precomputed())
(imp / "retrieved-past-matrix.npy").write_bytes(precomputed(r=np.array([0, 1, 650])))
(imp / "retrieved-not-integer.npy").write_bytes(precomputed(r=np.array([0.0, 1.5, 2.0])))
(imp / "query-indices-shifted.npy").write_bytes(precomputed(q=np.array([1, 2, 3])))
(imp / "score-not-in-matrix.npy").write_bytes(precomputed(s=np.array([0.9, 0.8, 0.5])))
(imp / "retrieved-not-best.npy").write_bytes(precomputed(r=np.array([0, 1, 0])))
(imp / "negative-seconds.npy").write_bytes(precomputed(enc=-1.0))
nan_m = np.array([[0.9, np.nan, 0.2], [0.3, 0.8, 0.1], [0.2, 0.3, 0.7]], dtype="<f4")
(imp / "nan-in-matrix.npy").write_bytes(precomputed(m=nan_m, r=np.array([0, 1, 2]), s=np.array([0.9, 0.8, 0.7])))
(imp / "four-by-four.npy").write_bytes(precomputed(m=np.eye(4, dtype="<f4")))
(imp / "deep-nesting.npy").write_bytes(object_npy(nested_pickle(20000)))
(imp / "memo-bomb.npy").write_bytes(object_npy(memo_bomb_pickle(8)))

# Matrices, again through `vpr recall`/`vpr fuse`.
(m / "empty.npy").write_bytes(npy("<f4", (0, 0), b""))
(m / "short-body.npy").write_bytes(npy("<f4", (1000, 1000), f4([0.5] * 9)))
(m / "bool.npy").write_bytes(npy("|b1", (3, 3), b"\x01" * 9))
(m / "three-by-two.npy").write_bytes(npy("<f4", (3, 2), f4([0.5] * 6)))
(m / "good.npy").write_bytes(npy("<f4", (3, 3), f4([0.9, 0.1, 0.2, 0.3, 0.8, 0.1, 0.2, 0.3, 0.7])))

# Parameters: classifier settings libtorch cannot take, and technique sizes past their bounds.
manifests("lr-huge", experiment=EXPERIMENT + "[classifier]\nlearning_rate = 1e308\n")
manifests("hidden-zero", experiment=EXPERIMENT + "[classifier]\nhidden = [0]\n")
manifests("hidden-huge", experiment=EXPERIMENT + "[classifier]\nhidden = [4000000000]\n")
manifests("hidden-deep", experiment=EXPERIMENT + "[classifier]\nhidden = [8, 8, 8, 8, 8, 8, 8, 8, 8]\n")
manifests("batch-zero", experiment=EXPERIMENT + "[classifier]\nbatch_size = 0\n")
manifests("epochs-huge", experiment=EXPERIMENT + "[classifier]\nmax_epochs = 1000000000\n")
manifests("pca-zero", experiment=EXPERIMENT + "[classifier]\npca_dims = 0\n")
manifests("paper-with-split", experiment='protocol = "paper"\n' + EXPERIMENT + "[split]\ntrain = 0.7\nval = 0.1\n")
manifests("sad-huge", techniques=TECHNIQUES.replace('kind = "sad"', 'kind = "sad"\nparams = { width = 100000, height = 100000 }'))
manifests("hog-huge", techniques=TECHNIQUES.replace('kind = "hog"', 'kind = "hog"\nparams = { size = 1048576 }'))
manifests("unknown-kind", techniques=TECHNIQUES.replace('kind = "hog"', 'kind = "sift"'))
manifests("gt-negative-count", datasets=DATASET.replace('condition = "none"', 'condition = "none"\nn_queries = -3'))

# Localisation databases beyond the model: the index itself.
def database_with(name, change):
    database(name, good_model)
    d = HERE / "models" / name
    change(d)
database_with("index-not-json", lambda d: (d / "index.json").write_text("{ not json"))
database_with("index-format-2", lambda d: (d / "index.json").write_text(
    (d / "index.json").read_text().replace('"format": 1', '"format": 2')))
database_with("refs-changed", lambda d: (d / "hog.npy").write_bytes(npy("<f4", (3, 4), f4([1.0] * 12))))
database_with("refs-missing", lambda d: (d / "hog.npy").unlink())
database_with("model-changed", lambda d: (d / "model.safetensors").write_bytes(good_model + b" "))
# Artifact stores that cannot hold the artifact: a file where the dataset's folder goes.
(HERE / "stores" / "blocked").mkdir()
(HERE / "stores" / "blocked" / "good").write_text("a file where a folder should be")
print("corpus written to", HERE)

# --- Third round (issue #20): VPR_Tutorial's .npz, hloc's HDF5, positions. ---
import zipfile


def npz(path, members, compression=zipfile.ZIP_STORED):
    """A numpy .npz: a zip of NAME.npy members, as np.savez writes them (bytes given)."""
    with zipfile.ZipFile(path, "w", compression) as z:
        for name, data in members.items():
            # A fixed date, so that the archive's bytes do not change from run to run.
            z.writestr(zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0)), data,
                       compress_type=compression)


gt_dir = HERE / "ground-truth"
# A GThard whose header claims 65,536 x 65,536 bools (4 GiB) over 9 bytes of data.
npz(gt_dir / "npz-claims-huge.npz", {"GThard": npy("|b1", (65536, 65536), b"\x01" * 9)},
    zipfile.ZIP_DEFLATED)
npz(gt_dir / "npz-truncated.npz", {"GThard": npy("|b1", (3, 3), b"\x01" * 5)})
npz(gt_dir / "npz-no-gthard.npz", {"S": npy("<f4", (3, 3), f4([0.0] * 9))})
npz(gt_dir / "npz-three-dims.npz", {"GThard": npy("|b1", (3, 3, 1), b"\x01" * 9)})
npz(gt_dir / "npz-soft-other-shape.npz", {"GThard": npy("|b1", (3, 3), b"\x01\0\0\0\x01\0\0\0\x01"),
                                          "GTsoft": npy("|b1", (3, 2), b"\x01" * 6)})
(gt_dir / "npz-not-zip.npz").write_bytes(b"PK\x03\x04 but not a zip archive")
# Positions for `vpr gt from-csv`.
(gt_dir / "positions-bad-number.csv").write_text("x,y\n0,0\n1,north\n")
(gt_dir / "positions-no-columns.csv").write_text("lat,lon\n1,2\n")
(gt_dir / "positions-good.csv").write_text("x,y\n0,0\n10,0\n20,0\n")

imports_dir = HERE / "imports"
(imports_dir / "not-hdf5.h5").write_bytes(b"\x89HDF\r\n\x1a\n but nothing after the signature")
try:
    import h5py

    # hloc's layout with one descriptor declared 2^31 floats long but never written (a fill
    # value, no data): 8 GiB to read from a file of a few kilobytes.
    with h5py.File(imports_dir / "hdf5-claims-huge.h5", "w", libver="latest") as fd:
        fd.create_group("query/0.png").create_dataset(
            "global_descriptor", shape=(1 << 31,), dtype="f4", chunks=(1 << 20,), track_times=False)
    # A group holding a hard link to itself: a walk that follows it never ends.
    with h5py.File(imports_dir / "hdf5-loop.h5", "w", libver="latest") as fd:
        fd.create_group("query/0.png").create_dataset(
            "global_descriptor", data=np.ones(4, "f4"), track_times=False)
        fd["query/again"] = fd["query"]
    with h5py.File(imports_dir / "hdf5-lengths-differ.h5", "w", libver="latest") as fd:
        fd.create_group("query/0.png").create_dataset("global_descriptor", data=np.ones(4, "f4"), track_times=False)
        fd.create_group("ref/0.png").create_dataset("global_descriptor", data=np.ones(5, "f4"), track_times=False)
except ImportError:
    raise SystemExit("the HDF5 cases need h5py (pip install h5py)")
print("third-round cases written")
