"""What the population's convergence rule (``Config.patience`` with ``population_every``)
would have done to a finished run, from its recorded kept-best costs.

Until the rule stops a population, the run is bit for bit the run without it
(``tests/test_population.py``), so one long run answers every patience at once: where
the population would have stopped, and each member's kept-best cost there. This is the
rule of ``prl_jax.population.converge``, written again in numpy from the records.
"""

from __future__ import annotations

import numpy as np


def kept_best_steps(eval_C, eval_episodes) -> list[list[list[float]]]:
    """Per run, the ``[episode, cost]`` points at which its kept-best cost fell: the
    running minimum of its finite evaluations after training began (``eval_C[:, 0]`` is
    the evaluation before any training, which kept-best does not count)."""
    steps = []
    for costs in np.asarray(eval_C, float):
        best, points = np.inf, []
        for episode, c in zip(np.asarray(eval_episodes)[1:], costs[1:]):
            if np.isfinite(c) and c < best:
                best = float(c)
                points.append([int(episode), best])
        steps.append(points)
    return steps


def kept_best_at(points, episode: int) -> float:
    """A run's kept-best cost after ``episode`` episodes (+inf before its first finite one)."""
    below = [c for e, c in points if e <= episode]
    return below[-1] if below else np.inf


def population_stop(steps, episodes: int, per_block: int, patience: float, tol: float) -> int:
    """The episode at which the rule stops the population (every member at once), -1 if
    never: its best cost (the lowest of its members' kept-best) has not fallen by a
    fraction ``tol`` for ``patience`` episodes."""
    best, since, tol = np.float32(np.inf), 0.0, np.float32(tol)  # in the trainer's float32
    for episode in range(per_block, episodes + 1, per_block):
        after = np.float32(min(kept_best_at(points, episode) for points in steps))
        gained = np.isfinite(after) and (not np.isfinite(best) or after < best - tol * abs(best))
        best = min(best, after)
        since = 0.0 if gained else since + per_block
        if patience > 0 and since >= patience:
            return episode
    return -1


def stopped(steps, episodes: int, per_block: int, patience: float, tol: float, chunk_episodes: int,
            run_s: float) -> dict:
    """The rule applied to one program's runs: where it stops, the episodes it would run
    (to the end of the chunk after the stop's: chunks of ``chunk_episodes`` go out one
    ahead, ``prl_jax.execution.converging_chunks``), each run's kept-best cost there, and
    the run time pro rata of the episodes (an estimate: the time is not measured)."""
    stop = population_stop(steps, episodes, per_block, patience, tol)
    ran = episodes if stop < 0 else min(episodes, ((stop - 1) // chunk_episodes + 2) * chunk_episodes)
    return {"patience": patience, "tol": tol, "stopped_at": stop, "episodes_run": ran,
            "best_costs": [kept_best_at(points, stop if stop > 0 else episodes) for points in steps],
            "run_s_pro_rata": run_s * ran / episodes}
