"""Types of `vpr_toolkit`, the toolkit's Rust code from Python (see the module's docstrings)."""

import os
from collections.abc import Iterable, Sequence
from typing import Any, Optional, Union, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "__version__",
    "Classifier",
    "Database",
    "Dataset",
    "Localizer",
    "Technique",
    "evaluate",
    "mpf",
    "mpf_top_k",
    "pair_labels",
    "pr_auc",
    "read_ground_truth",
    "recall_at_100p",
    "recall_at_n",
    "technique_names",
]

__version__: str

_F32Matrix = npt.NDArray[np.float32]
"""A 2-d float32 array (any strides: it is read in place, never copied)."""

_Image = Union[npt.NDArray[np.uint8], str, "os.PathLike[str]"]
"""An `(H, W, 3)` RGB or `(H, W)` grey uint8 array, or an image file."""

_GroundTruth = Union[str, "os.PathLike[str]", Sequence[Sequence[int]], Sequence[npt.NDArray[np.int64]]]
"""A ground-truth file (VPR-Bench's pickled `.npy` or `query,ref` CSV), or per query the indices
of its correct references (`-1`, VPR-Bench's "no match", is ignored)."""

@final
class Technique:
    """A place-recognition technique.

    `Technique("hog")`, `Technique("sad", size=64)`, `Technique("onnx", model="net.onnx", ...)`
    with the parameters a manifest entry gives, or `Technique.from_manifest("cohog-128")`. A
    technique that learns (DenseVLAD, an ONNX `vlad` pooling or whitening) is made unfitted:
    `fit(images)` returns the fitted technique.
    """

    def __new__(cls, kind: str, **params: Any) -> "Technique": ...
    @staticmethod
    def from_manifest(
        name: str, manifests: Optional[Union[str, "os.PathLike[str]"]] = None, **overrides: Any
    ) -> "Technique":
        """The manifest entry `name` (from `manifests`, else `$VPR_MANIFESTS`, else the
        built-in entries), with `overrides` on its parameters."""
    def fit(self, images: Iterable[_Image]) -> "Technique":
        """The technique fitted on training `images`; refused for one that learns nothing."""
    def describe(self, images: Iterable[_Image]) -> _F32Matrix:
        """One float32 row per image, `(N, dim)`, described in parallel without the GIL."""
    def similarity(self, queries: _F32Matrix, refs: _F32Matrix) -> _F32Matrix:
        """The `(Q, R)` similarity of query rows against reference rows (higher is more
        similar), by the technique's own matching."""
    @property
    def name(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def learns(self) -> bool: ...
    @property
    def fitted(self) -> bool: ...
    @property
    def dim(self) -> int:
        """The length of one row (loads an ONNX network); ValueError while unfitted."""
    @property
    def fingerprint(self) -> str:
        """Everything that determines the descriptors, as JSON text; ValueError while unfitted."""

@final
class Dataset:
    """A dataset folder (`query/`, `ref/` and its ground truth, VPR-Bench's layout)."""

    def __new__(
        cls, path: Union[str, "os.PathLike[str]"], allow_gaps: bool = False
    ) -> "Dataset": ...
    @property
    def name(self) -> str: ...
    @property
    def queries(self) -> list[str]:
        """The query images in the toolkit's order: the rows of its similarity matrices."""
    @property
    def refs(self) -> list[str]:
        """The reference images in the toolkit's order: the columns."""
    @property
    def ground_truth(self) -> list[npt.NDArray[np.int64]]:
        """Per query, the indices of its correct references."""

@final
class Classifier:
    """The complementarity classifier `vpr train` exports (pure-Rust prediction)."""

    @staticmethod
    def load(path: Union[str, "os.PathLike[str]"]) -> "Classifier": ...
    def predict(self, query: npt.NDArray[np.float32], reference: npt.NDArray[np.float32]) -> Any:
        """The chosen candidate (index into `candidates`) from the base descriptors of a query
        and of its top-1 reference: an `int` for 1-d arguments (as `vpr localize` chooses), an
        int64 array for `(N, D)` rows of each (as `vpr predict` does)."""
    def logits(
        self, query: npt.NDArray[np.float32], reference: npt.NDArray[np.float32]
    ) -> _F32Matrix:
        """The network's outputs, `(N, outputs)`."""
    @property
    def base(self) -> str: ...
    @property
    def candidates(self) -> list[str]: ...
    @property
    def input_dim(self) -> int: ...

@final
class Database:
    """A reference database `vpr index build` wrote."""

    @staticmethod
    def open(path: Union[str, "os.PathLike[str]"]) -> "Database": ...
    @property
    def experiment(self) -> str: ...
    @property
    def dataset(self) -> str: ...
    @property
    def base(self) -> str: ...
    @property
    def candidates(self) -> list[str]: ...
    @property
    def n_refs(self) -> int: ...

@final
class Localizer:
    """A database's techniques, built once: the paper's online path."""

    def __new__(
        cls,
        db: Database,
        *,
        manifests: Optional[Union[str, "os.PathLike[str]"]] = None,
        artifacts: Optional[Union[str, "os.PathLike[str]"]] = None,
        data_root: Optional[Union[str, "os.PathLike[str]"]] = None,
        fusion: str = "mpf",
        ann: Optional[Union[str, "os.PathLike[str]"]] = None,
    ) -> "Localizer":
        """`fusion` is `"mpf"` or `"shortlist:K"`, `ann` the base's index `vpr index ann`
        wrote (with a shortlist only), as `vpr localize --fusion --ann` take them."""
    def localize(self, image: _Image, top: int = 5) -> dict[str, Any]:
        """One query as a line of `vpr localize`: `chosen`, `top` (`ref_idx`, `score`),
        `times`, `certified` under a shortlist, and `query` when given a path."""

def technique_names(manifests: Optional[Union[str, "os.PathLike[str]"]] = None) -> list[str]:
    """The technique entries `Technique.from_manifest` builds (VPR-Bench's precomputed
    matrices left out)."""

def mpf(*matrices: _F32Matrix) -> _F32Matrix:
    """Multi-process fusion: each query's row min–max normalised per matrix, then summed."""

def mpf_top_k(
    *matrices: _F32Matrix, k: int
) -> tuple[npt.NDArray[np.int64], _F32Matrix]:
    """The `k` best references per query under `mpf`, best first: indices and scores."""

def read_ground_truth(path: Union[str, "os.PathLike[str]"]) -> list[npt.NDArray[np.int64]]:
    """VPR-Bench's pickled ground truth or the CSV: per query its correct references."""

def recall_at_n(
    similarity: _F32Matrix, ground_truth: _GroundTruth, ns: Sequence[int] = ...
) -> dict[int, float]:
    """Recall@N for each N of `ns` (default 1, 5, 10); a query without a match is a failure
    (VPR-Bench)."""

def pr_auc(similarity: _F32Matrix, ground_truth: _GroundTruth) -> Optional[float]:
    """VPR-Bench's AUC-PR of the top-1 retrievals; None when none is correct."""

def recall_at_100p(similarity: _F32Matrix, ground_truth: _GroundTruth) -> Optional[float]:
    """VPR-Bench's recall at 100 % precision; None when no top-1 retrieval is correct."""

def evaluate(
    similarity: _F32Matrix,
    ground_truth: _GroundTruth,
    ns: Sequence[int] = ...,
    soft: Optional[_GroundTruth] = None,
) -> dict[str, Any]:
    """Every figure `vpr recall --json` prints, as that dict (`ns` as its `--n`, by default
    1, 5, 10)."""

def pair_labels(
    base: _F32Matrix, candidates: Sequence[_F32Matrix], ground_truth: _GroundTruth
) -> dict[str, npt.NDArray[np.uint8]]:
    """The paper's labels: `pairs` (Q, C), `alone` (Q, 1 + C), `all_fused` (Q,)."""
