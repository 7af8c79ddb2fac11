"""Benchmark of the safety FIS (fuzzy risk factor alpha) on one core.

Times `RiskFactorFis.alpha`, one scalar evaluation as the safety service makes it per closest
point (mean and p99 over --repeats evaluations of random inputs), against the 0.02 ms goal of
issue 4; `RiskFactorFis.alpha_batch` on a batch of --batch inputs (time per sample); and, when
scikit-fuzzy is importable, one `skfuzzy.control` evaluation of the same system in the same run
(set the three inputs, compute, read alpha), with the ratio of the two means.

    python benchmarks/bench_fis.py --repeats 20000 --seed 1
"""

from __future__ import annotations

import one_core  # first: numpy on one thread, the repository importable

# isort: split


import argparse
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from functools import reduce
from typing import Any

import numpy as np

from services.safety_fis.fuzzy import TABLE_I_RULES, FisParams, RiskFactorFis

GOAL_MS = 0.02
SKFUZZY_QUOTED_MS = 0.2  # issue 4: "scikit-fuzzy takes about 0.2 ms here"
Inputs = list[tuple[float, float, float]]


def random_inputs(rng: np.random.Generator, params: FisParams, n: int) -> Inputs:
    """Inputs over every universe, half of them inside the membership transitions."""
    columns = []
    for universe, z, s in (
        (params.d_dot_universe, params.d_dot_negative, params.d_dot_positive),
        (
            params.velocity_product_universe,
            params.velocity_product_negative,
            params.velocity_product_positive,
        ),
        (params.temperature_universe, params.temperature_cold, params.temperature_warm),
    ):
        wide = rng.uniform(*universe, n)
        narrow = rng.uniform(min(z[0], s[0]), max(z[1], s[1]), n)
        columns.append(np.where(rng.random(n) < 0.5, wide, narrow).tolist())
    return list(zip(*columns, strict=True))


def per_call_us(fn: Callable[[float, float, float], object], inputs: Inputs) -> np.ndarray:
    return one_core.per_call_s(fn, inputs) * 1e6


def block_mean_us(fn: Callable[[float, float, float], object], inputs: Inputs) -> float:
    return one_core.block_mean_s(fn, inputs) * 1e6


def bench_scalar(fis: RiskFactorFis, inputs: Inputs) -> float:
    fis.alpha(*inputs[0])  # warm-up
    block = block_mean_us(fis.alpha, inputs)
    calls = per_call_us(fis.alpha, inputs)
    p99 = float(np.percentile(calls, 99))
    print(f"RiskFactorFis.alpha (scalar): {len(inputs)} evaluations of random inputs")
    print(
        f"  mean {block:.2f} us (loop-timed), per call: mean {calls.mean():.2f} us, "
        f"p99 {p99:.2f} us, max {calls.max():.1f} us"
    )
    passed = max(block, p99) <= GOAL_MS * 1e3
    print(
        f"  goal {GOAL_MS} ms per evaluation: mean is {block / (GOAL_MS * 1e3):.2f} and p99 "
        f"{p99 / (GOAL_MS * 1e3):.2f} of the budget ({'PASS' if passed else 'FAIL'})"
    )
    return block


def bench_batch(fis: RiskFactorFis, inputs: Inputs, runs: int) -> None:
    d, v, t = (np.array(c) for c in zip(*inputs, strict=True))
    fis.alpha_batch(d, v, t)  # warm-up
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fis.alpha_batch(d, v, t)
        times.append(time.perf_counter() - t0)
    median = float(np.median(times))
    print(
        f"RiskFactorFis.alpha_batch: {d.size} samples, median {median * 1e3:.2f} ms over {runs} "
        f"runs = {median / d.size * 1e6:.3f} us per sample"
    )


def skfuzzy_simulation(params: FisParams, nodes: int) -> Any:
    """The same system in skfuzzy.control (as in tests/unit/test_fuzzy.py), or None."""
    try:
        # Optional, test/benchmark-only dependency: imported here so the script runs without it.
        import skfuzzy as fuzz
        from skfuzzy import control as ctrl
    except ImportError:
        return None
    p = params
    antecedents = {}
    for name, universe, z, s, names in (
        ("d_dot", p.d_dot_universe, p.d_dot_negative, p.d_dot_positive, ("negative", "positive")),
        (
            "velocity_product",
            p.velocity_product_universe,
            p.velocity_product_negative,
            p.velocity_product_positive,
            ("negative", "positive"),
        ),
        (
            "temperature",
            p.temperature_universe,
            p.temperature_cold,
            p.temperature_warm,
            ("cold", "warm"),
        ),
    ):
        var = ctrl.Antecedent(np.linspace(*universe, nodes), name)
        var[names[0]] = fuzz.zmf(var.universe, *z)
        var[names[1]] = fuzz.smf(var.universe, *s)
        antecedents[name] = var
    alpha = ctrl.Consequent(np.linspace(0.0, 1.0, p.alpha_points), "alpha", "centroid")
    alpha["low"] = fuzz.zmf(alpha.universe, *p.alpha_low)
    alpha["high"] = fuzz.smf(alpha.universe, *p.alpha_high)
    rules = []
    for rule in TABLE_I_RULES:
        terms = [antecedents[n][getattr(rule, n)] for n in antecedents if getattr(rule, n)]
        rules.append(ctrl.Rule(reduce(lambda a, b: a & b, terms), alpha[rule.alpha]))
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))


def bench_skfuzzy(fis: RiskFactorFis, inputs: Inputs, nodes: int, ours_us: float) -> None:
    sim = skfuzzy_simulation(fis.params, nodes)
    if sim is None:
        print("scikit-fuzzy: not importable here (test-only extra); comparison skipped")
        return
    import skfuzzy

    def evaluate(d: float, v: float, t: float) -> float:
        sim.input["d_dot"] = d
        sim.input["velocity_product"] = v
        sim.input["temperature"] = t
        sim.compute()
        return sim.output["alpha"]

    with warnings.catch_warnings():
        # skfuzzy 0.5.0 calls np.maximum(a, b, out) positionally, deprecated by numpy 2.4.
        warnings.filterwarnings("ignore", "Passing more than 2 positional", DeprecationWarning)
        evaluate(*inputs[0])
        block = block_mean_us(evaluate, inputs)
        calls = per_call_us(evaluate, inputs)
        error = max(abs(evaluate(*x) - fis.alpha(*x)) for x in inputs[:200])
    print(
        f"scikit-fuzzy {skfuzzy.__version__} control, same system ({nodes} nodes per input "
        f"universe): {len(inputs)} evaluations"
    )
    print(
        f"  mean {block:.1f} us (loop-timed), p99 {np.percentile(calls, 99):.1f} us; "
        f"issue 4 quotes about {SKFUZZY_QUOTED_MS} ms"
    )
    print(
        f"  RiskFactorFis.alpha is {block / ours_us:.0f}x faster in this run (skfuzzy's time "
        "goes mostly to re-deriving its rule order with networkx on every compute)"
    )
    print(
        f"  largest |alpha difference| on 200 of these inputs {error:.1e}: skfuzzy interpolates "
        "the input memberships between universe nodes"
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--repeats", type=int, default=20_000, help="scalar evaluations timed (default 20000)"
    )
    parser.add_argument("--seed", type=int, default=1, help="seed of the random inputs")
    parser.add_argument(
        "--batch", type=int, default=10_000, help="samples in the vectorised batch (10000)"
    )
    parser.add_argument("--batch-runs", type=int, default=20, help="timed runs of the batch")
    parser.add_argument(
        "--skfuzzy-repeats", type=int, default=1_000, help="scikit-fuzzy evaluations timed"
    )
    parser.add_argument(
        "--skfuzzy-nodes", type=int, default=201, help="samples of each skfuzzy input universe"
    )
    args = parser.parse_args(argv)
    if min(args.repeats, args.batch, args.batch_runs, args.skfuzzy_repeats) < 1:
        parser.error("counts must be at least 1")

    core = one_core.pin()
    print(f"pinned to core {core}; python {sys.version.split()[0]}, numpy {np.__version__}")
    rng = np.random.default_rng(args.seed)
    fis = RiskFactorFis()
    ours = bench_scalar(fis, random_inputs(rng, fis.params, args.repeats))
    bench_batch(fis, random_inputs(rng, fis.params, args.batch), args.batch_runs)
    bench_skfuzzy(
        fis, random_inputs(rng, fis.params, args.skfuzzy_repeats), args.skfuzzy_nodes, ours
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
