#!/usr/bin/env bash
# Before/after images of lighting edits on the default simulated subject (the head on the 253-LED
# stage) under the shared studio EM: unedited | L9 x3 | L9 widened 0.8 | L9 narrowed (exponent 8).
# Writes docs/edits-before-after.png (needs ffmpeg for the side-by-side).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q
R=target/release/relume
T=$(mktemp -d)
$R simulate --scene head --stage ls253 --conditions 9+11 --out "$T/photos"
E=tests/data/envmaps/valid/studio.exr
i=0
for edit in "light=L9:scale=1" "light=L9:scale=3" "light=L9:widen=0.8" "light=L9:exponent=8"; do
  $R relight --photos "$T/photos" --env $E --edit "$edit" --out "$T/$i.exr" --png "$T/$i.png" --exposure=1
  i=$((i+1))
done
ffmpeg -v error -y -i "$T/0.png" -i "$T/1.png" -i "$T/2.png" -i "$T/3.png" -filter_complex hstack=inputs=4 docs/edits-before-after.png
echo "wrote docs/edits-before-after.png"
