#!/usr/bin/env bash
# Two rapidfix binaries on the same RAPID inputs, byte for byte (issue 15: a parser or model
# change must not change any output).
#
#   benches/support/compare_rapid_cli.sh OLD_BINARY NEW_BINARY CALIBRATION [WORKDIR] [EXTRA_INPUT...]
#
# Both binaries must have the same file name (clap prints it in usage messages), e.g.
# /tmp/old/rapidfix and target/release/rapidfix.
# Inputs: every module of shared/rapid_corpus (alone), both backups of shared/backups, the
# Snakes pair (Robtargets + SnakesAndLadders) and the UNAL pair (Module1 + CalibData), the
# EXTRA_INPUTs (modules or backups, e.g. /tmp/cbench/tilted.mod, a generated bench backup),
# and damaged copies of the corpus modules (truncated at 1/3 and 2/3, one `]` made `,`, one
# `,` dropped, one byte made NUL; deterministic). For each input both binaries run, from the
# same directory and with the same paths:
#   targets, targets --json, check --json --calibration CAL,
#   compensate --calibration CAL --allow-partial --force --json --report DIR -o OUT (a module)
#   or --out-dir DIR (a backup or a pair of modules: the first is compensated, the second lent
#   with --with).
# Compared: stdout, stderr, exit code and every file written (diff -r of the output trees).
# Prints each difference and the number of runs compared; exits 1 on any difference.
# Not run by CI.
set -uo pipefail
OLD=$1
NEW=$2
CAL=$3
W=${4:-/tmp/rapidfix_compare_rapid}
shift 4 2>/dev/null || shift $#
EXTRA=("$@")
SHARED=${RAPIDFIX_SHARED:-$(dirname "$0")/../../../shared}
# The reports' generation time, pinned (it would differ between two runs a second apart).
export SOURCE_DATE_EPOCH=1800000000
rm -rf "$W"
mkdir -p "$W/in" "$W/old" "$W/new"
runs=0
wrote=0
bad=0

# run TAG ARGS... : runs both binaries with ARGS ({OUT} is replaced by an output directory
# that is the same path for both runs), then compares.
run() {
    local tag=$1
    shift
    local which
    for which in old new; do
        local b=$OLD
        [ $which = new ] && b=$NEW
        rm -rf "$W/out"
        mkdir -p "$W/out"
        local args=()
        for a in "$@"; do args+=("${a//\{OUT\}/$W/out}"); done
        (cd "$W/out" && "$b" "${args[@]}" > "$W/$which/stdout" 2> "$W/$which/stderr")
        echo $? > "$W/$which/rc"
        rm -rf "$W/$which/tree"
        mv "$W/out" "$W/$which/tree"
    done
    runs=$((runs + 1))
    [ -n "$(ls -A "$W/new/tree")" ] && wrote=$((wrote + 1))
    local d="" part
    for part in stdout stderr rc; do
        cmp -s "$W/old/$part" "$W/new/$part" || d="$d $part"
    done
    diff -r "$W/old/tree" "$W/new/tree" > /dev/null 2>&1 || d="$d files"
    if [ -n "$d" ]; then
        bad=$((bad + 1))
        echo "DIFFERS ($d): $tag"
        diff "$W/old/stdout" "$W/new/stdout" | head -5
        diff "$W/old/stderr" "$W/new/stderr" | head -5
    fi
}

module() {
    local tag=$1 f=$2
    run "$tag targets" targets "$f"
    run "$tag targets --json" targets --json "$f"
    run "$tag check" check --json --calibration "$CAL" "$f"
    run "$tag compensate" compensate --calibration "$CAL" --allow-partial --force --json \
        --report "{OUT}/report" -o "{OUT}/out.mod" "$f"
}

corpus=()
for f in "$SHARED"/rapid_corpus/*; do
    case "$f" in *.tsv | *.md) continue ;; esac
    corpus+=("$f")
done
for f in "${corpus[@]}"; do
    module "$(basename "$f")" "$f"
done

pair() {
    local tag=$1 a=$2 b=$3
    run "$tag targets" targets "$a" "$b"
    run "$tag targets --json" targets --json "$a" "$b"
    run "$tag targets --json (reversed)" targets --json "$b" "$a"
    run "$tag check" check --json --calibration "$CAL" "$a" "$b"
    run "$tag compensate" compensate --calibration "$CAL" --allow-partial --force --json \
        --report "{OUT}/report" -o "{OUT}/out.mod" "$a" --with "$b"
}
C=$SHARED/rapid_corpus
pair snakes "$C/umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__SnakesAndLadders.mod" \
    "$C/umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__Robtargets.mod"
pair unal "$C/Robotica-UNAL-G3-A__robotics_lab1__RAPID__Module1.mod" \
    "$C/Robotica-UNAL-G3-A__robotics_lab1__RAPID__CalibData.mod"

backup() {
    local tag=$1 d=$2
    run "$tag targets" targets "$d"
    run "$tag targets --json" targets --json "$d"
    run "$tag targets --summary" targets --summary "$d"
    # The calibration may be of another arm than the backup's: --force-robot.
    run "$tag check" check --json --calibration "$CAL" --force-robot "$d"
    run "$tag compensate" compensate --calibration "$CAL" --allow-partial --force --json \
        --force-robot --out-dir "{OUT}/tree" "$d"
}
for d in "$SHARED"/backups/*/; do
    backup "$(basename "$d")" "$d"
done
for x in "${EXTRA[@]}"; do
    if [ -d "$x" ]; then backup "$x" "$x"; else module "$x" "$x"; fi
done

# Damaged copies of the corpus modules.
python3 - "$W/in" "${corpus[@]}" <<'EOF'
import os, sys
out = sys.argv[1]
for k, path in enumerate(sys.argv[2:]):
    src = open(path, "rb").read()
    stem = f"{k:02d}"
    variants = {
        "cut1": src[: len(src) // 3],
        "cut2": src[: 2 * len(src) // 3],
    }
    def at(b, nth):
        idx = [i for i, c in enumerate(src) if c == b]
        return idx[(len(idx) * nth) // 3] if idx else None
    i = at(ord("]"), 1)
    if i is not None:
        variants["bracket"] = src[:i] + b"," + src[i + 1 :]
    i = at(ord(","), 2)
    if i is not None:
        variants["comma"] = src[:i] + src[i + 1 :]
    if src:
        i = len(src) // 2
        variants["nul"] = src[:i] + b"\0" + src[i + 1 :]
    for name, data in variants.items():
        with open(os.path.join(out, f"{stem}-{name}.mod"), "wb") as f:
            f.write(data)
EOF
for f in "$W"/in/*.mod; do
    module "damaged $(basename "$f")" "$f"
done

echo "$runs runs compared ($wrote wrote files), $bad differ"
[ $bad = 0 ]
