#!/usr/bin/env bash
# Development sets for fitting the hole cues' weights (jenga_vision.assignment), rendered into
# datasets/generated/dev/ (git-ignored; ~6 min on 2 cores). Their seeds (100-199) and looks
# (devlook*.toml) are apart from the evaluation sets' (make_sets.sh), which are never fitted on.
# Existing sets are kept: delete one to render it again. Usage: bash datasets/eval/make_dev_sets.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="$here/../generated/dev"
mkdir -p "$out"
cd "$out"
g() { name=$1; shift; [ -f "$name/manifest.json" ] || jenga-render dataset "$name" --no-aux --force "$@"; }
g dev-r16-640-s100 --frames 30 --seed 100 --removed 16
g dev-r21-640-s101 --frames 40 --seed 101 --removed 21
g dev-r16-1280-s102 --frames 20 --seed 102 --removed 16 --size 1280x720
g dev-r11-640-s103 --frames 40 --seed 103 --removed 11
g devlook1-r16-640-s104 --config "$here/devlook1.toml" --frames 30 --seed 104 --removed 16
g devlook2-r21-640-s105 --config "$here/devlook2.toml" --frames 30 --seed 105 --removed 21
g devlook2-r11-1280-s106 --config "$here/devlook2.toml" --frames 15 --seed 106 --removed 11 --size 1280x720
g dev-r21-640-s107 --frames 40 --seed 107 --removed 21
