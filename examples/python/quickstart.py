"""Quickstart of `vpr_toolkit`: describe a dataset's two folders with two techniques, fuse them
by multi-process fusion, and print Recall@1 of each and of the fusion.

    python examples/python/quickstart.py [DATASET]   # default: ../shared/datasets/corridor
"""

import os
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt

import vpr_toolkit as vt


def main() -> None:
    shared = Path(os.environ.get("VPR_SHARED", Path(__file__).parents[2] / "../shared"))
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else shared / "datasets/corridor"
    dataset = vt.Dataset(root)
    matrices: dict[str, npt.NDArray[np.float32]] = {}
    for name in ["hog", "sad"]:
        technique = vt.Technique.from_manifest(name)
        queries = technique.describe(dataset.queries)  # (Q, dim) float32
        refs = technique.describe(dataset.refs)
        matrices[name] = technique.similarity(queries, refs)  # (Q, R)
    matrices["hog + sad"] = vt.mpf(matrices["hog"], matrices["sad"])
    for name, similarity in matrices.items():
        recall = vt.recall_at_n(similarity, dataset.ground_truth, [1])[1]
        print(f"{dataset.name}: {name:<10} Recall@1 {recall:.4f}")


if __name__ == "__main__":
    main()
