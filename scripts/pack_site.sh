#!/bin/bash
# Wheels for a machine that cannot reach a package index, in parts small enough to send one at a time.
#
#   bash scripts/pack_site.sh DIR 54M WHEEL...   # writes DIR/part-aa, DIR/part-ab, ... (xz of the unpacked wheels)
#   # on the other machine, once every part is there (in any folder):
#   cat part-* | xz -d | tar -C /some/site -xf - && export PYTHONPATH=/some/site
#
# PACK_EXCLUDE="PATTERN ..." leaves out what a run never imports (tar --exclude patterns, relative to the
# site): PACK_EXCLUDE="./mujoco/experimental ./warp/tests ./warp/examples" takes MuJoCo Warp's stack from
# three parts of 54 MB to two of about 58 MB.
#
# Wheels are zip files whose members are already deflated; unpacked and compressed together with xz they
# take about a third less (warp-lang 1.18.0, mujoco 3.17.0, mujoco-mjx 3.17.0, pyarrow and the small
# dependencies: 256 MB of wheels, 164 MB as parts). Download wheels for the other machine's Python and
# platform with `pip download --no-deps --only-binary=:all: --python-version 3.12 --platform ...`.
set -euo pipefail
out=$1 size=$2
shift 2
site=$(mktemp -d)
trap 'rm -rf "$site"' EXIT
for wheel in "$@"; do
  unzip -o -q "$wheel" -d "$site"
done
mkdir -p "$out"
excludes=()
for pattern in ${PACK_EXCLUDE:-}; do
  excludes+=("--exclude=$pattern")
done
tar -C "$site" "${excludes[@]}" -cf - . | xz -9 -T0 | split -b "$size" - "$out/part-"
ls -l "$out"/part-*
