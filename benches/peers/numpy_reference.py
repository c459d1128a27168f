#!/usr/bin/env python3
"""Independent, vectorised numpy implementation of rapidfix's calibration pipeline (issue 15).

Reads the same measurement CSV (SPEC §9: id,q1..q6 in degrees, x,y,z in mm) and the same model
file (`rapidfix model show irb140 > model.json`), and runs, with numpy only:
  1. Kabsch registration of the nominal chain onto the measurements;
  2. identifiability analysis: analytic Jacobian in the device frame, columns scaled by
     1/max_i |dp_i/dp_c| (zero for a column without effect), R of the scaled Jacobian by QR,
     removal of the parameter with the largest entry of the smallest right singular vector
     (ties within 0.02: a length before an angle, a later op before an earlier one) while the
     condition number is >= 100;
  3. Levenberg-Marquardt on the reduced model (analytic Jacobian, columns scaled to unit norm,
     damping mu*I in the original units, mu0 = 1e-3, lambda = 10; Cholesky of the scaled normal
     equations), stopping when the cost falls by less than 1e-10 (relative) or the predicted
     decrease is below rounding;
  4. with --table: LM at every removal step (the Table 4.1 runs, QR of the augmented system,
     50-iteration limit), as `rapidfix calibrate` does by default. As rapidfix's
     (calibration::TABLE_NULL_REL_TOL), these runs find their null directions once at the
     start -- singular values of the unit-norm-scaled R below NULL_REL_TOL of the largest,
     and columns whose norm is below NULL_REL_TOL of the largest -- and every step stays in the
     span of the other right singular vectors (a fixed subspace of the free parameters; its
     own normal equations when their condition number is below 100, else QR), so
     they converge instead of creeping along the exact redundancies; the stall test (relative
     cost decrease < 1e-9 over 3 accepted iterations) stays as a safety stop.
It is not a port: the chain is evaluated for all poses at once (arrays m x 3 x 3), the
Jacobian is formed as one m x 3 x n array, and LAPACK does QR/SVD/Cholesky.

Prints the removed set, the residuals and the timings; with --compare SUMMARY.json (the
`rapidfix calibrate --json` output on the same file) also rapidfix's figures and the
differences. Run single-threaded: OPENBLAS_NUM_THREADS=1 (benches/peers/run.sh does).
"""
import argparse, json, sys, time
import numpy as np

AXIS = {"x": 0, "y": 1, "z": 2}
NULL_REL_TOL = 1e-10  # rapidfix calibration::TABLE_NULL_REL_TOL
STALL = (3, 1e-9)  # rapidfix calibration::TABLE_STALL
ROT_COLS = {0: (1, 2), 1: (2, 0), 2: (0, 1)}  # Rx, Ry, Rz rotate these column pairs


def load_model(path):
    d = json.load(open(path))
    names = list(d["nominal"].keys())
    ops = [(o["op"][0] == "R", AXIS[o["op"][1].lower()], names.index(o["param"]),
            o.get("joint", 0) - 1) for link in d["links"] for o in link["ops"]]
    return names, np.array([d["nominal"][n] for n in names]), ops


def load_csv(path):
    rows = [l for l in open(path) if l.strip() and not l.startswith("#")]
    head = rows[0].strip().split(",")
    a = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    col = {h: i for i, h in enumerate(head)}
    q = np.radians(a[:, [col["q%d" % k] for k in range(1, 7)]])
    return q, a[:, [col["x"], col["y"], col["z"]]]


def chain(ops, p, q, jac=False):
    """Positions (m x 3) and, with jac, the Jacobian (m x 3 x n) of the chain end."""
    m = q.shape[0]
    r = np.tile(np.eye(3), (m, 1, 1))
    t = np.zeros((m, 3))
    frames = []
    for rot, ax, pi, j in ops:
        if jac:
            frames.append((rot, r[:, :, ax].copy(), t.copy(), pi))
        v = p[pi] + (q[:, j] if j >= 0 else 0.0)
        if rot:
            a, b = ROT_COLS[ax]
            c, s = np.cos(v), np.sin(v)
            c, s = (c[:, None], s[:, None]) if np.ndim(v) else (c, s)
            ca, cb = r[:, :, a].copy(), r[:, :, b].copy()
            r[:, :, a] = ca * c + cb * s
            r[:, :, b] = -ca * s + cb * c
        else:
            t += r[:, :, ax] * (v[:, None] if np.ndim(v) else v)
    if not jac:
        return t, None
    J = np.zeros((m, 3, len(p)))
    for rot, axis, origin, pi in frames:
        J[:, :, pi] += np.cross(axis, t - origin) if rot else axis
    return t, J


def kabsch(a, b):
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, cb - rot @ ca


def analyse(J, names, ops, k_max=100.0, tie=0.02):
    m, _, n = J.shape
    norms = np.linalg.norm(J, axis=1).max(0)
    scale = np.where(norms > 1e-9 * norms.max(), 1.0 / np.where(norms > 0, norms, 1), 0.0)
    R = np.linalg.qr(J.reshape(3 * m, n) * scale, mode="r")
    is_len = [not any(o[0] for o in ops if o[2] == c) for c in range(n)]
    pos = [min(i for i, o in enumerate(ops) if o[2] == c) for c in range(n)]
    s = list(range(n))
    removed, ks = [c for c in s if scale[c] == 0.0], []
    s = [c for c in s if scale[c] != 0.0]
    while True:
        _, sv, vt = np.linalg.svd(R[:, s])
        k = sv[0] / sv[-1] if sv[-1] > 0 else np.inf
        ks.append(k)
        if k < k_max:
            return s, removed, k, ks
        v = np.abs(vt[-1])
        order = np.argsort(-v, kind="stable")
        a, b = s[order[0]], s[order[1]]
        if v[order[0]] - v[order[1]] < tie:
            a = (a if is_len[a] else b) if is_len[a] != is_len[b] else (a if pos[a] > pos[b] else b)
        removed.append(a)
        s = [c for c in s if c != a]


def lm(ops, p0, q, meas, rg, tg, free, qr=False, max_it=50, mu=1e-3, lam=10.0):
    """LM from p0; returns (params, residuals, iterations, termination, null directions)."""
    p = p0.copy()
    nulls = lambda bs: 0 if bs is None else len(free) - bs.shape[1]

    def res(pp):
        return meas - (chain(ops, pp, q)[0] @ rg.T + tg)

    e = res(p)
    cost = (e * e).sum()
    costs = [cost]
    it, why = 0, "iteration limit"
    nf = len(free)
    basis = None  # kept directions (original units), fixed at the start (qr / table runs)
    while it < max_it:
        _, J = chain(ops, p, q, jac=True)
        Jf = np.einsum("ij,mjn->min", rg, J[:, :, free]).reshape(-1, len(free))
        b = e.reshape(-1)
        norms = np.linalg.norm(Jf, axis=0)
        sc = 1.0 / np.where(norms > 0, norms, 1.0)
        Js = Jf * sc
        if qr:
            Q, Rr = np.linalg.qr(Js)
            c = Q.T @ b
            if it == 0:
                null_col = norms < NULL_REL_TOL * norms.max()
                _, sv, vt = np.linalg.svd(Rr * ~null_col)
                keep = sv >= NULL_REL_TOL * sv.max()
                if 0 < keep.sum() < nf:
                    basis = np.where(null_col[:, None], 0.0, vt[keep].T * sc[:, None])
            W = None if basis is None else basis / sc[:, None]
            Gp = None
            if W is not None:
                # The kept directions' normal equations, when well conditioned (k < 100).
                Gp = W.T @ (Js.T @ Js) @ W
                ev = np.linalg.eigvalsh(Gp)
                if not (ev.min() > 0 and np.sqrt(ev.max() / ev.min()) < 100):
                    Gp = None
                else:
                    Dp, gp, g = W.T @ (sc[:, None] ** 2 * W), W.T @ (Js.T @ b), Js.T @ b
        else:
            G, g = Js.T @ Js, Js.T @ b
        accepted = False
        while mu < 1e16:
            if qr and Gp is not None:
                step = W @ np.linalg.solve(Gp + mu * Dp, gp)
                if abs(step @ g) <= 1e-13 * cost:
                    return p, e, it, "converged", nulls(basis)
            elif qr and W is not None:
                A = np.vstack([Rr @ W, (np.sqrt(mu) * sc)[:, None] * W])
                y = np.linalg.lstsq(A, np.concatenate([c, np.zeros(nf)]), rcond=None)[0]
                step = W @ y
            elif qr:
                A = np.vstack([Rr, np.diag(np.sqrt(mu) * sc)])
                step = np.linalg.lstsq(A, np.concatenate([c, np.zeros(len(free))]), rcond=None)[0]
            else:
                step = np.linalg.solve(G + mu * np.diag(sc * sc), g)
                if abs(step @ g) <= 1e-13 * cost:
                    return p, e, it, "converged", nulls(basis)
            trial = p.copy()
            trial[free] += step * sc
            et = res(trial)
            ct = (et * et).sum()
            if np.isfinite(ct) and ct < cost:
                rel = (cost - ct) / cost
                p, e, cost, it, mu, accepted = trial, et, ct, it + 1, mu / lam, True
                if rel < 1e-10:
                    return p, e, it, "converged", nulls(basis)
                if qr and len(costs) >= STALL[0]:
                    old = costs[-STALL[0]]
                    if old - ct < STALL[1] * old:
                        return p, e, it, "stalled", nulls(basis)
                costs.append(ct)
                break
            if np.linalg.norm(step) < 1e-12 or abs(ct - cost) <= 1e-15 * cost:
                return p, e, it, "converged", nulls(basis)
            mu *= lam
        if not accepted:
            return p, e, it, "no improvement possible", nulls(basis)
    return p, e, it, why, nulls(basis)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csv")
    ap.add_argument("--model", required=True, help="model JSON (rapidfix model show irb140)")
    ap.add_argument("--table", action="store_true", help="also LM at every removal step")
    ap.add_argument("--compare", help="rapidfix calibrate --json summary of the same file")
    ap.add_argument("--compare-table", help="rapidfix's calibration file (-o) of the same run: "
                    "its removal_steps against the --table runs")
    a = ap.parse_args()
    t0 = time.perf_counter()
    names, nominal, ops = load_model(a.model)
    q, meas = load_csv(a.csv)
    t_read = time.perf_counter()
    rg, tg = kabsch(chain(ops, nominal, q)[0], meas)
    _, J = chain(ops, nominal, q, jac=True)
    free, removed, k, ks = analyse(np.einsum("ij,mjn->min", rg, J), names, ops)
    t_an = time.perf_counter()
    table = []
    if a.table:
        for i in range(len(removed)):
            s = [c for c in range(len(names)) if c not in removed[:i]]
            _, e, it, why, nn = lm(ops, nominal, q, meas, rg, tg, s, qr=True)
            d = np.linalg.norm(e, axis=1)
            table.append((len(s), it, why, nn, d.mean(), d.max(),
                          sorted(names[c] for c in removed[:i])))
    t_tab = time.perf_counter()
    p, e, it, why, _ = lm(ops, nominal, q, meas, rg, tg, sorted(free))
    d = np.linalg.norm(e, axis=1)
    t_end = time.perf_counter()
    rm = sorted(names[c] for c in removed)
    print(f"numpy reference: {len(q)} poses, {len(names)} parameters -> {len(free)} (k = {k:.4g})")
    print(f"  removed (in order): {', '.join(names[c] for c in removed)}")
    for n_p, i, w, nn, mean, mx, _ in table:
        print(f"  table {n_p:2d} params: LM {i:2d} it ({w}, {nn} null dir.), "
              f"mean {mean:.9f} mm, max {mx:.9f} mm")
    print(f"  reduced LM: {it} iterations ({why}); residual mean {d.mean():.9f} mm, "
          f"max {d.max():.9f} mm, rms {np.sqrt((d * d).mean()):.9f} mm")
    print(f"  time: read {t_read - t0:.3f} s, registration + analysis {t_an - t_read:.3f} s, "
          f"table LM {t_tab - t_an:.3f} s, reduced LM {t_end - t_tab:.3f} s, "
          f"total {t_end - t0:.3f} s")
    if a.compare:
        s = json.load(open(a.compare))
        same = sorted(s["removed"]) == rm
        dm = abs(s["residual_after_mm"]["mean_mm"] - d.mean())
        dx = abs(s["residual_after_mm"]["max_mm"] - d.max())
        print(f"  rapidfix: removed {', '.join(s['removed'])}; mean "
              f"{s['residual_after_mm']['mean_mm']:.9f} mm, max {s['residual_after_mm']['max_mm']:.9f} mm")
        print(f"  same removed set: {'yes' if same else 'NO'}; |Δ mean| {dm:.1e} mm, |Δ max| {dx:.1e} mm")
        if not same or dm > 1e-6 or dx > 1e-6:
            sys.exit(1)
    if a.compare_table and table:
        steps = json.load(open(a.compare_table))["removal_steps"]
        worst, bad = 0.0, False
        for k, ((n_p, i, w, nn, mean, mx, gone), st) in enumerate(zip(table, steps)):
            r = st["residual"]
            if sorted(x["removed"] for x in steps[:k]) != gone:
                # Exactly redundant parameters removed in another order (decided by rounding
                # in both): the rows are fits of different parameter sets.
                print(f"  table {n_p:2d}: another parameter set in rapidfix (removal order), "
                      f"mean {r['mean_mm']:.9f}, max {r['max_mm']:.9f} mm; not compared")
                continue
            dm, dx = abs(r["mean_mm"] - mean), abs(r["max_mm"] - mx)
            worst = max(worst, dm, dx)
            same = n_p == st["n_params"] and nn == st.get("null_directions_ignored")
            bad |= not same or dm > 1e-6 or dx > 1e-6
            print(f"  table {n_p:2d}: rapidfix {st['lm_iterations']:2d} it ({st['termination']}, "
                  f"{st.get('null_directions_ignored')} null dir.), mean {r['mean_mm']:.9f}, "
                  f"max {r['max_mm']:.9f} mm; |Δ| {max(dm, dx):.1e} mm")
        print(f"  table rows agree (null directions, mean/max to 1e-6 mm): "
              f"{'no' if bad else 'yes'} (largest |Δ| {worst:.1e} mm)")
        if bad:
            sys.exit(1)


if __name__ == "__main__":
    main()
