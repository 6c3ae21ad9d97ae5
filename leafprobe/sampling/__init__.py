"""Active sensing: where to measure next on a plant, and where to mount leaf sensors.

Public API (implementations in private modules):

- the hierarchical model of a leaf indicator: :class:`Prior`, :func:`fit_posterior` →
  :class:`Posterior` (a prior from earlier leaves: :meth:`Prior.from_leaf_values`);
- what the user asks for and its uncertainty: :func:`spread`, :func:`ranking_discordance`;
- the policy: :class:`SamplingPlan`, :func:`decide` → :class:`Decision` (with the remaining
  leaves re-ordered as a tour from where the sensor is, :func:`open_tour`);
- placement of leaf-mounted devices: :func:`advise_placement` → :class:`Placement`, explained
  for a user by :func:`placement_advice` (``leafprobe advise``, the viewer).
"""

from leafprobe.sampling._model import Posterior, Prior, fit_posterior
from leafprobe.sampling._targets import TARGETS, ranking_discordance, spread
from leafprobe.sampling._tour import open_tour
from leafprobe.sampling._policy import Decision, SamplingPlan, decide, target_uncertainty
from leafprobe.sampling._placement import Placement, advise_placement
from leafprobe.sampling._advice import placement_advice

__all__ = [
    "Prior",
    "Posterior",
    "fit_posterior",
    "TARGETS",
    "spread",
    "ranking_discordance",
    "SamplingPlan",
    "Decision",
    "decide",
    "target_uncertainty",
    "open_tour",
    "Placement",
    "advise_placement",
    "placement_advice",
]
