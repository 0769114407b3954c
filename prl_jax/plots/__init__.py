"""Figures: Fig. 3 learning-curve panels, trajectories, HJB residual maps.

Built on ``matplotlib.figure.Figure`` (no pyplot): the user's matplotlib backend is left
alone and nothing global changes.
"""
