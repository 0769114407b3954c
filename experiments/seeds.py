"""Seed lists as the experiments' command lines take them: ``first-last`` (inclusive) or a
comma-separated list."""

from __future__ import annotations


def seed_list(text: str) -> list[int]:
    """``"100-109"`` -> 100..109, ``"3,7"`` -> [3, 7]; ValueError for anything else."""
    try:
        if "-" in text:
            first, last = (int(v) for v in text.split("-"))
            return list(range(first, last + 1))
        return [int(v) for v in text.split(",") if v]
    except ValueError:
        raise ValueError(f"{text}: give first-last (100-109) or a comma-separated list") from None


def populations(seeds, size: int = 5) -> list[list[int]]:
    """``seeds`` in consecutive programs of ``size`` (a population each, for a population
    variant; the last may be shorter)."""
    seeds = list(seeds)
    return [seeds[i:i + size] for i in range(0, len(seeds), size)]
