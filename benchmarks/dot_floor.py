"""The floor of an update's own products: each matmul of a group's update timed alone, at its shape.

    python benchmarks/dot_floor.py                     # the three one-layer PRL groups and three others, ~7 min
    python benchmarks/dot_floor.py --group mr,prl,1,64,64,10 --png dot_floor.png

The roofline's *shapes* rate (``roofline.py``, ``group_profile.py``) is one chain of
(runs, batch, width) @ (runs, width, width) products. An update is made of other products
too: first layers that read the 2-6 numbers of a state (and an action), heads that write
one value or n_d logits, and the backward products of all of them, whose thin shapes run far below the
square ones' rate. How fast can a group's updates be, given *its* products? On one core, as a
sweep runs a group, in one process per call:

1. the update's products: every ``dot_general`` of the update as the block runs it (the
   rule's update, ``vmap``-ed over the group's runs, traced with its backward pass), with
   its shapes and how often a step runs it (scan bodies times their length);
2. each distinct product timed alone, in both operand orders (XLA compiles
   ``transpose(dot(a, b))``, the form autodiff writes a weight gradient in, as ``dot(b,
   a)`` where that is faster): a chain of links, each the product of an input moved by
   the sum of the last link's output (the dependency that keeps the loop from hoisting
   it; the output is carried, so it is written to memory as in a program, and the sum
   cannot fuse into the product, which YNNPACK would otherwise do, never writing the
   output), less the same chain without the product (the output carried unchanged, whose
   sum XLA may hoist: a product's time keeps one read of its output); the faster order is
   kept;
3. the sum over the products, times how often each runs: the *products' floor* of one
   update. Against it: the roofline's shapes floor (the update's FLOPs at the forward
   chain's rate, one core), the issue's 80 % target (that floor / 0.8), the updates on
   one fixed batch and the whole block (``group_profile.py``'s). Every program is called
   once a round, all in turn, and the best of the rounds is kept, so that the machine's
   drift falls on all alike;
4. the products' share of the fixed-batch updates' kernel time as they run in the
   program (a profiler trace: YNNPACK's fusions and XLA's dots against all kernels).

Where the products' floor is above the 80 % target, the target asks for the update's
matmuls to run faster than XLA:CPU runs each of them on its own, with nothing else
between them: below what this machine's arithmetic does at these shapes.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import group_profile as gp  # noqa: E402

GROUPS = [("fo", "prl", 1, 64, 64, 10), ("mr", "prl", 1, 64, 64, 10), ("spring", "prl", 1, 64, 64, 10),
          ("mr", "rl", 1, 64, 64, 5), ("fo", "prl", 2, 64, 64, 10), ("mr", "prl", 2, 128, 128, 10)]


class Product(collections.namedtuple("Product", "lhs rhs dims")):
    """One ``dot_general``'s operand shapes and dimension numbers (hashable)."""

    @property
    def flops(self) -> int:
        (_, rc), (_, rb) = self.dims
        free_rhs = math.prod(n for i, n in enumerate(self.rhs) if i not in rc and i not in rb)
        return 2 * math.prod(self.lhs) * free_rhs

    def swapped(self) -> Product:
        """The same product with its operands swapped: its output is this one's, transposed
        (XLA compiles ``transpose(dot(a, b))`` as ``dot(b, a)`` where that is faster, and
        autodiff's weight gradients are written so: ``networks.dense``)."""
        (lc, rc), (lb, rb) = self.dims
        return Product(self.rhs, self.lhs, ((rc, lc), (rb, lb)))

    def label(self) -> str:
        (lc, rc), (lb, rb) = self.dims
        return f"{list(self.lhs)} . {list(self.rhs)} (contract {list(lc)}|{list(rc)}, batch {list(lb)}|{list(rb)})"


def products(jaxpr, times: int = 1, out: collections.Counter | None = None) -> collections.Counter:
    """Product -> how often one evaluation of ``jaxpr`` runs it: its own ``dot_general``s
    and those of the jaxprs inside it (a scan's body times its length, a cond's costliest
    branch; a while loop, whose trip count is not known, is refused). An operand that is
    a ``transpose`` of another array is taken as that array, the permutation folded into
    the dimension numbers, as XLA's transpose folding compiles it (``networks.dense``'s
    weight gradient is such a product of a row-major copy of x^T)."""
    out = collections.Counter() if out is None else out
    transposed = {}  # a transpose's output -> (its input's shape, the permutation)
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "transpose":  # out axis d is the source's axis perm[d], through a chain of transposes
            v = eqn.invars[0]
            shape, perm = transposed.get(v, (tuple(v.aval.shape), tuple(range(v.aval.ndim))))
            transposed[eqn.outvars[0]] = (shape, tuple(perm[i] for i in eqn.params["permutation"]))
            continue
        if name == "dot_general":
            (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
            shapes, axes = [], []
            for v, (c, b) in zip(eqn.invars[:2], ((lc, lb), (rc, rb))):
                shape, perm = transposed.get(v, (tuple(v.aval.shape), tuple(range(v.aval.ndim))))
                shapes.append(shape)
                axes.append((tuple(int(perm[i]) for i in c), tuple(int(perm[i]) for i in b)))
            (lc, lb), (rc, rb) = axes
            out[Product(shapes[0], shapes[1], ((lc, rc), (lb, rb)))] += times
            continue
        if name == "while":
            raise ValueError("the update runs a while loop: its products' count is not known")
        if name == "cond":
            branches = [products(b.jaxpr) for b in eqn.params["branches"]]
            for p, n in max(branches, key=lambda c: sum(p.flops * n for p, n in c.items())).items():
                out[p] += n * times
            continue
        k = times * (eqn.params["length"] if name == "scan" else 1)
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                inner = getattr(sub, "jaxpr", sub)  # a ClosedJaxpr's jaxpr, or a Jaxpr
                if hasattr(inner, "eqns"):
                    products(inner, k, out)
    return out


def link_programs(p: Product) -> tuple[tuple, tuple, int]:
    """Two chains of ``links`` links: of ``p`` (the input moved by the sum of the last
    link's output, then the product: the output is carried into the next link, so that
    it is written to memory as in a program, and no reduction fuses into the product),
    and the same chain without the product, its output carried unchanged (the loop's and
    the input's update's cost; XLA may hoist the sum of an unchanged output, so the
    product's time keeps one read of its output); each (compiled, args), and ``links``."""
    import jax
    import jax.numpy as jnp
    links = int(min(4000, max(200, 2e8 / p.flops)))
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    lhs, rhs = 0.1 * jax.random.normal(k1, p.lhs), 0.1 * jax.random.normal(k2, p.rhs)
    out = 0.1 * jax.random.normal(k3, jax.eval_shape(lambda a, b: jax.lax.dot_general(a, b, p.dims), lhs, rhs).shape)

    def chain(product):
        def run(lhs, rhs, out):
            def link(carry, _):
                x, y = carry
                x = x + 1e-9 * jnp.sum(y)
                return (x, product(x, rhs, y)), None
            return jax.lax.scan(link, (lhs, out), None, length=links)[0]
        return run
    return (*((jax.jit(chain(product)).lower(lhs, rhs, out).compile(), (lhs, rhs, out))
              for product in (lambda x, r, y: jax.lax.dot_general(x, r, p.dims),
                              lambda x, r, y: y)), links)


def floor(plant: str, actor: str, a_l: int, a_hid: int, batch: int, runs: int, per_block: int, rounds: int) -> dict:
    """The products' floor of a group's update against its roofline and its measured
    step, every program timed once a round, in turn, best of ``rounds``."""
    import jax
    import roofline

    g = gp.filled_group(plant, actor, a_l, a_hid, batch, runs, per_block)
    rule, hp = g.trainer.rule, g.hp
    batches = jax.vmap(lambda b, k: rule.sample(b, k, g.count))(g.state.buffer, g.keys)
    update = jax.vmap(lambda learner, b, k: rule.update(learner, b, k, hp)[0])
    found = products(jax.make_jaxpr(update)(g.state.learner, batches, g.keys).jaxpr)
    forward, forward_args, forward_flop = gp.rate_chains(runs, batch, a_hid)["forward"]
    fixed, fixed_args = gp.updates_program(g, True)
    calls = {"block": (lambda: g.block(g.state), g.steps), "fixed": (lambda: fixed(*fixed_args), g.steps),
             "forward": (lambda: forward(*forward_args), 1)}
    for i, p in enumerate(found):
        for j, q in enumerate((p, p.swapped())):
            (f, args), (e, empty_args), links = link_programs(q)
            calls[i, j] = (lambda f=f, args=args: f(*args), links)
            calls[i, j, "empty"] = (lambda e=e, args=empty_args: e(*args), links)
    best, _ = gp.best_median(gp.in_turn({k: c for k, (c, _) in calls.items()}, rounds, 1))
    s = {k: best[k] / 1e3 / n for k, (_, n) in calls.items()}  # seconds per step, per link
    # each product in the faster of its two operand orders: with its link, and alone
    order = {p: min((0, 1), key=lambda j: s[i, j] - s[i, j, "empty"]) for i, p in enumerate(found)}
    link = {p: s[i, order[p]] for i, p in enumerate(found)}
    bare = {p: max(s[i, order[p]] - s[i, order[p], "empty"], 0.0) for i, p in enumerate(found)}
    t_links, t_products = (sum(n * t[p] for p, n in found.items()) for t in (link, bare))
    # the products' share of the update's kernel time as it runs (a profiler trace of the
    # fixed-batch updates: YNNPACK's fusions and XLA's own dots against all kernels)
    kernels = [(n, us) for n, us in gp.kernel_events(gp.trace_events(lambda a: (fixed(*a),), fixed_args))
               if not n.startswith(("while", "cond"))]  # a loop's or a cond's own event spans its kernels
    in_program = sum(us for n, us in kernels if n.startswith(("ynn", "dot"))) / sum(us for _, us in kernels)
    flop = roofline.update_flops(g.config) * runs
    rate = forward_flop / s["forward"]
    rows = sorted(({"product": (p.swapped() if order[p] else p).label(), "per_step": n, "us_each": bare[p] * 1e6,
                    "us_link": (link[p] - bare[p]) * 1e6, "mflop_each": p.flops / 1e6,
                    "gflops": p.flops / bare[p] / 1e9 if bare[p] else None, "share_of_floor": n * bare[p] / t_products}
                   for p, n in found.items()), key=lambda r: -r["share_of_floor"])
    return {"group": gp.group_label((plant, actor, a_l, a_hid, batch, runs)), "steps": g.steps,
            "mflop_per_step": flop / 1e6, "product_mflop_per_step": sum(p.flops * n for p, n in found.items()) / 1e6,
            "products_per_step": sum(found.values()), "distinct_products": len(found),
            "forward_gflops": rate / 1e9, "shapes_floor_ms": flop / rate * 1e3, "target_ms": flop / rate / 0.8 * 1e3,
            "products_with_links_ms": t_links * 1e3, "products_floor_ms": t_products * 1e3,
            "fixed_batch_ms": s["fixed"] * 1e3, "products_share_in_program": in_program,
            "block_ms": s["block"] * 1e3, "products": rows}


def plot(rows: list[dict], path: str, machine: str) -> None:
    """Each group's step, its updates and its products as multiples of its roofline floor
    (1: the FLOPs at the forward chain's rate), the 80 % target a line at 1.25."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    kinds = [("products_floor_ms", "its products, each timed alone", "#d62728"),
             ("products_in_program_ms", "its products as they run in the updates (profiler's share)", "#9467bd"),
             ("fixed_batch_ms", "updates on one fixed batch", "#1f77b4"),
             ("block_ms", "the block: all of training", "#ff7f0e")]
    rows = [{**r, "products_in_program_ms": r["products_share_in_program"] * r["fixed_batch_ms"]} for r in rows]
    y = np.arange(len(rows))
    h = 0.8 / len(kinds)
    fig, ax = plt.subplots(figsize=(10, 1.2 + 0.6 * len(rows)))
    for i, (key, label, colour) in enumerate(kinds):
        ax.barh(y + (i - (len(kinds) - 1) / 2) * h, [r[key] / r["shapes_floor_ms"] for r in rows], h, label=label,
                color=colour)
    ax.axvline(1.0, color="#555555", lw=1, label="roofline: the update's FLOPs at the forward chain's rate")
    ax.axvline(1.25, color="#2ca02c", lw=2, ls="--", label="the 80 % target (the roofline / 0.8)")
    ax.set_yticks(y, [r["group"] for r in rows])
    ax.invert_yaxis()
    ax.set_xlabel("time per training step, as a multiple of the group's roofline floor (one core)")
    ax.set_title(f"Where the target sits against what the products allow ({machine}; shorter is faster)", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    gp.group_arguments(p, "the three one-layer PRL groups, mr RL (1, 64, 64), fo PRL (2, 64, 64) and mr PRL "
                          "(2, 128, 128)", rounds=5)
    p.add_argument("--top", type=int, default=6, help="products listed per group (default 6)")
    p.add_argument("--json", help="also write the figures to this JSON file")
    p.add_argument("--png", help="also draw them into this figure")
    p.add_argument("--replot", metavar="JSON", help="only draw --png from a --json of an earlier run")
    args = p.parse_args()
    if args.replot:
        if not args.png:
            sys.exit("dot_floor: --replot draws into --png; name one")
        saved = json.loads(Path(args.replot).read_text())
        return plot(saved["groups"], args.png, saved["machine"])
    groups = gp.parse_groups(args.group, "dot_floor") if args.group else GROUPS
    where = gp.one_core()
    import jax
    print(f"machine: {gp.cpu_name()}, {where}, jax {jax.__version__}; tuned option set, blocks of {args.episodes} "
          "episodes; ms per training step", flush=True)
    rows = []
    for g in groups:
        r = floor(*g, per_block=args.episodes, rounds=args.rounds)
        rows.append(r)
        print(f"\n{r['group']}: {r['mflop_per_step']:.1f} MFLOP an update over its runs, {r['product_mflop_per_step']:.1f}"
              f" of them in {r['products_per_step']} products of {r['distinct_products']} shapes")
        print(f"  roofline, the FLOPs at the forward chain's {r['forward_gflops']:.1f} GFLOP/s  {r['shapes_floor_ms']:.3f} ms;"
              f" the 80 % target {r['target_ms']:.3f} ms")
        print(f"  its products, each timed in a chain {r['products_with_links_ms']:.3f} ms; without the chain's links"
              f" {r['products_floor_ms']:.3f} ms"
              f"  (the best share of the roofline they allow: {r['shapes_floor_ms'] / r['products_floor_ms']:.0%})")
        print(f"  updates on one fixed batch          {r['fixed_batch_ms']:.3f} ms"
              f"  (the products' floor: {r['products_floor_ms'] / r['fixed_batch_ms']:.0%} of it; its products as they"
              f" run: {r['products_share_in_program']:.0%} of its kernels' time)")
        print(f"  the block (all of training)         {r['block_ms']:.3f} ms"
              f"  ({r['shapes_floor_ms'] / r['block_ms']:.0%} of the roofline)")
        for q in r["products"][:args.top]:
            print(f"    {q['per_step']:3d} x {q['product']}: {q['us_each']:.1f} us each (+{q['us_link']:.1f} of its link),"
                  f" {q['gflops'] or float('inf'):.1f} GFLOP/s,"
                  f" {q['share_of_floor']:.0%} of the floor", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": gp.cpu_name(), "groups": rows}, indent=1))
    if args.png:
        plot(rows, args.png, gp.cpu_name())


if __name__ == "__main__":
    main()
