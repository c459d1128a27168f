#!/usr/bin/env bash
# Two rapidfix binaries' calibrations on the same simulated data, number by number (issue 15:
# an optimisation must not change the calibration figures beyond 1e-6 mm / 1e-9 rad).
#
#   benches/support/compare_calibration.sh OLD_BINARY NEW_BINARY [WORKDIR]
#
# Simulates the 1k and 10k sets (IRB 140, Table 3.5 truth, seed 1, as benches/peers/run.sh),
# runs `calibrate --json` (with and without --no-table-lm) with both binaries on 1 and 2 rayon
# threads, and compares every number of the printed summary and of the written calibration
# file: the largest absolute difference, where it is, and any non-numeric difference. Exits 1
# when a number differs by more than 1e-6 (mm) or, for a key naming an angle in rad, 1e-9.
# Also checks that 1 and 2 threads give the same bytes. Not run by CI.
set -euo pipefail
OLD=$1
NEW=$2
W=${3:-/tmp/rapidfix_compare}
mkdir -p "$W"
"$NEW" simulate -o "$W/m10k.csv" --points 10000 --seed 1 --force > /dev/null 2>&1
"$NEW" simulate -o "$W/m1k.csv" --points 1000 --seed 1 --force > /dev/null 2>&1
status=0
for n in 1k 10k; do
    for table in --no-table-lm ""; do
        [ "$n" = 10k ] && [ -z "$table" ] && continue
        tag="$n${table:+-notable}"
        for t in 1 2; do
            for which in old new; do
                b=$OLD
                [ $which = new ] && b=$NEW
                # The -o path is printed in the summary: the same for both binaries.
                RAYON_NUM_THREADS=$t "$b" calibrate --measurements "$W/m$n.csv" -o "$W/cal.json" \
                    --force --json $table > "$W/$which-$tag-$t.summary.json"
                mv "$W/cal.json" "$W/$which-$tag-$t.cal.json"
            done
        done
        for which in old new; do
            for f in summary cal; do
                cmp -s "$W/$which-$tag-1.$f.json" "$W/$which-$tag-2.$f.json" ||
                    { echo "$which $tag $f: 1 and 2 threads differ"; status=1; }
            done
        done
        for f in summary cal; do
            python3 - "$W/old-$tag-1.$f.json" "$W/new-$tag-1.$f.json" "$tag $f" <<'EOF' || status=1
import json, re, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
diffs, other = [], []
def walk(x, y, path):
    if isinstance(x, dict) and isinstance(y, dict):
        for k in sorted(set(x) | set(y)):
            if k not in x or k not in y:
                other.append(f"{path}/{k}: only in {'new' if k not in x else 'old'}")
            else:
                walk(x[k], y[k], f"{path}/{k}")
    elif isinstance(x, list) and isinstance(y, list):
        if len(x) != len(y):
            other.append(f"{path}: lengths {len(x)} vs {len(y)}")
        for i, (u, v) in enumerate(zip(x, y)):
            walk(u, v, f"{path}[{i}]")
    elif isinstance(x, (int, float)) and isinstance(y, (int, float)) and not isinstance(x, bool):
        diffs.append((abs(x - y), path, x, y))
    elif x != y:
        other.append(f"{path}: {x!r} vs {y!r}")
walk(a, b, "")
diffs.sort(reverse=True)
info = a.get("information_matrix", {}).get("matrix", [])
def limit(path, x):
    # The information matrix: relative to its diagonal, sqrt(I_ii I_jj) (entries far below
    # it are rounding noise); condition numbers: relative; angles (rad) 1e-9; the rest (mm)
    # 1e-6.
    m = re.search(r"information_matrix/matrix\[(\d+)\]\[(\d+)\]", path)
    if m:
        i, j = int(m.group(1)), int(m.group(2))
        return 1e-9 * (abs(info[i][i] * info[j][j])) ** 0.5
    if path.endswith("/k") or "singular" in path:
        return 1e-6 * max(abs(x), 1e-300)
    if re.search(r"(theta|alpha|beta|gamma)|_rad|/r[xyz]", path):
        return 1e-9
    return 1e-6
bad = [d for d in diffs if d[0] > limit(d[1], d[2])]
top = diffs[0] if diffs else (0.0, "-", 0, 0)
print(f"{sys.argv[3]}: {len(diffs)} numbers, largest difference {top[0]:.3e} at {top[1]} ({top[2]!r} vs {top[3]!r})")
rest = [d for d in diffs if "information_matrix" not in d[1]]
if rest and rest is not diffs and rest[0] is not top:
    print(f"    outside the information matrix: {rest[0][0]:.3e} at {rest[0][1]}")
for d in diffs[1:4]:
    if d[0] > 0:
        print(f"    next: {d[0]:.3e} at {d[1]}")
for o in other[:10]:
    print("    differs:", o)
if bad:
    print(f"    OVER TOLERANCE: {len(bad)} numbers, e.g. {bad[0][1]}")
sys.exit(1 if bad else 0)
EOF
        done
    done
done
exit $status
