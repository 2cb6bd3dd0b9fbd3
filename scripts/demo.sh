#!/usr/bin/env bash
# Set up, then render the bundled sample: the generic MPEG-4 head in its neutral state,
# from four views, and the sheet of its 84 feature points.  Results go to out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
for view in front three-quarter left right; do
    .venv/bin/mpeg4face render --out "out/neutral_${view}.png" --view "$view" --size 512x512
done
.venv/bin/mpeg4face model --overlay out/feature_points.png
echo "wrote: $(ls out/*.png | tr '\n' ' ')"
