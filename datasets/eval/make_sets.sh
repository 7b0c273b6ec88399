#!/usr/bin/env bash
# Issue 3's 18 evaluation sets, rendered into datasets/generated/eval/ (git-ignored; ~10 min on
# 2 cores, ~600 MB). The unseen-*.toml looks lie outside the default appearance randomization.
# Existing sets are kept: delete one to render it again. Usage: bash datasets/eval/make_sets.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="$here/../generated/eval"
mkdir -p "$out"
cd "$out"
g() { name=$1; shift; [ -f "$name/manifest.json" ] || jenga-render dataset "$name" --no-aux --force "$@"; }
g eval-r11-640-s1 --frames 40 --seed 1 --removed 11
g eval-r21-640-s2 --frames 40 --seed 2 --removed 21
g eval-r16-640-s3 --frames 40 --seed 3 --removed 16
g eval-occ-640-s11 --occluder --frames 30 --seed 11 --removed 11
g eval-occ-640-s12 --occluder --frames 30 --seed 12 --removed 21
g eval-occ-640-s13 --occluder --frames 30 --seed 13 --removed 16
g eval-occ-640-s14 --occluder --frames 30 --seed 14 --removed 21
g eval-r11-1280-s4 --frames 40 --seed 4 --removed 11 --size 1280x720
g eval-r21-1280-s5 --frames 40 --seed 5 --removed 21 --size 1280x720
g eval-occ-1280-s17 --occluder --frames 30 --seed 17 --removed 16 --size 1280x720
g eval-occ-1280-s18 --occluder --frames 30 --seed 18 --removed 11 --size 1280x720
g unseen-a-r21-640-s6 --config "$here/unseen-a.toml" --frames 40 --seed 6 --removed 21
g unseen-b-r11-640-s7 --config "$here/unseen-b.toml" --frames 40 --seed 7 --removed 11
g unseen-c-r16-640-s10 --config "$here/unseen-c.toml" --frames 40 --seed 10 --removed 16
g unseen-a-r16-1280-s8 --config "$here/unseen-a.toml" --frames 20 --seed 8 --removed 16 --size 1280x720
g unseen-b-r21-1280-s9 --config "$here/unseen-b.toml" --frames 20 --seed 9 --removed 21 --size 1280x720
g unseen-a-occ-640-s20 --config "$here/unseen-a.toml" --occluder --frames 30 --seed 20 --removed 16
g unseen-b-occ-640-s21 --config "$here/unseen-b.toml" --occluder --frames 30 --seed 21 --removed 11
