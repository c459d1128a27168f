#!/usr/bin/env bash
# Runs `rapidfix compensate` (module and tree) and `check` with two binaries and compares
# stdout, stderr, the exit code and every file written (module with its mark, --json,
# --report with SOURCE_DATE_EPOCH, --out-dir trees), byte for byte. For speed work that must
# not change a compensated module. Calibrations of the robots of the corpus (IRB 120, 140,
# 1200-5/0.9, 2600-12/1.85, MANIFEST.tsv) are simulated and calibrated by the old binary.
#   benches/support/compare_compensate_cli.sh OLD NEW [SHARED] [BIG_MODULE… with BIG_CAL=file]
# e.g. BIG_CAL=/tmp/cal10k.json … OLD NEW ../shared /tmp/cbench/tilted.mod /tmp/cbench/border.mod
set -u
export SOURCE_DATE_EPOCH=1800000000
OLD=$(realpath "$1"); NEW=$(realpath "$2"); S=$(realpath "${3:-../shared}"); shift 3 2>/dev/null || shift $#
SAMPLES=$(realpath "$(dirname "$0")/../../rapid_samples")
W=$(mktemp -d); C=$S/rapid_corpus
mkdir -p $W/cal
for m in irb140 irb120 irb1200-5-0.9 irb2600-12-1.85; do
  (cd $W/cal && $OLD simulate --model $m --points 200 --seed 3 -o $m.csv --force >/dev/null 2>&1 &&
    $OLD calibrate --model $m --measurements $m.csv -o $m.json --force >/dev/null 2>&1) || echo "calibration of $m failed"
done
robot_of() {
  case "$1" in
    *ManicZanic*|*rparak*) echo irb120;;
    *umairfaisal*) echo irb1200-5-0.9;;
    *MASCAM*) echo irb2600-12-1.85;;
    *) echo irb140;;
  esac
}
fails=0; n=0
compare() { # compare NAME: the old and the new run folders
  n=$((n+1))
  if ! diff -r -q $W/old $W/new >/dev/null; then
    echo "DIFF: $1"; diff -r -q $W/old $W/new | head -5; fails=$((fails+1))
  fi
}
both() { # both CMD…: CMD run by each binary (BIN) in a fresh folder
  for k in old new; do
    local B=$OLD; [ $k = new ] && B=$NEW
    rm -rf $W/$k; mkdir -p $W/$k
    (cd $W/$k && BIN=$B eval "$@")
  done
}
run() { # run OUT ARGS…: one invocation, its stdout, stderr and exit code kept as OUT.*
  local out=$1; shift
  $BIN "$@" >$out.out 2>$out.err; echo $? >$out.rc
}
module_case() { # module_case NAME CAL INPUT [ARGS…]
  local name=$1 cal=$2 input=$3; shift 3
  EXTRA=("$@")
  both 'run text compensate "$input" --calibration $cal --allow-partial -o out.mod "${EXTRA[@]}";
        run json compensate "$input" --calibration $cal --allow-partial -o outj.mod --json "${EXTRA[@]}";
        run rep compensate "$input" --calibration $cal --allow-partial -o outr.mod --report rep "${EXTRA[@]}";
        run one compensate "$input" --calibration $cal --allow-partial -o out1.mod --json --jobs 1 "${EXTRA[@]}";
        run chk check "$input" --calibration $cal --json "${EXTRA[@]}"'
  compare "$name"
}
for f in "$C"/*.mod "$C"/*.prg "$C"/*.sys; do
  [ -f "$f" ] || continue
  r=$(robot_of "$f")
  module_case "$(basename "$f")" $W/cal/$r.json "$f"
  module_case "$(basename "$f") --tool tool0" $W/cal/$r.json "$f" --tool tool0
done
SN=$C/umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__SnakesAndLadders.mod
RT=$C/umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__Robtargets.mod
module_case "snakes --with robtargets" $W/cal/irb1200-5-0.9.json "$SN" --with "$RT"
module_case "robtargets --with snakes" $W/cal/irb1200-5-0.9.json "$RT" --with "$SN"
for f in "$SAMPLES"/*.mod; do module_case "sample $(basename "$f")" $W/cal/irb140.json "$f"; done
for b in irb120_topsy_BACKUP_2024-08-08:irb120: irb1200_samxl_grinding:irb1200-5-0.9: \
  irb1200_samxl_grinding:irb1200-5-0.9:--ignore-absolute-accuracy; do
  IFS=: read -r bk r fl <<<"$b"
  both 'run text compensate $S/backups/$bk --calibration $W/cal/$r.json --out-dir tree --allow-partial $fl;
        run json compensate $S/backups/$bk --calibration $W/cal/$r.json --out-dir treej --allow-partial --json $fl;
        run one compensate $S/backups/$bk --calibration $W/cal/$r.json --out-dir tree1 --allow-partial --jobs 1 $fl'
  compare "backup $bk $fl"
  # No tree when targets fail without --allow-partial; a dry run; --in-place on a copy (its
  # .bak files and rewritten modules compared).
  both 'run strict compensate $S/backups/$bk --calibration $W/cal/$r.json --out-dir trees --json $fl;
        run dry compensate $S/backups/$bk --calibration $W/cal/$r.json --dry-run --allow-partial --json $fl;
        cp -r $S/backups/$bk inplace;
        run inplace compensate inplace --calibration $W/cal/$r.json --in-place --allow-partial --jobs 2 $fl;
        cp -r $S/backups/$bk inplaces;
        run inplaces compensate inplaces --calibration $W/cal/$r.json --in-place $fl'
  compare "backup $bk $fl: strict, dry run, in place"
done
BIG=("$@")
for m in "${BIG[@]}"; do
  for j in 1 2; do
    both 'run json compensate "$m" --calibration "$BIG_CAL" --jobs $j --allow-partial -o out.mod --json;
          run rep compensate "$m" --calibration "$BIG_CAL" --jobs $j --allow-partial -o outr.mod --report rep'
    compare "$(basename "$m") --jobs $j"
  done
done
[ -n "${KEEP:-}" ] && echo "kept $W" || rm -rf "$W"
echo "cases $n, differing $fails"
[ $fails = 0 ]
