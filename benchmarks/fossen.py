"""Benchmark of the Girona 500 Fossen model (Kormushev et al., chapter §4, eq. 6): vehicle-steps per second.

N vehicles (different initial velocities and thruster commands, one health vector each) are stepped
S times in one jitted ``lax.scan`` of a ``vmap``ped step, for N = 1 ... 1e6, with RK4 and
semi-implicit Euler, in float32 and float64; against a straightforward NumPy per-vehicle
implementation of the same equations (``benchmarks/numpy_baselines.py``) measured in the same run.
Goal on one H100: >= 1e10 vehicle-steps/s at N >= 1e5.

    python -m benchmarks.fossen [--quick] [--no-report] [--sizes N ...] [--dtypes ...] [--variants ...] [--unrolls U ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import add_row, append_report, loop_body_kernels, report_failure, time_call
from benchmarks.numpy_baselines import fossen_step_numpy, numpy_vehicle_params
from vjax.auv import fossen, integrators
from vjax.auv.fleet import simulate_fleet
from vjax.auv.fused import simulate_fleet_fused
from vjax.auv.params import cola2_params


def batched_simulation(params, method: str, steps: int, dt: float = 0.05):
    config = integrators.SimulationConfig(dt=dt, num_steps=steps, integrator=method)
    inverse = fossen.mass_inverse(params)

    def run(state, command, health):
        def body(s, _):
            return jax.vmap(lambda st, c, h: integrators.step(params, st, c, h, config, None, inverse))(
                s, command, health), None
        final, _ = jax.lax.scan(body, state, None, length=steps)
        return final

    return jax.jit(run)


def fleet_inputs(size: int, dtype):
    """(eta, nu, thrust, command, health) for ``size`` vehicles in the fleet layout: random velocities
    and commands [N], healthy thrusters."""
    key = jax.random.key(size)
    return (jnp.zeros((6, size), dtype), 0.1 * jax.random.normal(key, (6, size), dtype), jnp.zeros((5, size), dtype),
            40.0 * jax.random.uniform(key, (5, size), dtype, -1.0, 1.0), jnp.ones((5, size), dtype))


VARIANTS = ("fused", "fleet", "vmap")
H100_BANDWIDTH = 3.35e12  # B/s, HBM3 of the H100 SXM (NVIDIA's data sheet)


@dataclasses.dataclass(frozen=True)
class Setting:
    """What one dtype's measurements share: the model, the fleet sizes, steps per call, the NumPy rate
    per integrator [vehicle-steps/s] and the fleet engine's unroll factors."""

    params: object
    dtype_name: str
    sizes: tuple
    steps: int
    numpy_rate: dict
    unrolls: tuple


@dataclasses.dataclass
class Tables:
    """The rows measured so far: rates, compiled-step structure, failed engines."""

    rows: list = dataclasses.field(default_factory=list)
    structure: list = dataclasses.field(default_factory=list)
    failures: dict = dataclasses.field(default_factory=dict)


def add_structure(tables: Tables, dtype_name, variant, size, compiled, rate, steps_per_iteration: int = 1):
    """A row of the compiled-loop table: XLA's kernels per step and bytes per vehicle-step (from the
    optimised HLO of the scan body of ``compiled``, the executable that was timed; see
    benchmarks.common.loop_body_kernels), the rate a memory-bound loop could reach on an H100 with those
    bytes, and the measured rate at the largest size."""
    kernels, traffic = loop_body_kernels(compiled.as_text())
    per_vehicle_step = traffic / (size * steps_per_iteration)
    add_row(tables.structure, [dtype_name, variant, size, kernels / steps_per_iteration, per_vehicle_step,
                               H100_BANDWIDTH / per_vehicle_step, rate])


def measure_vmap(setting: Setting, tables: Tables):
    """jax.vmap of the matrix form inside a lax.scan, both integrators."""
    s = setting
    for method in ("semi_implicit_euler", "rk4"):
        run = batched_simulation(s.params, method, s.steps)
        for size in s.sizes:
            eta, nu, thrust, command, health = (x.T for x in fleet_inputs(size, s.params.mass_kg.dtype))  # (N, 6)
            state = integrators.VehicleState(eta=eta, nu=nu, thrust=thrust)
            compiled = run.lower(state, command, health).compile()
            seconds = time_call(compiled, state, command, health, repeats=2)
            rate = size * s.steps / seconds
            add_row(tables.rows, [s.dtype_name, f"vmap {method}", size, s.steps, seconds, rate, s.numpy_rate[method],
                                  rate / s.numpy_rate[method]])
        add_structure(tables, s.dtype_name, f"vmap {method}", size, compiled, rate)


def measure_fleet(setting: Setting, tables: Tables):
    """The component-wise (structure-of-arrays) fleet step in a lax.scan, semi-implicit Euler."""
    s, numpy_rate = setting, setting.numpy_rate["semi_implicit_euler"]
    for unroll in s.unrolls:
        fleet = jax.jit(lambda e, v, t, c, h, u=unroll: simulate_fleet(s.params, e, v, t, c, h, 0.05, s.steps, u))
        for size in s.sizes:
            inputs = fleet_inputs(size, s.params.mass_kg.dtype)
            compiled = fleet.lower(*inputs).compile()
            seconds = time_call(compiled, *inputs, repeats=2)
            rate = size * s.steps / seconds
            add_row(tables.rows, [s.dtype_name, f"fleet SoA euler, unroll {unroll}", size, s.steps, seconds, rate,
                                  numpy_rate, rate / numpy_rate])
        add_structure(tables, s.dtype_name, f"fleet SoA euler, unroll {unroll}", size, compiled, rate, unroll)


def measure_fused(setting: Setting, tables: Tables):
    """All steps of a block of vehicles in one Pallas kernel, semi-implicit Euler and RK4 (GPU only:
    interpret mode elsewhere is correct, not a speed), each checked against the XLA fleet first."""
    if jax.default_backend() != "gpu":
        return
    s = setting
    for method, name in (("semi_implicit_euler", "euler"), ("rk4", "rk4")):
        numpy_rate = s.numpy_rate[method]
        try:
            fused = {n: jax.jit(lambda *a, n=n: simulate_fleet_fused(s.params, *a, 0.05, n, block_size=128,
                                                                     integrator=method))
                     for n in (s.steps, 10 * s.steps)}
            for size in s.sizes:
                args = fleet_inputs(size, s.params.mass_kg.dtype)
                reference = simulate_fleet(s.params, *args, 0.05, s.steps, integrator=method)
                difference = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(fused[s.steps](*args), reference))
                if not difference < (1e-3 if s.dtype_name == "float32" else 1e-9):
                    raise AssertionError(f"fused {name} kernel differs from the XLA fleet by {difference} at N={size}")
                for fused_steps, run in fused.items():
                    seconds = time_call(run, *args, repeats=2)
                    rate = size * fused_steps / seconds
                    add_row(tables.rows, [s.dtype_name, f"fused Pallas {name}", size, fused_steps, seconds, rate,
                                          numpy_rate, rate / numpy_rate])
        except Exception as error:  # a toolchain whose Pallas lowering rejects the kernel
            report_failure(tables.failures, f"fused Pallas {name} ({s.dtype_name})", error)


def main(argv=None) -> Tables:
    """Measure, print and append the tables; returns their rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-report", action="store_true")
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="fleet sizes N (default 1 ... 1e6)")
    parser.add_argument("--dtypes", nargs="+", default=("float32", "float64"), choices=("float32", "float64"))
    parser.add_argument("--variants", nargs="+", default=VARIANTS, choices=VARIANTS,
                        help="engines to time, in this order (fused runs on a GPU only)")
    parser.add_argument("--unrolls", type=int, nargs="+", default=None,
                        help="scan unroll factors of the fleet engine (default 1 and 5 on a GPU, 1 elsewhere: "
                             "XLA's CPU backend compiles an unrolled component step very slowly)")
    args = parser.parse_args(argv)
    unrolls = args.unrolls or ((1, 5) if jax.default_backend() == "gpu" and not args.quick else (1,))
    sizes = args.sizes or ([1, 100, 10_000] if args.quick else [1, 100, 10_000, 100_000, 1_000_000])
    steps = 100
    tables = Tables()
    numpy_rate = {}
    jax.config.update("jax_enable_x64", True)  # the NumPy baseline's parameters in float64, not rounded to float32
    p_np = numpy_vehicle_params(cola2_params(jnp.float64))
    jax.config.update("jax_enable_x64", False)
    for method in ("semi_implicit_euler", "rk4"):
        eta, nu, thrust = np.zeros(6), np.array([0.2, 0.1, 0, 0.1, 0, 0.2]), np.zeros(5)
        command, health = np.array([-30.0, -20, 5, 5, 10]), np.ones(5)
        count, start = 0, time.perf_counter()
        while time.perf_counter() - start < 0.5:
            eta, nu, thrust = fossen_step_numpy(p_np, eta, nu, thrust, command, health, 0.05, method)
            count += 1
        numpy_rate[method] = count / (time.perf_counter() - start)
    for dtype_name in args.dtypes:
        if dtype_name == "float64":
            jax.config.update("jax_enable_x64", True)
        dtype = jnp.float32 if dtype_name == "float32" else jnp.float64
        setting = Setting(cola2_params(dtype), dtype_name, tuple(sizes), steps, numpy_rate, tuple(unrolls))
        for variant in args.variants:
            {"vmap": measure_vmap, "fleet": measure_fleet, "fused": measure_fused}[variant](setting, tables)
        jax.config.update("jax_enable_x64", False)
    text = append_report("fossen: vehicle-steps per second (Girona 500, 6 DoF + 5 thruster lags)"
                         + (" [quick]" if args.quick else ""),
                         ["dtype", "integrator", "vehicles", "steps", "s", "vehicle-steps/s", "numpy v-s/s",
                          "speed-up"], tables.rows,
                         "vmap: jax.vmap of the matrix form (integrators.step) inside a lax.scan; fleet SoA: "
                         "vjax.auv.fleet, the same equations expanded component-wise over (6, N) arrays so that XLA "
                         "fuses a step; fused Pallas: vjax.auv.fused, all steps of a block of vehicles in one GPU kernel, the "
                         "state in registers (GPU only; euler and rk4, the RK4 goal on one H100 >= 1e10 at N >= 1e5). NumPy: one vehicle at a time, float64, the same equations. Goal on one H100: >= 1e10 "
                         "vehicle-steps/s at N >= 1e5 (naive vmap + scan: about 4e8; the float32 compute limit "
                         "is about 5e10)." + "".join(f" {f}" for f in tables.failures.values()), write=not args.no_report)
    print(text)
    if tables.structure:
        print(append_report("fossen: what XLA compiles a step into (largest N)",
                            ["dtype", "integrator", "vehicles", "kernels/step", "B/vehicle-step",
                             "H100 memory bound v-s/s", "measured v-s/s"], tables.structure,
                            "From the optimised HLO of the scan body: the kernels one step launches (fusions, copies, "
                            "custom calls) and the bytes they read and write, per vehicle (an upper bound: nothing "
                            "assumed to stay in cache between kernels). H100 memory bound = 3.35 TB/s / those bytes: "
                            "the most a loop of such kernels can reach on an H100 however fast its arithmetic. The "
                            "fused Pallas kernel has no per-step kernels: it reads and writes each vehicle once per "
                            "rollout.", write=not args.no_report))
    return tables


if __name__ == "__main__":
    main()
