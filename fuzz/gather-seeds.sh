#!/usr/bin/env bash
# Gathers seed inputs for the fuzz targets into a corpus folder (default fuzz/corpus, which git
# ignores): the shared VPR-Bench files and datasets' ground truth, the project's manifests,
# small generated .npy arrays, records and a model. Copies of ../shared files are never
# committed; this script is.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
shared="${VPR_SHARED:-$here/../../shared}"
out="${1:-$here/corpus}"
mkdir -p "$out"/{npy,ground_truth,precomputed,manifest,model,record}

n=0
for f in "$shared"/vpr-bench/ground-truth/*/ground_truth_new.npy "$shared"/datasets/*/ground_truth_new.npy; do
  cp "$f" "$out/ground_truth/gt-$((n++)).npy"
done
for f in "$shared"/vpr-bench/precomputed_matches/*/*/precomputed_data_corrected.npy; do
  cp "$f" "$out/precomputed/pre-$((n++)).npy"
done
# The ground truth pickles are object arrays too: good seeds for the precomputed reader's
# mismatch paths and the .npy header parser.
cp "$out"/ground_truth/gt-0.npy "$out/precomputed/"
cp "$out"/ground_truth/gt-0.npy "$out/npy/"
cp "$here"/../data-manifests/*.toml "$here"/../data-manifests/experiments/*.toml "$out/manifest/"

python3 - "$out" <<'PY'
import json, struct, sys, hashlib, pathlib
import numpy as np
out = pathlib.Path(sys.argv[1])
arrays = {
    "f4": np.arange(12, dtype="<f4").reshape(3, 4),
    "f8": np.linspace(0, 1, 6).reshape(2, 3),
    "i8": np.array([-1, 0, 5, 1 << 40], dtype="<i8"),
    "i4": np.arange(6, dtype="<i4").reshape(2, 3),
    "u1": np.array([[0, 255], [7, 9]], dtype="u1"),
    "b1": np.array([[True, False]]),
    "f4-3d": np.zeros((2, 2, 2), dtype="<f4"),
    "empty": np.zeros((0, 3), dtype="<f4"),
}
import io
for name, a in arrays.items():
    buf = io.BytesIO(); np.save(buf, a)
    (out / "npy" / f"{name}.npy").write_bytes(buf.getvalue())
    key = {"dataset": "corridor", "technique": "hog", "kind": "similarity", "fingerprint": "0123456789abcdef"}
    rec = {"key": key, "sha256": hashlib.sha256(buf.getvalue()).hexdigest(), "bytes": len(buf.getvalue())}
    (out / "record" / f"{name}.bin").write_bytes(json.dumps(rec, indent=2).encode() + b"\0" + buf.getvalue())
csv = b"query,refs\n0,0 1\n1,\n2,-1\n3,5\n"
(out / "ground_truth" / "gt.csv").write_bytes(csv)

def safetensors(tensors, meta):
    header, data = {"__metadata__": meta}, b""
    for name, a in tensors.items():
        a = np.ascontiguousarray(a, dtype="<f4"); b = a.tobytes()
        header[name] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [len(data), len(data) + len(b)]}
        data += b
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + data
config = {"base": "b", "candidates": ["x", "y"], "none_class": True, "hidden": [2], "dropout": 0.1, "difference": "query-minus-ref"}
model = safetensors({
    "pca.mean": np.ones(3), "pca.components": [[1, 0, 0], [0, 0, 1]], "pca.variances": [2, 1],
    "layers.0.weight": [[1, 0], [0, -1]], "layers.0.bias": [0, 0.5],
    "layers.1.weight": [[1, 0], [0, 1], [1, 1]], "layers.1.bias": [0, 0.1, -5],
}, {"vpr-classifier": json.dumps({"format": 1, "config": config})})
(out / "model" / "tiny.safetensors").write_bytes(model)

# Structure-aware seeds for the pickle bounds: object arrays (numpy's own framing) whose pickle
# nests lists thousands deep, and ones that reference one memoised list over and over (each
# level ten references to the level below), in the ground-truth and precomputed targets.
def object_npy(pickle_body):
    header = "{'descr': '|O', 'fortran_order': False, 'shape': (1,), }"
    header += " " * ((64 - (10 + len(header) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + pickle_body
def nested(depth):
    return b"\x80\x02" + b"]" * depth + b"a" * (depth - 1) + b"."
def memo_bomb(levels, width=10):
    body = b"\x80\x02](" + b"K\x00" * 1000 + b"eq\x00"
    for level in range(1, levels + 1):
        body += b"(" + (b"h" + bytes([level - 1])) * width + b"lq" + bytes([level])
    return body + b"."
import pickle as pk
sys.setrecursionlimit(100000)
deep = []
for _ in range(3000):
    deep = [deep]
a = np.empty(1, dtype=object); a[0] = deep
buf = io.BytesIO(); np.save(buf, a, allow_pickle=True)
shared_list = list(range(1000))
b = np.empty(2, dtype=object); b[0] = [shared_list] * 100; b[1] = [[shared_list] * 10] * 10
buf2 = io.BytesIO(); np.save(buf2, b, allow_pickle=True)
for target in ["ground_truth", "precomputed"]:
    (out / target / "deep-3000-numpy.npy").write_bytes(buf.getvalue())
    (out / target / "memo-shared-numpy.npy").write_bytes(buf2.getvalue())
    (out / target / "deep-5000.npy").write_bytes(object_npy(nested(5000)))
    (out / target / "memo-bomb-6.npy").write_bytes(object_npy(memo_bomb(6)))
PY
# A trained model and real records, if an artifact store is at hand.
store="${VPR_ARTIFACTS:-$here/../artifacts}"
if [ -d "$store" ]; then
  find "$store" -name 'model-*.safetensors' -size -2M | head -3 | while read -r f; do cp "$f" "$out/model/"; done
fi
echo "seeds in $out: $(find "$out" -type f | wc -l) files"
