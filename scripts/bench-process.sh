#!/usr/bin/env bash
# The trade of `nerf process`: seconds per stage, images registered and pose error against
# a reference, for real photos, a real video and rendered videos with known poses; and how
# training on the processed capture compares with training on the reference poses.
#
#   scripts/bench-process.sh [PART...]     (parts: statue lego lab360 phone12mp orbit150 train; default all)
#
# TRAIN_STEPS (default 2000) sets the train part's steps, ORBIT_STEPS those of its orbit rows.
#
# Writes docs/process-benchmarks/PART.md (each with its commands, the machine, the commit and
# the date) and prints it. Needs ../shared/data (or NERF_DATA), colmap, ffmpeg, python3.
source "$(dirname "$0")/common.sh"
ensure_packages "${BUILD_PACKAGES[@]}" colmap ffmpeg
ensure_rust
bench_setup ""
mkdir -p docs/process-benchmarks
parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(statue lego lab360 phone12mp orbit150 train)

machine() {
    bench_machine
    echo "COLMAP: $(colmap -h 2>/dev/null | head -1 | sed 's/ -- .*//'); $(ffmpeg -version | head -1 | cut -d' ' -f1-3)."
}

# row NAME CAPTURE REFERENCE.json: one table row from process.json and the pose comparison.
row() {
    local name="$1" cap="$2" ref="$3"
    "$nerf" colmap2nerf --model "$cap/sparse/0" --images "$cap/images" --out "$cap/compare" --compare "$ref" > /dev/null
    python3 - "$name" "$cap/process.json" "$cap/compare/alignment.json" <<'PY'
import json, sys
name, rec, al = sys.argv[1], json.load(open(sys.argv[2])), json.load(open(sys.argv[3]))
sec = {s['stage']: s['seconds'] for s in rec['stages']}
o = rec['options']
inl = sum(1 for i in al['images'] if i['inlier'])
print(f"| {name} | {o['max_size']} px, {o['max_features']} features, {o['matcher']}"
      f" | {sec.get('images', 0):.0f} | {sec.get('features', 0):.0f} | {sec.get('matching', 0):.0f}"
      f" | {sec.get('mapping', 0):.0f} | **{sum(sec.values()):.0f}** | {rec['registered']}/{rec['given']}"
      f" | {al['median_rotation_deg']:.3f} / {al['max_rotation_deg']:.3f} | {100 * al['max_centre_fraction']:.2f} % | {inl}/{len(al['images'])} |")
PY
}

header() {
    echo "| input | settings | images s | features s | matching s | mapping s | total s (stages) | registered | rotation error median / max, deg | max centre error (of the camera radius) | inliers |"
    echo "|---|---|---|---|---|---|---|---|---|---|---|"
}

# reference MODEL IMAGES OUT: the shipped COLMAP model as transforms.json.
reference() {
    "$nerf" colmap2nerf --model "$1" --images "$2" --out "$3" > /dev/null
    echo "$3/transforms.json"
}

process() { # process OUT INPUT... [-- OPTIONS]
    local out="$1"; shift
    # BENCH_REUSE=1 keeps a capture made before (nerf process then skips its finished stages,
    # and the table shows the seconds they took when they ran).
    if [ -z "${BENCH_REUSE:-}" ] || [ ! -f "$out/process.json" ]; then rm -rf "$out"; fi
    echo "\$ nerf process $* --out CAPTURE" >&2
    "$nerf" process "$@" --out "$out" > "$out.stdout" 2>&1 || { tail -20 "$out.stdout"; exit 1; }
}

write_part() { # write_part PART TITLE (table on stdin)
    local f="docs/process-benchmarks/$1.md"
    { echo "# nerf process: $2"; echo; machine; echo; echo "Command: \`scripts/bench-process.sh $1\`"; echo; cat; } > "$f"
    cat "$f"
}

for part in "${parts[@]}"; do
    case "$part" in
    statue)
        ref=$(reference "$data/colmap_statue/sparse/0" "$data/colmap_statue/images" "$work/statue_ref")
        process "$work/statue" "$data/colmap_statue/images"
        process "$work/statue_exh8k" "$data/colmap_statue/images" --max-features 8192
        { echo "23 real photos (1000 px wide, already undistorted); reference: the shipped COLMAP model."; echo; header
          row "statue, defaults" "$work/statue" "$ref"
          row "statue, 8192 features" "$work/statue_exh8k" "$ref"; } | write_part statue "23 real photos (colmap_statue)"
        ;;
    lego)
        gt="$data/lego_colmap/gt_transforms_train.json"
        process "$work/lego" "$data/lego_colmap/images"
        process "$work/lego_2k" "$data/lego_colmap/images" --max-features 2048
        process "$work/lego_seq" "$data/lego_colmap/images" --matcher sequential
        { echo "The 100 lego training images (800x800, JPEG); reference: the ground-truth poses. COLMAP's own defaults (8192 features, exhaustive) took 7 min of extraction and 58 min of matching for 100/100 registered, median rotation error 0.113 degrees over the 99 inliers (lego_colmap/PROVENANCE.md)."; echo; header
          row "lego, defaults" "$work/lego" "$gt"
          row "lego, 2048 features" "$work/lego_2k" "$gt"
          row "lego, sequential (its names are not in shooting order)" "$work/lego_seq" "$gt"; } | write_part lego "100 lego images against the ground truth"
        ;;
    lab360)
        ref=$(reference "$data/colmap_lab360/sparse/0" "$data/colmap_lab360/images" "$work/lab360_ref")
        mkdir -p "$work/lab360_video"
        ffmpeg -v error -y -framerate 10 -i "$data/colmap_lab360/images/%d.jpg" -c:v libx264 -pix_fmt yuv420p -crf 18 "$work/lab360_video/lab.mp4"
        process "$work/lab360" "$work/lab360_video/lab.mp4" --frames 68
        # The frames are named lab_NNN after the video; the reference names them N.jpg.
        python3 - "$ref" "$work/lab360_ref/video_names.json" <<'PY'
import json, sys, os
d = json.load(open(sys.argv[1]))
for f in d['frames']:
    n = int(os.path.splitext(os.path.basename(f['file_path']))[0])
    f['file_path'] = f"images/lab_{n - 1:03d}.jpg"
json.dump(d, open(sys.argv[2], 'w'))
PY
        { echo "A real video: lab360's 68 ordered phone frames (540x960) encoded with ffmpeg (H.264, 10 fps); reference: the shipped COLMAP model."; echo; header
          row "lab360 video" "$work/lab360" "$work/lab360_ref/video_names.json"; } | write_part lab360 "a real phone video (colmap_lab360's frames)"
        ;;
    phone12mp)
        # 68 photos of 12 MP: lab360's frames enlarged to 2598x4619 (the pixels carry no more
        # detail than the 540x960 frames; the time is what a phone's photos cost).
        ref=$(reference "$data/colmap_lab360/sparse/0" "$data/colmap_lab360/images" "$work/lab360_ref")
        rm -rf "$work/photos12mp" && mkdir -p "$work/photos12mp"
        for f in "$data/colmap_lab360/images/"*.jpg; do
            ffmpeg -v error -y -i "$f" -vf scale=2598:4619:flags=lanczos -q:v 2 "$work/photos12mp/$(basename "$f")"
        done
        process "$work/phone12mp" "$work/photos12mp"
        { echo "68 photos of 12 MP (2598x4619 JPEG: lab360's frames enlarged), resized to 1600 px by nerf process; reference: the shipped COLMAP model."; echo; header
          row "68 photos, 12 MP" "$work/phone12mp" "$ref"; } | write_part phone12mp "68 photos of 12 MP"
        ;;
    orbit150)
        "$nerf" scene --out "$work/orbit_scene" --size 480 --train-views 150 --test-views 1 --textured --orbit > /dev/null
        mkdir -p "$work/orbit_video"
        ffmpeg -v error -y -framerate 10 -i "$work/orbit_scene/train/r_%03d.png" -c:v libx264 -pix_fmt yuv420p -crf 18 "$work/orbit_video/r.mp4"
        process "$work/orbit" "$work/orbit_video/r.mp4"
        { echo "A rendered video with known poses: the textured procedural scene (nerf scene --textured --orbit), 150 frames of 480x480 along one orbit, H.264; reference: the true poses."; echo; header
          row "orbit video, 150 frames" "$work/orbit" "$work/orbit_scene/transforms_train.json"; } | write_part orbit150 "150 video frames with known poses"
        ;;
    train)
        # Training on the processed capture against training on the reference poses: the
        # same images, the same held-out views (every 8th), the same steps.
        steps="${TRAIN_STEPS:-2000}"
        train() { local d="$1" r="$2"; shift 2; set -- "$d" "$r" "$@"
                  # BENCH_REUSE=1 keeps a run evaluated before with the same steps.
                  if [ "${BENCH_REUSE:-0}" = 1 ] && [ -f "$2/eval/metrics.json" ] && [ "$(cat "$2.steps" 2>/dev/null)" = "$steps" ]; then
                      python3 -c "import json,sys; print(f\"{json.load(open(sys.argv[1]))['mean_psnr']:.2f}\")" "$2/eval/metrics.json"; return; fi
                  rm -rf "$2" "$2.steps"
                  "$nerf" train --data "$1" --out "$2" --steps "$steps" "${@:3}" > "$2.log" 2>&1 || { tail "$2.log" >&2; exit 1; }
                  "$nerf" eval --run "$2" > "$2.eval.log" 2>&1 || { tail "$2.eval.log" >&2; exit 1; }
                  echo "$steps" > "$2.steps"
                  python3 -c "import json,sys; print(f\"{json.load(open(sys.argv[1]))['mean_psnr']:.2f}\")" "$2/eval/metrics.json"; }
        [ -d "$work/statue" ] || process "$work/statue" "$data/colmap_statue/images"
        [ -d "$work/lego" ] || process "$work/lego" "$data/lego_colmap/images"
        {
          echo "\`nerf train --data CAPTURE --steps $steps\` (the fast preset), then \`nerf eval --run RUN\`: mean held-out PSNR in dB over every 8th view."; echo
          echo "| capture | processed by nerf process | reference poses | difference |"; echo "|---|---|---|---|"
          a=$(train "$work/statue" "$work/run_statue"); b=$(train "$data/colmap_statue" "$work/run_statue_ref")
          echo "| statue (23 photos; reference: the shipped model) | $a | $b | $(python3 -c "print(f'{$a-$b:+.2f}')") |"
          a=$(train "$work/lego" "$work/run_lego"); b=$(train "$data/lego_colmap" "$work/run_lego_ref")
          echo "| lego_colmap (100 images; reference: the shipped COLMAP model) | $a | $b | $(python3 -c "print(f'{$a-$b:+.2f}')") |"
          if [ -d "$work/orbit" ]; then
            # Known poses: the same frames with the recovered poses (as transforms.json) and
            # with the true ones, the same loader and scene kind for both.
            "$nerf" colmap2nerf --model "$work/orbit/sparse/0" --images "$work/orbit/images" --out "$work/orbit_rec" > /dev/null
            mkdir -p "$work/orbit_gt"
            python3 - "$work/orbit_scene/transforms_train.json" "$work/orbit/images" "$work/orbit_gt/transforms.json" <<'PY'
import json, sys, os
d = json.load(open(sys.argv[1]))
have = set(os.listdir(sys.argv[2]))
frames = []
for f in d['frames']:
    name = os.path.basename(f['file_path']) + '.jpg'
    if name in have:
        frames.append({'file_path': os.path.join(sys.argv[2], name), 'transform_matrix': f['transform_matrix']})
json.dump({'camera_angle_x': d['camera_angle_x'], 'frames': frames}, open(sys.argv[3], 'w'), indent=1)
PY
            # ORBIT_STEPS: fewer steps for these two 480x480 runs (the same for both).
            steps="${ORBIT_STEPS:-$steps}"
            a=$(train "$work/orbit_rec/transforms.json" "$work/run_orbit" --scene object); b=$(train "$work/orbit_gt/transforms.json" "$work/run_orbit_gt" --scene object)
            echo "| orbit video (150 rendered frames; reference: the true poses), $steps steps | $a | $b | $(python3 -c "print(f'{$a-$b:+.2f}')") |"
          fi
        } | write_part train "training on processed captures"
        ;;
    *) echo "unknown part $part (statue lego lab360 phone12mp orbit150 train)" >&2; exit 2 ;;
    esac
done
