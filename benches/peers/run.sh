#!/usr/bin/env bash
# rapidfix next to its peers, in one run on this machine (issue 15). Not run by CI.
#
#   benches/peers/run.sh            # REPS=5 interleaved repetitions, medians
#   SKIP_IKFK=1 benches/peers/run.sh  # the calibration rows and the check only
#
# Creates a venv (target/peers-venv; VENV=... to choose) with numpy, scipy and
# roboticstoolbox-python, generates the measurement files with rapidfix itself, runs every
# command REPS times interleaved (rapidfix, peer, rapidfix, peer, ...) with single-threaded BLAS
# and one rayon thread, and prints medians of the whole commands, the ratios, the load, and the
# numpy reference's check against rapidfix (same removed set, residuals to 1e-6 mm, and the
# table runs: same null directions ignored, residuals to 1e-6 mm where the parameter sets agree).
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV=${VENV:-target/peers-venv}
REPS=${REPS:-5}
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 RAYON_NUM_THREADS=1
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import numpy, scipy, roboticstoolbox' 2>/dev/null; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q numpy scipy roboticstoolbox-python
fi
PY="$VENV/bin/python"
cargo build --release -q
B=target/release/rapidfix
W=target/peers-data
mkdir -p "$W"
# The data (the recipe): simulated IRB 140, Table 3.5 truth, default noise, seed 1.
$B simulate -o "$W/m10k.csv" --points 10000 --seed 1 --force > /dev/null 2>&1
$B simulate -o "$W/m1k.csv" --points 1000 --seed 1 --force > /dev/null 2>&1
$B model show irb140 > "$W/irb140.json"

echo "# $(date -u '+%Y-%m-%d %H:%M UTC'), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc --all) cores"
echo "# $("$PY" -c 'import numpy, scipy, roboticstoolbox as r; print("numpy", numpy.__version__, "scipy", scipy.__version__, "roboticstoolbox", r.__version__)'), OPENBLAS_NUM_THREADS=1"
echo "# load before: $(cut -d' ' -f1-3 /proc/loadavg)"

now() { date +%s.%N; }
div() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.6f", a / b }'; }
median() { sort -g | awk '{a[NR]=$1} END {print (NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2)}'; }
# row NAME "RAPIDFIX COMMAND" "PEER COMMAND": interleaved REPS runs of both, medians, ratio.
row() {
    local name=$1 a=$2 b=$3 ta=() tb=() t
    for _ in $(seq "$REPS"); do
        t=$(now); eval "$a" > /dev/null; ta+=("$(awk -v a="$(now)" -v b="$t" 'BEGIN { print a - b }')")
        t=$(now); eval "$b" > /dev/null; tb+=("$(awk -v a="$(now)" -v b="$t" 'BEGIN { print a - b }')")
    done
    local ma mb
    ma=$(printf '%s\n' "${ta[@]}" | median)
    mb=$(printf '%s\n' "${tb[@]}" | median)
    printf '| %s | %.3f s | %.3f s | %.1fx | %s |\n' "$name" "$ma" "$mb" "$(div "$mb" "$ma")" "$(cut -d' ' -f1 /proc/loadavg)"
}
REF="$PY benches/peers/numpy_reference.py --model $W/irb140.json"
echo
echo "| work (whole command, median of $REPS) | rapidfix | numpy reference | peer / rapidfix | load |"
echo "|---|---:|---:|---:|---:|"
row "calibrate default (Table 4.1 LM runs), 10k poses" \
    "$B calibrate --measurements $W/m10k.csv -o $W/c10k.json --force --json" "$REF $W/m10k.csv --table"
row "calibrate default, 1k poses" \
    "$B calibrate --measurements $W/m1k.csv -o $W/c1k.json --force --json" "$REF $W/m1k.csv --table"
row "calibrate --no-table-lm, 10k poses" \
    "$B calibrate --measurements $W/m10k.csv -o $W/c10k.json --force --json --no-table-lm" "$REF $W/m10k.csv"
row "calibrate --no-table-lm, 1k poses" \
    "$B calibrate --measurements $W/m1k.csv -o $W/c1k.json --force --json --no-table-lm" "$REF $W/m1k.csv"

echo
echo "## Check: the numpy reference against rapidfix (same CSV)"
for n in 1k 10k; do
    $B calibrate --measurements "$W/m$n.csv" -o "$W/c$n.json" --force --json > "$W/s$n.json"
    $REF "$W/m$n.csv" --table --compare "$W/s$n.json" --compare-table "$W/c$n.json" || echo "MISMATCH on $n"
done

if [ -n "${SKIP_IKFK:-}" ]; then echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)"; exit 0; fi
echo
echo "## IK / FK (nominal IRB 140, one thread)"
cargo bench -q --bench ik_fk -- 200000 > "$W/ik_fk.txt"
"$PY" benches/peers/rtb_ik_fk.py > "$W/rtb.txt"
get() { awk -v k="$1" '$1 == k {print $2}' "$2"; }
printf '| %s | %.3g /s | %.3g /s | %.1fx |\n' "FK (rapidfix Ik::fk_flange vs rtb ETS.fkine, batch)" \
    "$(get fk_per_s "$W/ik_fk.txt")" "$(get fk_per_s "$W/rtb.txt")" \
    "$(div "$(get fk_per_s "$W/ik_fk.txt")" "$(get fk_per_s "$W/rtb.txt")")"
printf '| %s | %.3g /s | %.3g /s | %.1fx |\n' "IK one branch (Ik::nearest_on_branch vs rtb ik_LM)" \
    "$(get ik_branch_per_s "$W/ik_fk.txt")" "$(get ik_per_s "$W/rtb.txt")" \
    "$(div "$(get ik_branch_per_s "$W/ik_fk.txt")" "$(get ik_per_s "$W/rtb.txt")")"
printf '| %s | %.3g /s | %.3g /s | %.1fx |\n' "IK all 8 branches (Ik::nearest vs rtb ik_LM)" \
    "$(get ik_all_per_s "$W/ik_fk.txt")" "$(get ik_per_s "$W/rtb.txt")" \
    "$(div "$(get ik_all_per_s "$W/ik_fk.txt")" "$(get ik_per_s "$W/rtb.txt")")"
cat "$W/ik_fk.txt" "$W/rtb.txt" | sed 's/^/# /'
echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)"
