"""What a deterministic evaluation says about the PRL selector (numpy, no JAX).

The sub-policies' numbering is arbitrary, so agreement with the plant's regions is taken
under the best one-to-one relabelling. A trajectory that stays in one region says
nothing about the selector (any constant choice "agrees" 100 %), so ``selector_report``
gives an agreement only when the trajectory visits at least two regions.
"""

from __future__ import annotations

import itertools

import numpy as np


def best_relabelling(choices, modes, n_choices: int, n_regions: int) -> tuple[float, dict[int, int]]:
    """The one-to-one map sub-policy -> region that maximises agreement, and that
    agreement (fraction of steps). Exhaustive up to 7 labels, greedy beyond."""
    choices, modes = np.asarray(choices), np.asarray(modes)
    n = max(n_choices, n_regions, int(choices.max(initial=0)) + 1, int(modes.max(initial=0)) + 1)
    confusion = np.zeros((n, n))
    np.add.at(confusion, (choices, modes), 1)
    if n <= 7:
        perm = max(itertools.permutations(range(n)), key=lambda p: confusion[np.arange(n), list(p)].sum())
        mapping = dict(enumerate(perm))
    else:
        mapping, c = {}, confusion.copy()
        for _ in range(n):
            i, j = np.unravel_index(np.argmax(c), c.shape)
            mapping[int(i)] = int(j)
            c[i, :], c[:, j] = -1, -1
    best = sum(confusion[i, j] for i, j in mapping.items())
    return float(best / max(len(modes), 1)), {int(i): int(j) for i, j in mapping.items()}


def best_label_agreement(choices, modes, n_choices: int, n_regions: int) -> float:
    """Fraction of steps where the acting sub-policy matches the plant's region, under
    the best one-to-one relabelling of sub-policies."""
    return best_relabelling(choices, modes, n_choices, n_regions)[0]


def selector_report(choices, modes, n_choices: int, n_regions: int) -> dict:
    """Regions the trajectory visits, sub-policies that act, and the agreement (None when
    fewer than two regions are visited, or for an actor with one policy (RL): then it
    measures nothing but the time spent in one region)."""
    choices, modes = np.asarray(choices), np.asarray(modes)
    visited = sorted(set(modes.tolist()))
    return {"regions_visited": visited, "subpolicies_used": sorted(set(choices.tolist())),
            "agreement": (best_label_agreement(choices, modes, n_choices, n_regions)
                          if len(visited) >= 2 and n_choices >= 2 else None)}
