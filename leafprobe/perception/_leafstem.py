"""Leaf versus stem (and anything else: pot, soil, carving debris) from eigen-features.

Two interchangeable per-point scorers give a leaf probability:

* :class:`LeafClassifier`: a small random forest trained on simulated plants' ground truth
  (``scripts/train_leaf_classifier.py``), shipped as plain arrays in
  ``leafprobe/perception/models/leaf_classifier.npz`` (no pickle) and evaluated here with numpy;
* :func:`rule_leaf_probability`: hand rules (planar at the largest scale, not linear, not vertical
  thin), used when asked for or as a baseline.

Then :func:`smooth_labels` averages the probability over the seed neighbour graph a few times
(a kNN vote that removes salt-and-pepper labels at leaf-petiole junctions, perception reference
§6.3) and thresholds it.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from leafprobe.errors import InputDataError

logger = logging.getLogger(__name__)

__all__ = [
    "LeafClassifier",
    "load_leaf_classifier",
    "train_leaf_classifier",
    "rule_leaf_probability",
    "smooth_labels",
    "DEFAULT_MODEL",
]

#: File name of the shipped model inside ``leafprobe/perception/models``.
DEFAULT_MODEL = "leaf_classifier.npz"


@dataclass(frozen=True)
class LeafClassifier:
    """A random forest as flat arrays (one concatenated node table for all trees).

    Attributes
    ----------
    feature_names : list of str
        Names of the input columns, in order (see :func:`leafprobe.perception._features.feature_names`).
    roots : (T,) int64 ndarray
        Index of each tree's root node in the node table.
    left, right : (K,) int64 ndarray
        Child node indices (-1 at a leaf node).
    feature : (K,) int64 ndarray
        Column tested at each split node.
    threshold : (K,) float64 ndarray
        Split threshold: go left when ``x[feature] <= threshold``.
    value : (K,) float64 ndarray
        Fraction of leaf-class training samples at each node.
    info : dict
        Training provenance (plants, seeds, accuracy), stored as JSON in the file.
    """

    feature_names: list[str]
    roots: NDArray[np.int64]
    left: NDArray[np.int64]
    right: NDArray[np.int64]
    feature: NDArray[np.int64]
    threshold: NDArray[np.float64]
    value: NDArray[np.float64]
    info: dict

    def predict_proba(self, values: ArrayLike, names: list[str]) -> NDArray[np.float64]:
        """Leaf probability of each row.

        Parameters
        ----------
        values : (M, F) array_like
            Features, columns named by ``names``.
        names : list of str
            Column names; every name in :attr:`feature_names` must be present.

        Returns
        -------
        (M,) float64 ndarray in [0, 1]

        Raises
        ------
        InputDataError
            A feature the model needs is missing.
        """
        x = np.asarray(values, dtype=np.float64)
        missing = [n for n in self.feature_names if n not in names]
        if missing:
            raise InputDataError(
                f"leaf classifier needs features {missing} that were not computed; compute them at "
                f"the scales it was trained with ({self.info.get('scales')})"
            )
        x = x[:, [names.index(n) for n in self.feature_names]]
        m = len(x)
        rows = np.arange(m)
        total = np.zeros(m)
        for root in self.roots:
            node = np.full(m, root, dtype=np.int64)
            while True:
                active = self.left[node] >= 0
                if not active.any():
                    break
                a = node[active]
                go_left = x[rows[active], self.feature[a]] <= self.threshold[a]
                node[active] = np.where(go_left, self.left[a], self.right[a])
            total += self.value[node]
        return total / len(self.roots)

    def save(self, path: str | Path) -> None:
        """Write the model as ``.npz`` (arrays + JSON text; loadable without pickle)."""
        np.savez_compressed(
            path, roots=self.roots, left=self.left, right=self.right, feature=self.feature,
            threshold=self.threshold, value=self.value,
            meta=np.array(json.dumps({"feature_names": self.feature_names, "info": self.info})),
        )


def load_leaf_classifier(path: str | Path | None = None) -> LeafClassifier:
    """Load a classifier file (default: the model shipped in the package).

    Raises
    ------
    InputDataError
        The file is missing or not a leaf-classifier file.
    """
    if path is None:
        ref = resources.files("leafprobe.perception").joinpath("models", DEFAULT_MODEL)
        if not ref.is_file():
            raise InputDataError(
                f"the shipped leaf classifier {DEFAULT_MODEL} is missing from leafprobe/perception/models; "
                "retrain it with `python scripts/train_leaf_classifier.py` or set segment.classifier = 'rules'"
            )
        path = Path(str(ref))
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            return LeafClassifier(
                feature_names=list(meta["feature_names"]), roots=z["roots"].astype(np.int64),
                left=z["left"].astype(np.int64), right=z["right"].astype(np.int64),
                feature=z["feature"].astype(np.int64), threshold=z["threshold"].astype(np.float64),
                value=z["value"].astype(np.float64), info=dict(meta.get("info", {})),
            )
    except (OSError, KeyError, ValueError) as err:
        raise InputDataError(f"'{path}' is not a leaf classifier file ({err})") from None


def train_leaf_classifier(values: ArrayLike, labels: ArrayLike, names: list[str], *,
                          n_trees: int = 24, max_depth: int = 9, min_samples_leaf: int = 20,
                          seed: int = 0, info: dict | None = None) -> LeafClassifier:
    """Fit a random forest (scikit-learn) and export it as a :class:`LeafClassifier`.

    Parameters
    ----------
    values : (M, F) array_like
        Features.
    labels : (M,) array_like of {0, 1}
        1 = leaf, 0 = anything else.
    names : list of str
        Column names of ``values``.
    n_trees, max_depth, min_samples_leaf : int
        Forest size (kept small so the model file stays tens of kB).
    seed : int
        Random seed of the forest.
    info : dict, optional
        Provenance stored in the file.
    """
    from sklearn.ensemble import RandomForestClassifier

    x = np.asarray(values, dtype=np.float64)
    y = np.asarray(labels).astype(int)
    rf = RandomForestClassifier(n_estimators=n_trees, max_depth=max_depth,
                                min_samples_leaf=min_samples_leaf, random_state=seed, n_jobs=1,
                                class_weight="balanced")
    rf.fit(x, y)
    roots, left, right, feat, thr, val = [], [], [], [], [], []
    offset = 0
    leaf_col = list(rf.classes_).index(1) if 1 in rf.classes_ else None
    for est in rf.estimators_:
        t = est.tree_
        k = t.node_count
        roots.append(offset)
        lft = t.children_left.astype(np.int64)
        rgt = t.children_right.astype(np.int64)
        left.append(np.where(lft >= 0, lft + offset, -1))
        right.append(np.where(rgt >= 0, rgt + offset, -1))
        feat.append(np.maximum(t.feature.astype(np.int64), 0))
        thr.append(t.threshold.astype(np.float64))
        v = t.value[:, 0, :]
        v = v / np.maximum(v.sum(axis=1, keepdims=True), 1e-12)
        val.append(v[:, leaf_col] if leaf_col is not None else np.zeros(k))
        offset += k
    return LeafClassifier(
        feature_names=list(names), roots=np.asarray(roots, dtype=np.int64),
        left=np.concatenate(left), right=np.concatenate(right), feature=np.concatenate(feat),
        threshold=np.concatenate(thr), value=np.concatenate(val), info=dict(info or {}),
    )


def rule_leaf_probability(values: ArrayLike, names: list[str]) -> NDArray[np.float64]:
    """Hand-rule leaf score in [0, 1] from the largest-scale features.

    A leaf is planar at the largest scale and not linear; a stem or petiole is linear there (its
    diameter is below the neighbourhood radius). Score = sigmoid of ``(P - L) / 0.1``.
    """
    x = np.asarray(values, dtype=np.float64)
    big = max(int(n.rsplit("_k", 1)[1]) for n in names)
    lin = x[:, names.index(f"linearity_k{big}")]
    pla = x[:, names.index(f"planarity_k{big}")]
    return 1.0 / (1.0 + np.exp(-(pla - lin) / 0.1))


def smooth_labels(prob: ArrayLike, neighbors: ArrayLike, *, iterations: int = 2,
                  threshold: float = 0.5) -> tuple[NDArray[np.float64], NDArray[np.int8]]:
    """Average a per-point probability over a neighbour graph, then threshold it.

    Parameters
    ----------
    prob : (M,) array_like
        Leaf probability per point.
    neighbors : (M, k) array_like of int
        Neighbour indices per point (itself included).
    iterations : int
        Number of averaging passes (0: no smoothing).
    threshold : float
        Probability above which a point is a leaf point.

    Returns
    -------
    prob : (M,) float64 ndarray
        Smoothed probability.
    label : (M,) int8 ndarray
        1 leaf, 0 other.
    """
    p = np.asarray(prob, dtype=np.float64).copy()
    nb = np.asarray(neighbors, dtype=np.int64)
    if len(p) and nb.shape[0] != len(p):
        raise InputDataError(f"neighbour graph has {nb.shape[0]} rows for {len(p)} points")
    for _ in range(int(iterations)):
        if len(p) == 0:
            break
        p = p[nb].mean(axis=1)
    return p, (p > threshold).astype(np.int8)
