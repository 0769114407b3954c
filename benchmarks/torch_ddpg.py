"""A sequential PyTorch DDPG of the same shape as prl_jax's RL on ``fo``, for the speed
comparison in ``speed.py`` (optional: needs torch, which prl_jax does not depend on).

What a straightforward implementation does: one seed after the other, one environment
step at a time, the plant in numpy (forward Euler, dt = 0.01, x0 = 2, the ``fo``
regions), the same networks ((2, 64) ReLU MLPs, tanh actor head scaled to +-10, linear
critic on concat(obs, u)), Adam 1e-3 / 2e-3, tau = 0.005, Gaussian noise sigma = 0.05 in
normalised units, a 50 000-transition buffer, batch 64, one update per step once the
buffer holds a batch, no bootstrap on the terminal step.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from torch import nn

U_MAX, DT, N = 10.0, 0.01, 100


def mlp(n_in, n_out, width=64, layers=2):
    mods, d = [], n_in
    for _ in range(layers):
        mods += [nn.Linear(d, width), nn.ReLU()]
        d = width
    return nn.Sequential(*mods, nn.Linear(d, n_out))


def fo_step(x, u):
    """One Euler step of fo: (x', cost). R1: x > 1, 2x + u; R2: -x + u."""
    f = 2.0 * x + u if x > 1.0 else -x + u
    return x + f * DT, 0.5 * (x * x + u * u) * DT


def train(seed: int, episodes: int) -> float:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    actor, critic = mlp(2, 1), mlp(3, 1)
    actor_t, critic_t = mlp(2, 1), mlp(3, 1)
    actor_t.load_state_dict(actor.state_dict())
    critic_t.load_state_dict(critic.state_dict())
    a_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    c_opt = torch.optim.Adam(critic.parameters(), lr=2e-3)
    cap = 50_000
    buf = np.zeros((cap, 7), np.float32)   # obs(2), a, r, next_obs(2), done
    count = 0
    for _ in range(episodes):
        x = 2.0
        for k in range(N):
            obs = np.array([x, k * DT], np.float32)
            with torch.no_grad():
                a = torch.tanh(actor(torch.from_numpy(obs)))[0].item()
            a = float(np.clip(a + 0.05 * rng.standard_normal(), -1.0, 1.0))
            x, cost = fo_step(x, a * U_MAX)
            done = float(k == N - 1)
            buf[count % cap] = (obs[0], obs[1], a, -cost, x, (k + 1) * DT, done)
            count += 1
            if count < 64:
                continue
            b = torch.from_numpy(buf[rng.integers(0, min(count, cap), 64)])
            o, act, r, o2, d = b[:, :2], b[:, 2:3], b[:, 3], b[:, 4:6], b[:, 6]
            with torch.no_grad():
                y = r + (1 - d) * critic_t(torch.cat([o2, torch.tanh(actor_t(o2))], 1))[:, 0]
            c_loss = ((critic(torch.cat([o, act], 1))[:, 0] - y) ** 2).mean()
            c_opt.zero_grad()
            c_loss.backward()
            c_opt.step()
            a_loss = -critic(torch.cat([o, torch.tanh(actor(o))], 1)).mean()
            a_opt.zero_grad()
            a_loss.backward()
            a_opt.step()
            with torch.no_grad():
                for net, tgt in ((actor, actor_t), (critic, critic_t)):
                    for p, pt in zip(net.parameters(), tgt.parameters()):
                        pt.mul_(0.995).add_(0.005 * p)
    x, total = 2.0, 0.0
    with torch.no_grad():
        for k in range(N):
            u = torch.tanh(actor(torch.tensor([x, k * DT]))).item() * U_MAX
            x, c = fo_step(x, u)
            total += c
    return total


def run(seeds: int = 5, episodes: int = 200) -> dict:
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    costs = [train(s, episodes) for s in range(seeds)]
    return {"run_s": time.perf_counter() - t0, "final_cost_median": float(np.median(costs)),
            "env_steps": seeds * episodes * N, "torch": torch.__version__}
