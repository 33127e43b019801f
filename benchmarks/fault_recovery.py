"""Benchmark of the fault-recovery episode (Kormushev et al., chapter §4, eq. 8; 60 s at dt = 0.1 s,
600 steps): episodes per second for P policies, and a sequential optimiser's iterations per second.

Three engines of the same episode (vjax.policy.fault_recovery / recovery_fleet): ``matrix`` (vmap of
the matrix form, the reference), ``fleet`` (component form, XLA) and ``fused`` (one Pallas kernel per
evaluation; GPU only, skipped elsewhere). The second table runs Modified Price's (one trial per
iteration, the chapter's optimiser) for 50 repeats in one vmapped call, as experiments/fault_recovery
does, and gives the time per iteration: this is what bounds the Fig. 13 experiment. The third times
the backpropagation-through-time gradient of 50 policies (GD-BPTT's iteration) on every engine: the
fleet one at several loop unroll factors, the fused one through its hand-written adjoint (GPU only).

The fused adjoint's settings can be swept (``--checkpoint-every``: steps per adjoint segment, ``auto``
the library's default plan; ``--prefetch``: the reverse sweep loading its next state one step ahead,
or not, or both; ``--reverse-segments``: the reverse sweep in S parallel segments, 1 serial, ``auto``
the default plan): one row each, so a GPU run picks the fastest. ``--vmapped`` adds the fused rows in
GD-BPTT's own form (a one-policy value-and-gradient vmapped over the 50 repeats: 50 kernel programs of
one policy each instead of one program of 50 lanes).

    python -m benchmarks.fault_recovery [--quick] [--no-report] [--unrolls 1 2]
    python -m benchmarks.fault_recovery --tables gradient --checkpoint-every auto 2 5 25 --prefetch both
    python -m benchmarks.fault_recovery --tables gradient --reverse-segments 1 auto 12 50 --vmapped
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp

from benchmarks.common import add_row, append_report, report_failure, time_call
from vjax.auv.params import cola2_params
from vjax.optim import ModifiedPrice
from vjax.policy import fault_recovery as recovery
from vjax.policy.fourier import FourierPolicy
from vjax.policy.recovery_fleet import fleet_episodes

BROKEN = jnp.array([1.0, 0.0, 1.0, 1.0, 1.0])
CONTROLLED = (0, 4)


TABLES = ("episodes", "price", "gradient")


def engines() -> tuple[str, ...]:
    return ("matrix", "fleet", "fused") if jax.default_backend() == "gpu" else ("matrix", "fleet")


def main(argv=None) -> dict:
    """Run the three tables; returns their rows by name ("episodes", "price", "gradient")."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-report", action="store_true")
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="policies per call P")
    parser.add_argument("--unrolls", type=int, nargs="+", default=(1, 2),
                        help="lax.fori_loop unroll factors of the fleet episode timed for the BPTT gradient")
    parser.add_argument("--price-iterations", type=int, nargs=2, default=None, metavar=("FEW", "MANY"),
                        help="the two Modified Price run lengths whose difference gives ms/iteration")
    parser.add_argument("--tables", nargs="+", choices=TABLES, default=TABLES,
                        help="which tables to measure (a time-limited GPU call can pick the one it needs)")
    parser.add_argument("--checkpoint-every", nargs="+", type=count_setting, default=[None],
                        metavar="K|auto", help="the fused adjoint's segment lengths to time (auto: the default "
                                               "plan, every state stored while it fits 256 MiB)")
    parser.add_argument("--prefetch", choices=("on", "off", "both"), default="on",
                        help="the fused adjoint's one-step-ahead loads in the reverse sweep")
    parser.add_argument("--reverse-segments", nargs="+", type=count_setting, default=[None],
                        metavar="S|auto", help="the fused adjoint's parallel reverse segments to time (1: the serial "
                                               "sweep; auto: the default plan)")
    parser.add_argument("--vmapped", action="store_true",
                        help="also time the fused gradient in GD-BPTT's form (vmapped over the repeats)")
    parser.add_argument("--gradient-engines", nargs="+", choices=("matrix", "fleet", "fused"),
                        default=("matrix", "fleet", "fused"), help="engines of the gradient table")
    args = parser.parse_args(argv)
    sizes = args.sizes or ([1, 64, 1024] if args.quick else [1, 64, 1024, 16_384, 131_072])
    params, task = cola2_params(), recovery.RecoveryTask()
    policy = FourierPolicy(kind="state", num_outputs=2)
    episode_rows, baseline, reference, failures = [], {}, {}, {}
    if "episodes" in args.tables:
        for size in sizes:
            thetas = 0.3 * jax.random.normal(jax.random.key(size), (size, policy.num_parameters))
            for engine in engines():
                if engine in failures:
                    continue
                objective = jax.jit(recovery.recovery_objective(params, BROKEN, policy, CONTROLLED, task, engine=engine))
                try:
                    costs = objective(thetas)
                except Exception as error:  # a toolchain whose Pallas lowering rejects the kernel
                    report_failure(failures, engine, error)
                    continue
                reference.setdefault(size, costs)
                difference = float(jnp.max(jnp.abs(costs - reference[size]) / jnp.abs(reference[size])))
                seconds = time_call(objective, thetas, repeats=2, min_seconds=0.1)
                baseline.setdefault(size, seconds)
                add_row(episode_rows, [engine, size, task.num_steps, seconds, size / seconds, size * task.num_steps / seconds,
                             baseline[size] / seconds, difference])
        text = append_report("fault_recovery: eq. 8 episodes (600 steps, state policy, right surge broken)"
                             + (" [quick]" if args.quick else ""),
                             ["engine", "policies", "steps", "s", "episodes/s", "vehicle-steps/s", "vs matrix", "cost rel. diff"],
                             episode_rows,
                             "matrix: vmap of the matrix-form episode (reference); fleet: component form in XLA; "
                             "fused: the whole episode in one Pallas kernel (GPU only). cost rel. diff: the largest "
                             "relative difference of the float32 costs from the matrix engine's (same policies)."
                             + "".join(f" {f}" for f in failures.values()), write=not args.no_report)
        print(text)

    repeats, counts = 50, args.price_iterations or ((10, 50) if args.quick else (50, 300))
    if not 0 < counts[0] < counts[1]:
        parser.error(f"--price-iterations must be 0 < FEW < MANY, got {counts}")
    price_rows = []
    if "price" in args.tables:
        price_rows, baseline = [], None
        bounds = (-jnp.ones(policy.num_parameters), jnp.ones(policy.num_parameters))
        optimiser = ModifiedPrice(population_size=40)  # small: the initial population is not what is timed
        keys = jax.random.split(jax.random.key(0), repeats)
        starts = jnp.zeros((repeats, policy.num_parameters))
        for engine in engines():
            if engine in failures:
                continue
            objective = recovery.recovery_objective(params, BROKEN, policy, CONTROLLED, task, engine=engine)
            seconds, first = [], 0.0
            for iterations in counts:
                run = jax.jit(jax.vmap(lambda k, x, o=objective, n=iterations: optimiser.run(k, o, x, n, bounds).best_value))
                start = time.perf_counter()
                jax.block_until_ready(run(keys, starts))
                first = max(first, time.perf_counter() - start)
                seconds.append(time_call(run, keys, starts, repeats=2, min_seconds=0.0))
            per_iteration = (seconds[1] - seconds[0]) / (counts[1] - counts[0])
            baseline = baseline or per_iteration
            add_row(price_rows, [engine, repeats, counts[1], first, seconds[1], 1e3 * per_iteration,
                                 baseline / per_iteration])
        text = append_report("fault_recovery: Modified Price, 50 repeats in one vmapped call (state policy)"
                             + (" [quick]" if args.quick else ""),
                             ["engine", "repeats", "iterations", "first call s", "s", "ms/iteration", "vs matrix"], price_rows,
                             f"first call: the longest first call (compilation included); ms/iteration = the difference of "
                             f"{counts[1]} and {counts[0]} iterations (so the 40-point initial population drops out). An "
                             "iteration is one trial episode per repeat (plus a quadratic point after a new best): its "
                             "time is the sequential latency of an episode.",
                             write=not args.no_report)
        print(text)
    prefetch = {"on": (True,), "off": (False,), "both": (True, False)}[args.prefetch]
    gradient_rows = (gradient_table(params, task, policy, repeats, args.unrolls, args.no_report,
                                    args.checkpoint_every, prefetch, args.gradient_engines, args.reverse_segments,
                                    args.vmapped)
                     if "gradient" in args.tables else [])
    return {"episodes": episode_rows, "price": price_rows, "gradient": gradient_rows}


def count_setting(text: str) -> int | None:
    """``--checkpoint-every`` and ``--reverse-segments`` values: ``auto`` (None, the default plan) or an
    integer >= 1."""
    if text == "auto":
        return None
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected 'auto' or an integer >= 1, got {text!r}")
    return value


def gradient_table(params, task, policy, repeats: int, unrolls, no_report: bool, checkpoints=(None,),
                   prefetch=(True,), engines_=("matrix", "fleet", "fused"), segments=(None,),
                   vmapped: bool = False) -> list:
    """The gradient of the summed eq. 8 cost of ``repeats`` policies through the 600-step episode
    (backpropagation through time, what GD-BPTT pays per iteration): the matrix engine, the fleet engine
    at several ``fori_loop`` unroll factors and, on a GPU, the fused kernel's hand-written adjoint
    (:mod:`vjax.auv.fused_adjoint`). Each engine's forward pass (the costs alone) is timed too: the
    ratio gradient / forward, and the gradient against the fused forward (the derivative-free
    optimisers' evaluation), are what a fair gradient-vs-derivative-free comparison needs."""
    thetas = 0.3 * jax.random.normal(jax.random.key(1), (repeats, policy.num_parameters))

    def costs(th, engine, unroll=1, every=None, ahead=True, parts=None):
        return fleet_episodes(params, BROKEN, policy, th, CONTROLLED, task, engine=engine, unroll=unroll,
                              checkpoint_every=every, prefetch=ahead, reverse_segments=parts).cost

    def summed(**settings):  # (gradient, forward) of the summed cost: one kernel program of all policies
        objective = lambda th: costs(th, **settings).sum()  # noqa: E731
        return jax.jit(jax.value_and_grad(objective)), jax.jit(objective)

    def per_repeat(**settings):  # GD-BPTT's form: a one-policy objective vmapped over the repeats
        objective = lambda x: costs(x[None], **settings)[0]  # noqa: E731
        return jax.jit(jax.vmap(jax.value_and_grad(objective))), jax.jit(jax.vmap(objective))

    # name -> (gradient, forward, the forward's kind: the primal kernel is the same for every adjoint setting
    # of one form, so its forward is timed once)
    variants = {"matrix": (*summed(engine="matrix"), "matrix")} if "matrix" in engines_ else {}
    for unroll in unrolls if "fleet" in engines_ else ():
        variants[f"fleet, unroll {unroll}"] = (*summed(engine="fleet", unroll=unroll), f"fleet, unroll {unroll}")
    if "fused" in engines() and "fused" in engines_:
        for form in (summed, per_repeat) if vmapped else (summed,):
            for every in checkpoints:
                for ahead in prefetch:
                    for parts in segments:
                        if parts not in (None, 1) and every not in (None, 1):
                            continue  # the parallel reverse sweep needs every state stored
                        name = (f"fused adjoint, k={'auto' if every is None else every}, "
                                f"S={'auto' if parts is None else parts}{'' if ahead else ', no prefetch'}"
                                f"{', vmapped' if form is per_repeat else ''}")
                        forward_kind = "fused, vmapped" if form is per_repeat else "fused"
                        variants[name] = (*form(engine="fused", every=every, ahead=ahead, parts=parts), forward_kind)
    rows, baseline, reference, failures, fused_forward = [], None, None, {}, None
    timed, forwards = [], {}
    for name, (fn, forward, form) in variants.items():
        try:
            start = time.perf_counter()
            _, gradient = jax.block_until_ready(fn(thetas))
            first = time.perf_counter() - start
            if form not in forwards:
                jax.block_until_ready(forward(thetas))
        except Exception as error:  # a toolchain whose Pallas lowering rejects a kernel
            report_failure(failures, name, error)
            continue
        reference = gradient if reference is None else reference
        difference = float(jnp.max(jnp.abs(gradient - reference)) / jnp.max(jnp.abs(reference)))
        seconds = time_call(fn, thetas, repeats=2, min_seconds=0.1)
        if form not in forwards:
            forwards[form] = time_call(forward, thetas, repeats=2, min_seconds=0.1)
        forward_seconds = forwards[form]
        if form == "fused":
            fused_forward = forward_seconds
        baseline = baseline or seconds
        timed.append((name, first, seconds, forward_seconds, difference))
        print(f"[gradient] {name}: first call {first:.1f} s, {1e3 * seconds:.3f} ms/gradient, "
              f"{1e3 * forward_seconds:.3f} ms/forward", file=sys.stderr, flush=True)  # survives a time limit
    for name, first, seconds, forward_seconds, difference in timed:
        versus_fused = float("nan") if fused_forward is None else seconds / fused_forward
        add_row(rows, [name, repeats, task.num_steps, first, 1e3 * seconds, 1e3 * forward_seconds,
                       seconds / forward_seconds, versus_fused, baseline / seconds, difference])
    text = append_report("fault_recovery: BPTT gradient of the eq. 8 cost (600 steps, state policy)"
                         + ("" if "matrix" in variants else " [reference: the first engine timed]"),
                         ["engine", "policies", "steps", "first call s", "ms/gradient", "ms/forward", "grad/forward",
                          "grad/fused forward", "vs matrix", "grad rel. diff"],
                         rows, "ms/gradient: one value_and_grad of the summed cost of all policies (vmapped rows: "
                         "GD-BPTT's own form, below); ms/forward: the costs alone on the same engine; "
                         "grad/fused forward: the gradient's time over the fused kernel's forward (GPU only, else "
                         "nan); fused adjoint, k=K: the forward kernel storing the lane state every K steps (auto: "
                         "every step while that buffer stays under 256 MiB, else every ~sqrt(T) steps) and the "
                         "reverse kernel recomputing each segment (vjax.auv.fused_adjoint), its next state loaded "
                         "one step ahead unless 'no prefetch'; S=S: the reverse sweep in S parallel segments (a "
                         "kernel over lane block x segment x carry leaf, then XLA chaining the segments' Jacobian "
                         "products; S=1 the serial sweep; auto: about sqrt(T) segments on a GPU for 8 lanes or more while "
                         "the GPU stays far from busy, else serial); "
                         "vmapped: GD-BPTT's form, a one-policy value-and-gradient vmapped over the repeats (its "
                         "ms/forward the vmapped forward); grad rel. diff: the largest difference from the "
                         "first engine's gradient (the matrix engine's) relative to its largest entry."
                         + "".join(f" {f}" for f in failures.values()), write=not no_report)
    print(text)
    return rows


if __name__ == "__main__":
    main()
