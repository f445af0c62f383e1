#!/usr/bin/env bash
# Launch N real PX4 SITL instances (Gazebo, x500) on the ports the fake uses:
# instance I has MAV_SYS_ID I+1 and its offboard link on udp 14540+I (companion: udpin://0.0.0.0:14540+I).
# Needs a built PX4-Autopilot (make px4_sitl); set PX4_DIR to its checkout. Ctrl-C stops all.
#   PX4_DIR=~/PX4-Autopilot sitl/px4_sitl.sh 2
set -euo pipefail

n="${1:-1}"
px4_dir="${PX4_DIR:-$HOME/PX4-Autopilot}"
model="${PX4_SIM_MODEL:-gz_x500}"
build="$px4_dir/build/px4_sitl_default"

if ! [[ "$n" =~ ^[1-9][0-9]*$ ]]; then
  echo "usage: $0 N   (N >= 1 instances)" >&2
  exit 2
fi
if [ ! -x "$build/bin/px4" ]; then
  echo "px4_sitl.sh: no PX4 build at $build (run 'make px4_sitl' in PX4_DIR first)" >&2
  exit 2
fi

pids=()
cleanup() {
  for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
  wait || true
}
trap cleanup INT TERM EXIT

for ((i = 0; i < n; i++)); do
  work="$build/instance_$i"
  mkdir -p "$work"
  # Instances side by side along y, 2 m apart; the mission's start poses are flown to by the companion.
  (
    cd "$work"
    PX4_SYS_AUTOSTART=4001 PX4_SIM_MODEL="$model" PX4_GZ_MODEL_POSE="0,$((2 * i)),0,0,0,0" \
      "$build/bin/px4" -i "$i" -d "$build/etc" >"$work/out.log" 2>&1
  ) &
  pids+=("$!")
  echo "PX4 SITL instance $i: sysid $((i + 1)), offboard link udp 14540+$i = $((14540 + i)), log $work/out.log"
  sleep 2
done
wait
