#!/usr/bin/env bash
# What the Slurm executor costs: the same `gaitstage run` once with the local
# executor and once as a job array on a single-node Slurm started here,
# interleaved, ROUNDS times. Its keyframes are reconstructed by a command ARA
# that takes SLEEP seconds per keyframe and then serves the keyframe from a
# SYNTHETIC run made first (so a job costs a known time and what differs is
# the executor: sbatch, scheduling, squeue polling, one `gaitstage task`
# process per array task). Prints each run's executor seconds (from
# executor.json), the medians and spreads, and the Slurm overhead per job.
#
#   tools/slurm/bench.sh [--recording FILE] [--rounds N] [--framesets N] [--stride N] [--sleep S]
#
# Needs root, Slurm (slurmctld slurmd slurm-client munge) and release binaries
# (tools/bench builds them). Without --recording it records 4 s of the
# synthetic rig with `gaitctl demo` first.
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=${GAITRIG_BIN:-target/release}   # GAITRIG_BIN=target/debug for a debug build
rounds=3; framesets=96; stride=4; sleep_s=1; recording=""
while [ $# -gt 0 ]; do
  case "$1" in
    --recording) recording="$2"; shift 2 ;;
    --rounds) rounds="$2"; shift 2 ;;
    --framesets) framesets="$2"; shift 2 ;;
    --stride) stride="$2"; shift 2 ;;
    --sleep) sleep_s="$2"; shift 2 ;;
    *) echo "bench.sh: unknown option $1" >&2; exit 2 ;;
  esac
done
work=$(mktemp -d /tmp/slbench.XXXX)
trap 'tools/slurm/cluster.sh down "$work/c" >/dev/null 2>&1 || true; rm -rf "$work"' EXIT
if [ -z "$recording" ]; then
  "$bin/gaitctl" demo --out "$work/demo" --seconds 4 --no-calibrate --stage-framesets 10 >"$work/demo.log" 2>&1 \
    || { cat "$work/demo.log" >&2; exit 1; }
  recording="$work/demo/demo.mcap"
fi
conf=$(tools/slurm/cluster.sh up "$work/c" | sed -n 's/^SLURM_CONF=//p')
[ -n "$conf" ] || { echo "bench.sh: cluster.sh up printed no SLURM_CONF" >&2; exit 1; }
workers=$(nproc)
"$bin/gaitstage" run --synthetic --recording "$recording" --out "$work/seed" --framesets "$framesets" --stride "$stride" \
  >"$work/seed.log" 2>&1 || { tail -20 "$work/seed.log" >&2; exit 1; }
cat >"$work/ara.sh" <<SH
#!/bin/sh
set -e
out="\$1"; frame="\$2"
mkdir -p "\$out"
sleep $sleep_s
f=\$(printf %06d "\$frame")
cp "$work/seed/staged/meshes/frame_\$f.obj" "\$out/mesh.obj"
(head -n1 "$work/seed/staged/keypoints.csv"; grep "^\$frame," "$work/seed/staged/keypoints.csv") > "\$out/keypoints.csv"
SH
chmod 755 "$work/ara.sh"
printf '[ara]\nkind = "command"\ncommand = ["%s", "{out}", "{frame}"]\ntimeout_s = 120\n' "$work/ara.sh" >"$work/ara.toml"
one() { # kind round -> executor seconds
  local out="$work/$1-$2"
  local extra=(--executor local --workers "$workers")
  [ "$1" = slurm ] && extra=(--executor slurm --shared-dir "$work/shared-$2" --throttle "$workers" --jobs-per-task 1 --poll-interval-s 1)
  SLURM_CONF="$conf" "$bin/gaitstage" run --recording "$recording" --out "$out" --ara-config "$work/ara.toml" \
    --framesets "$framesets" --stride "$stride" "${extra[@]}" >"$out.log" 2>&1 \
    || { echo "bench.sh: gaitstage run ($1, round $2) failed:" >&2; tail -20 "$out.log" >&2; exit 1; }
  python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["seconds"])' "$out/executor.json"
}
jobs=$(( (framesets + stride - 1) / stride ))
local_s=(); slurm_s=()
for r in $(seq 1 "$rounds"); do
  l=$(one local "$r"); s=$(one slurm "$r")
  local_s+=("$l"); slurm_s+=("$s")
  printf 'round %d: local %.2f s, slurm %.2f s (%d jobs of %s s, %d at once)\n' "$r" "$l" "$s" "$jobs" "$sleep_s" "$workers"
done
python3 - "$jobs" "${local_s[*]}" "${slurm_s[*]}" <<'PY'
import statistics as st, sys
jobs = int(sys.argv[1]); l = [float(x) for x in sys.argv[2].split()]; s = [float(x) for x in sys.argv[3].split()]
ml, ms = st.median(l), st.median(s)
print(f"local executor: median {ml:.2f} s (min {min(l):.2f}, max {max(l):.2f})")
print(f"slurm executor: median {ms:.2f} s (min {min(s):.2f}, max {max(s):.2f})")
print(f"slurm / local: {ms / ml:.1f}x; slurm overhead {(ms - ml):.2f} s per run, {(ms - ml) / jobs * 1000:.0f} ms per job ({jobs} jobs, one per array task)")
PY
