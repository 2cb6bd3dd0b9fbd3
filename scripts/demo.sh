#!/usr/bin/env bash
# Set up, then render the bundled samples: the generic MPEG-4 head in its neutral state
# from four views, the sheet of its 84 feature points, a smile, and every frame of the
# speech sample.  Results go to out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
for view in front three-quarter left right; do
    .venv/bin/mpeg4face render --out "out/neutral_${view}.png" --view "$view" --size 512x512
done
.venv/bin/mpeg4face model --overlay out/feature_points.png
.venv/bin/mpeg4face render --fap samples/smile.fap --frame 40 --out out/smile.png
.venv/bin/mpeg4face render --fap samples/speech.fap --all-frames --out-dir out/speech --size 384x384
echo "wrote: $(ls out/*.png | tr '\n' ' ') and out/speech/frame_*.png"
