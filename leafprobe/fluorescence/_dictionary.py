"""Dictionary learning on normalised traces: a few sparse codes per trace beyond one scalar.

After Lahlou et al. (NPQ "scores", reference fluorescence.md §8): every trace of one protocol is
resampled onto a common phase-aware grid (each phase cut into equal bins, the bin means kept:
flashes keep their shape although they last 1 s of 147), normalised by its sum (removing the
sensor gain and the 0-5 mm gap), and centred on the training mean; scikit-learn's
``MiniBatchDictionaryLearning`` learns ``n_atoms`` atoms; the codes of a trace are its sparse
coefficients (``lasso_lars``). The fitted model is plain arrays (``to_dict``/``from_dict``, JSON),
never a pickle.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from leafprobe.errors import InputDataError
from leafprobe.fluorescence._parameters import phase_indices
from leafprobe.fluorescence._protocols import FluorescenceProtocol
from leafprobe.fluorescence._trace import Trace

logger = logging.getLogger(__name__)

__all__ = ["TraceDictionary", "fit_trace_dictionary", "trace_features"]


def _bins_for(protocol: FluorescenceProtocol) -> list[int]:
    return [int(np.clip(round(p.duration_s / 2.0), 6, 30)) for p in protocol.phases]


def trace_features(traces: Sequence[Trace], protocol: FluorescenceProtocol,
                   bins: Sequence[int] | None = None) -> NDArray[np.float64]:
    """Phase-aware resampling of traces, normalised by the sum.

    Parameters
    ----------
    traces : sequence of Trace
        Traces of ``protocol``.
    protocol : FluorescenceProtocol
    bins : sequence of int, optional
        Bins per phase (default: duration/2 s, clipped to [6, 30]).

    Returns
    -------
    (n_traces, n_bins) float64 ndarray
        Each row sums to 1.

    Raises
    ------
    InputDataError
        A trace has too few samples in a phase, NaN values, or no signal.
    """
    bins = list(bins) if bins is not None else _bins_for(protocol)
    if len(bins) != len(protocol.phases):
        raise InputDataError(f"bins gives {len(bins)} counts for {len(protocol.phases)} phases")
    rows = []
    for n, tr in enumerate(traces):
        phases = phase_indices(tr, protocol)
        parts = []
        for k, (idx, nb) in enumerate(zip(phases, bins)):
            if idx.size < nb:
                raise InputDataError(
                    f"trace {n}: phase '{protocol.phases[k].name}' has {idx.size} samples for {nb} bins"
                )
            parts += [float(np.mean(tr.fluorescence[c])) for c in np.array_split(idx, nb)]
        row = np.asarray(parts)
        total = row.sum()
        if not np.isfinite(total) or total <= 0:
            raise InputDataError(f"trace {n} has no usable signal (sum {total})")
        rows.append(row / total)
    return np.vstack(rows)


@dataclass(frozen=True)
class TraceDictionary:
    """A learned dictionary of trace atoms (arrays only).

    Attributes
    ----------
    protocol : str
    bins : tuple of int
        Bins per phase of the feature grid.
    mean : (n_bins,) ndarray
        Training mean of the normalised features (subtracted before coding).
    atoms : (n_atoms, n_bins) ndarray
        Dictionary atoms (unit norm).
    transform_alpha : float
        Lasso penalty of the coding.
    """

    protocol: str
    bins: tuple[int, ...]
    mean: NDArray[np.float64]
    atoms: NDArray[np.float64]
    transform_alpha: float

    def transform(self, traces: Sequence[Trace], protocol: FluorescenceProtocol) -> NDArray[np.float64]:
        """Sparse codes of traces, (n_traces, n_atoms)."""
        from sklearn.decomposition import sparse_encode

        x = trace_features(traces, protocol, self.bins) - self.mean
        return sparse_encode(x, self.atoms, algorithm="lasso_lars", alpha=self.transform_alpha)

    def to_dict(self) -> dict:
        return {"protocol": self.protocol, "bins": list(self.bins), "mean": self.mean.tolist(),
                "atoms": self.atoms.tolist(), "transform_alpha": self.transform_alpha}

    @classmethod
    def from_dict(cls, d: dict) -> "TraceDictionary":
        return cls(protocol=d["protocol"], bins=tuple(d["bins"]), mean=np.asarray(d["mean"], dtype=float),
                   atoms=np.asarray(d["atoms"], dtype=float), transform_alpha=float(d["transform_alpha"]))


def fit_trace_dictionary(traces: Sequence[Trace], protocol: FluorescenceProtocol, *, n_atoms: int = 6,
                         alpha: float = 1e-6, seed: int = 0) -> tuple[TraceDictionary, NDArray[np.float64]]:
    """Learn a dictionary of trace shapes and return the codes of the training traces.

    Parameters
    ----------
    traces : sequence of Trace
        Training traces, all of ``protocol`` (at least ``n_atoms``).
    protocol : FluorescenceProtocol
    n_atoms : int
        Number of atoms (codes per trace).
    alpha : float
        Sparsity penalty (learning and coding), in units of the sum-normalised features.
    seed : int
        Random state of the learner.

    Returns
    -------
    dictionary : TraceDictionary
    codes : (n_traces, n_atoms) ndarray

    Raises
    ------
    InputDataError
        Fewer traces than atoms, or unusable traces.

    References
    ----------
    Mairal J et al. (2009) Online dictionary learning for sparse coding, ICML.
    """
    from sklearn.decomposition import MiniBatchDictionaryLearning

    if n_atoms < 1:
        raise InputDataError(f"n_atoms must be ≥ 1, got {n_atoms}")
    if len(traces) < n_atoms:
        raise InputDataError(f"dictionary learning needs at least n_atoms={n_atoms} traces, got {len(traces)}")
    bins = tuple(_bins_for(protocol))
    x = trace_features(traces, protocol, bins)
    mean = x.mean(axis=0)
    xc = x - mean
    # Scale so that alpha is relative to typical feature magnitudes.
    learner = MiniBatchDictionaryLearning(n_components=n_atoms, alpha=alpha, batch_size=min(64, len(traces)),
                                          transform_algorithm="lasso_lars", transform_alpha=alpha,
                                          random_state=seed, max_iter=30)
    codes = learner.fit_transform(xc)
    d = TraceDictionary(protocol=protocol.name, bins=bins, mean=mean, atoms=np.asarray(learner.components_),
                        transform_alpha=alpha)
    return d, codes
