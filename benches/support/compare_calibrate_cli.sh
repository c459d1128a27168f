#!/usr/bin/env bash
# Runs a list of `rapidfix calibrate` (and simulate) invocations with two binaries, each in its
# own scratch folder with the same relative paths, and compares stdout, stderr, the exit code
# and every file written, byte for byte. For refactors that must not change the command.
#   benches/support/compare_calibrate_cli.sh OLD_BINARY NEW_BINARY [SHARED]
set -uo pipefail
OLD=$(realpath "$1"); NEW=$(realpath "$2"); SHARED=$(realpath "${3:-../shared}")
# The reports' generation time, pinned (else two runs a second apart differ in it).
export SOURCE_DATE_EPOCH=1800000000
RD=$SHARED/real_data
W=$(mktemp -d)
UR5="--columns id=step_order,x=x_t,y=y_t,z=z_t,dx=x_dif,dy=y_dif,dz=z_dif,q1=joint_1,q2=joint_2,q3=joint_3,q4=joint_4,q5=joint_5,q6=joint_6 --deviation target-minus-measured"
UR10="--delimiter semicolon --decimal-comma --columns q1=shoulder_pan_joint,q2=shoulder_lift_joint,q3=elbow_joint,q4=wrist_1_joint,q5=wrist_2_joint,q6=wrist_3_joint,x=measurement_x,y=measurement_y,z=measurement_z,rx=measurement_rx,ry=measurement_ry,rz=measurement_rz,sx=measurement_std_x,sy=measurement_std_y,sz=measurement_std_z,srx=measurement_std_rx,sry=measurement_std_ry,srz=measurement_std_rz --joint-unit rad --rotation xyz-intrinsic --angle-unit deg"
CASES=(
  "calibrate"
  "calibrate --json"
  "calibrate --no-table-lm --points 200 --seed 7"
  "calibrate --report rep"
  "calibrate --holdout 0.3 --points 300"
  "calibrate --compliance j2,j3 --points 300 --no-table-lm"
  "calibrate --compliance j2 --payload 2,0,0,50 --holdout 0.3 --points 300 --no-table-lm --json"
  "simulate -o m.csv --points 400 --seed 3 --force"
  "calibrate --measurements m.csv --no-table-lm"
  "calibrate --measurements m.csv --truth table35 --no-table-lm"
  "calibrate --measurements m.csv --validate m.csv --no-table-lm --json"
  "calibrate --measurements m.csv --average-repeats --reject-outliers --no-table-lm"
  "calibrate --measurements m.csv --truth missing.json"
  "calibrate --measurements missing.csv"
  "calibrate --measurements m.csv --std-floor 0.01 --no-table-lm --json"
  "calibrate --measurements m.csv -o m.csv"
  "calibrate --model ur5 --measurements $RD/pauljac7700__serial_robots_datasets__UR5__3D_UR5_uncalibrated_grid_cleaned.csv $UR5 --fit-tool-start --no-table-lm --validate $RD/pauljac7700__serial_robots_datasets__UR5__3D_UR5_uncalibrated_random_cleaned.csv"
  "calibrate --model ur5 --measurements $RD/pauljac7700__serial_robots_datasets__UR5__3D_UR5_uncalibrated_grid_cleaned.csv $UR5 --no-table-lm"
  "calibrate --model ur10 --measurements $RD/christianlandgraf__ipa-robot-accuracy__Series_B__measurements_joint_configurations.csv $UR10 --tool-pose $RD/christianlandgraf__ipa-robot-accuracy__Series_B__Trafo_TM_F_init.txt --tool-pose-inverse --weight-by-std --holdout 0.3 --no-table-lm --std-floor 0.001 --json"
  "calibrate --measurements $RD/christianlandgraf__ipa-robot-accuracy__Series_B__measurements_joint_configurations.csv"
  "calibrate --report c.json -o c.json"
  "calibrate --measurements far.csv --no-table-lm"
  "calibrate --poses poses.csv --no-table-lm"
  "calibrate --measurements poses.csv"
)
# derived inputs, made by each scratch folder's own simulate case: rows pushed 500 mm off,
# and the joint columns alone (a poses file)
derive() {
  awk -F, 'BEGIN{OFS=","} /^#/ || /^id/ {print; next} {n++; if (n % 37 == 0) $8 += 500; print}' m.csv >far.csv
  awk -F, 'BEGIN{OFS=","} /^#/ {next} {print $2,$3,$4,$5,$6,$7}' m.csv >poses.csv
}
fails=0
for i in "${!CASES[@]}"; do
  for k in old new; do
    BIN=$OLD; [ $k = new ] && BIN=$NEW
    mkdir -p "$W/$k"; cd "$W/$k"
    args=${CASES[$i]}
    # every calibrate case writes its own file, unless it names -o itself
    [[ $args == calibrate* && $args != *" -o "* ]] && args="$args -o c$i.json"
    [ -f m.csv ] && [ ! -f far.csv ] && derive
    $BIN $args >"$W/$k.$i.out" 2>"$W/$k.$i.err"; echo $? >"$W/$k.$i.rc"
    # the files of this case, with their bytes
    find . -type f ! -name '*.tmp' | sort | while read -r f; do echo "== $f"; cat "$f"; done >"$W/$k.$i.files"
  done
  for s in out err rc files; do
    if ! cmp -s "$W/old.$i.$s" "$W/new.$i.$s"; then
      echo "DIFF case $i ($s): ${CASES[$i]}"; diff "$W/old.$i.$s" "$W/new.$i.$s" | head -8; fails=$((fails+1))
    fi
  done
done
echo "${#CASES[@]} cases, $fails differences (scratch: $W)"
[ $fails = 0 ]
