"""Heat maps of V(x, t) and its HJB residual over (t, x) for 1-D plants, interface marked.

The residual is the continuous one of ``prl_jax.hjb.residual`` (or the one-step
discrete one, ``kind="bellman"``); the colour scale is symmetric about zero and clipped
at the 98th percentile of |R|, so a few points at a kink do not wash out the rest.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .. import hjb
from ..results import save_figure


def interfaces_1d(system, params, lo: float, hi: float, n: int = 2001) -> list[float]:
    """States x in [lo, hi] where the region of a 1-D plant changes (by bisection)."""
    import jax.numpy as jnp
    xs = np.asarray(jnp.linspace(lo, hi, n, dtype=params.x0.dtype))[:, None]
    modes = np.asarray(hjb._modes(params, xs, system=system))
    idx = np.nonzero(modes[1:] != modes[:-1])[0]
    if len(idx) == 0:
        return []
    pts = hjb.interface_points(system, params, xs[idx], xs[idx + 1])
    return [float(v) for v in np.asarray(pts)[:, 0]]


def residual_map(value_fn, system, params, path, *, x_range, n_x: int = 121, n_t: int = 101,
                 kind: str = "hjb", policy=None, trajectories: dict | None = None,
                 title: str | None = None, **kwargs) -> str:
    """Two panels over (t, x): V and the residual R, with the interface(s) as dashed
    lines and ``trajectories`` ({label: states (N+1, 1)}) overlaid. Saves to ``path``
    (any matplotlib format) and returns it as a string."""
    if system.n_x != 1:
        raise ValueError(f"plant {system.name!r}: the (t, x) heat map needs n_x = 1, got {system.n_x}")
    lo, hi = (float(v) for v in x_range)
    if not lo < hi:
        raise ValueError(f"x_range must be (lo, hi) with lo < hi, got {x_range!r}")
    g = hjb.on_grid(value_fn, system, params, [lo], [hi], n_points=n_x, n_t=n_t, kind=kind,
                    policy=policy, **kwargs)
    ts, xs = np.asarray(g.ts), np.asarray(g.xs[0, :, 0])
    v, r = np.asarray(g.value).T, np.asarray(g.residual).T   # (n_x, n_t)
    lim = float(np.nanpercentile(np.abs(r), 98)) or 1.0
    fig = Figure(figsize=(11, 4.2), constrained_layout=True)
    axes = fig.subplots(1, 2, sharey=True)
    extent = (ts[0], ts[-1], xs[0], xs[-1])
    im0 = axes[0].imshow(v, origin="lower", aspect="auto", extent=extent, cmap="viridis")
    fig.colorbar(im0, ax=axes[0], label="V(x, t) (cost-to-go)")
    im1 = axes[1].imshow(r, origin="lower", aspect="auto", extent=extent, cmap="RdBu_r",
                         vmin=-lim, vmax=lim)
    label = "HJB residual R(x, t)" if kind == "hjb" else "Bellman residual"
    fig.colorbar(im1, ax=axes[1], label=f"{label} (clipped at ±{lim:.3g})")
    dt = system.dt
    for ax in axes:
        for i, xi in enumerate(interfaces_1d(system, params, lo, hi)):
            ax.axhline(xi, color="k", ls="--", lw=1.2, label="interface" if i == 0 else None)
        for name, states in (trajectories or {}).items():
            st = np.asarray(states)[:, 0]
            ax.plot(np.arange(len(st)) * dt, st, lw=1.5, label=name)
        ax.set_xlabel("t")
        ax.set_xlim(ts[0], ts[-1])
        ax.set_ylim(lo, hi)
    axes[0].set_ylabel(system.state_names[0] if system.state_names else "x")
    axes[0].legend(loc="best", fontsize=8)
    r_all = hjb.region_stats(g.residual, g.mode, system)["all"]
    axes[1].set_title(f"mean |R| = {r_all['mean_abs']:.3g}, max |R| = {r_all['max_abs']:.3g}", fontsize=9)
    fig.suptitle(title or f"{system.name}: value function and {label.split(' (')[0]}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    return str(path)
