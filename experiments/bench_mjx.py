"""Benchmark of MJX rollouts: both arms, batches of 1/64/1024, forward and gradient, on CPU.

For each arm, a batch of references (vmap) through three jitted functions:

* ``rollout`` -- the MJX rollout alone under a precomputed controller;
* ``forward`` -- the whole pipeline weights -> ``lqt.solve`` -> controller -> rollout -> loss;
* ``gradient`` -- ``jax.value_and_grad`` of that loss with respect to the LQ weights
  (log q, log p per axis / joint).

Arms: the 2-link arm under task-space computed torque (§5 path, 1 kHz controller,
``mc.lqt_track``) and the 3-joint hydraulic arm under the §6 laws (``mc.servo_controller``,
``lqt_simplified``, 100 Hz controller). Every rollout is ``N`` plant steps of 1 ms. Reported:
compile time (first call minus a steady call), run time, time per simulated step of the batch
(``run / N``) and per rollout step (``run / (N * batch)``). Prints a table and writes JSON::

    python experiments/bench_mjx.py [--out results/bench_mjx.json] [--quick]

``rollout`` rematerialises each step under reverse mode (``jax.checkpoint``), so the gradient
stores about 2 kB per rollout step (without: 33 kB, 34 GB for 1024 x 1000 steps); batch 1024
fits. ``--grad-max-batch`` caps the gradient's batch for smaller machines (the JSON notes say
so); ``process_maxrss_gb`` is the process's peak RSS after each row.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import lqtjax as lqt  # noqa: E402
from lqtjax.files.atomic import save_json  # noqa: E402
from lqtjax.mjx import control as mc  # noqa: E402
from lqtjax.mjx import models as mjx_models  # noqa: E402
from lqtjax.mjx import plants as mp  # noqa: E402

DT = 1e-3


def two_link_case(batch: int, n: int):
    """Shifted §5 paths; theta = [log q_x, log q_y, log p_x, log p_y]."""
    plant = mp.computed_torque_plant("two_link", space="task", dt=DT)
    shift = 0.03 * jax.random.normal(jax.random.PRNGKey(0), (batch, 1, 2))
    r = mjx_models.two_link_path(DT, n)[None] + shift
    q0 = mjx_models.two_link_ik(r[:, 0])

    def one(theta, r, q0):
        w = lqt.Weights(Q=jnp.exp(theta[:2]), P=jnp.exp(theta[2:]))
        _, out = mc.lqt_track(plant, w, r, q0, period=DT)
        return jnp.mean(jnp.sum((out.p[:, :2] - r) ** 2, -1))

    theta = jnp.array([np.log(1e4)] * 2 + [0.0] * 2)
    sol = lqt.solve(mc.tracking_system(plant), lqt.Weights(1e4, 1.0), r, DT,
                    jax.vmap(lambda q: mc.tracking_state(plant, q))(q0), method="discrete")
    ctrl = mc.lqt_controller(sol, DT)
    roll = jax.vmap(mp.rollout, in_axes=(None, mp.AffineController(None, 0, DT), 0))
    return theta, (r, q0), one, lambda: roll(plant, ctrl, q0)


def hydraulic_case(batch: int, n: int):
    """Scaled joint references (saw-tooth on the waist); theta = [log q_1..3, log p_1..3]."""
    plant = mp.hydraulic_plant("hydraulic_arm", site=None, dt=DT)
    t = DT * jnp.arange(n + 1)
    bump = 0.5 * (1 - jnp.cos(2 * jnp.pi * t / t[-1]))
    saw = lqt.references.sawtooth(DT, n, slope=0.5, amplitude=0.2, lead_in=0.1)[:, 0]
    base = jnp.stack([saw, 0.3 * bump, -0.4 * bump], -1)
    scale = 1.0 + 0.2 * jax.random.uniform(jax.random.PRNGKey(1), (batch, 1, 3), minval=-1)
    r = base[None] * scale

    def one(theta, r, q0):
        w = lqt.Weights(Q=jnp.exp(theta[:3]), P=jnp.exp(theta[3:]))
        ctrl = mc.servo_controller(plant, r, mp.TR400_JOINTS, "lqt_simplified", weights=w)
        return jnp.mean(jnp.sum((mp.rollout(plant, ctrl, q0).q - r) ** 2, -1))

    kp = np.array([s.kp for s in mp.TR400_JOINTS])
    theta = jnp.concatenate([jnp.log(kp**2), jnp.zeros(3)])
    ctrls = jax.vmap(lambda r: mc.servo_controller(plant, r))(r)
    roll = jax.vmap(mp.rollout, in_axes=(None, 0, 0))
    return theta, (r, r[:, 0]), one, lambda: roll(plant, ctrls, r[:, 0])


CASES = {"two_link_task_ct": two_link_case, "hydraulic_arm_3dof": hydraulic_case}


def _time(f, args, repeats):
    start = time.perf_counter()
    jax.block_until_ready(f(*args))
    first = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(f(*args))
        runs.append(time.perf_counter() - start)
    run = statistics.median(runs)
    return max(first - run, 0.0), run


def bench(arm: str, batch: int, n: int, kinds, repeats: int) -> list[dict]:
    theta, data, one, roll = CASES[arm](batch, n)

    def loss(theta, r, q0):
        return jnp.mean(jax.vmap(one, in_axes=(None, 0, 0))(theta, r, q0))

    fns = {"rollout": (jax.jit(roll), ()), "forward": (jax.jit(loss), (theta, *data)),
           "gradient": (jax.jit(jax.value_and_grad(loss)), (theta, *data))}
    rows = []
    for kind in kinds:
        f, args = fns[kind]
        compile_s, run_s = _time(f, args, repeats)
        rows.append({"arm": arm, "kind": kind, "batch": batch, "N": n, "compile_s": compile_s,
                     "run_s": run_s, "per_step_us": 1e6 * run_s / n,
                     "per_rollout_step_us": 1e6 * run_s / (n * batch),
                     "process_maxrss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6})
        r = rows[-1]
        print(f"{arm:18s} {kind:8s} B={batch:5d} N={n}  compile {compile_s:6.2f} s  "
              f"run {1e3 * run_s:9.1f} ms  {r['per_step_us']:9.1f} us/step  "
              f"{r['per_rollout_step_us']:8.3f} us/rollout-step", flush=True)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench_mjx.json")
    parser.add_argument("--quick", action="store_true", help="N = 200, batch 1 and 64, 1 repeat")
    parser.add_argument("--steps", type=int, default=None, help="plant steps per rollout")
    parser.add_argument("--grad-max-batch", type=int, default=1024)
    args = parser.parse_args(argv)
    n = args.steps or (200 if args.quick else 1000)
    batches = (1, 64) if args.quick else (1, 64, 1024)
    repeats = 1 if args.quick else 3
    rows, notes = [], []
    for arm in CASES:
        for batch in batches:
            rows += bench(arm, batch, n, ("rollout", "forward"), repeats)
        grad_batches = sorted({min(b, args.grad_max_batch) for b in batches})
        if max(batches) > args.grad_max_batch:
            notes.append(f"{arm}: gradient at batch {args.grad_max_batch} instead of "
                         f"{max(batches)} (--grad-max-batch)")
        for batch in grad_batches:
            rows += bench(arm, batch, n, ("gradient",), repeats)
    report = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "device": str(jax.devices()[0]), "jax": jax.__version__},
        "dt": DT, "N": n, "notes": notes, "rows": rows,
    }
    out = save_json(Path(args.out), report)
    for note in notes:
        print(note)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
