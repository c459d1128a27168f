#!/usr/bin/env python3
"""roboticstoolbox-python IK/FK throughput on its IRB 140 (rtb.models.DH.IRB140, as ETS), the
peer of `cargo bench --bench ik_fk` (issue 15). Prints `name value` lines (per second):
- fk_per_s: ETS.fkine on a batch of N joint vectors (one call, the C++ extension loops);
- fk_single_per_s: ETS.fkine called once per joint vector;
- ik_per_s: ETS.ik_LM (C++ Levenberg-Marquardt) per pose, seeded with the true joints
  perturbed by 0.05 rad (the nearest-solution use of the compensation loop), with the share
  that converged to the pose.
Joint vectors: uniform within the model's limits, numpy seed 1. Single-threaded BLAS
(OPENBLAS_NUM_THREADS=1, set by run.sh).
"""
import sys, time
import numpy as np
import roboticstoolbox as rtb

N_FK = int(sys.argv[1]) if len(sys.argv) > 1 else 200_000
N_IK = int(sys.argv[2]) if len(sys.argv) > 2 else 5_000
robot = rtb.models.DH.IRB140()
ets = robot.ets()
rng = np.random.default_rng(1)
lo, hi = robot.qlim
Q = lo + (hi - lo) * rng.random((N_FK, 6))

best = {}
def keep(name, v):
    best[name] = max(best.get(name, 0.0), v)

for _ in range(3):
    t = time.perf_counter()
    ets.fkine(Q)
    keep("fk_per_s", N_FK / (time.perf_counter() - t))
    n1 = min(N_FK, 20_000)
    t = time.perf_counter()
    for q in Q[:n1]:
        ets.fkine(q)
    keep("fk_single_per_s", n1 / (time.perf_counter() - t))
    targets = [ets.eval(q) for q in Q[:N_IK]]
    seeds = Q[:N_IK] + 0.05 * rng.standard_normal((N_IK, 6))
    ok = 0
    t = time.perf_counter()
    for T, q0 in zip(targets, seeds):
        sol = ets.ik_LM(T, q0=q0)
        ok += int(sol.success)
    keep("ik_per_s", N_IK / (time.perf_counter() - t))
    best["ik_converged_share"] = ok / N_IK
print(f"rtb_version {rtb.__version__}")
for k, v in best.items():
    print(f"{k} {v:.4g}")
