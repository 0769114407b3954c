"""Figures: Fig. 3 learning-curve panels, trajectories, HJB residual maps (matplotlib, Agg)."""
