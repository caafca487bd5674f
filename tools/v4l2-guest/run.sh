#!/usr/bin/env bash
# End-to-end V4L2 test through a real driver: boots a Debian kernel under qemu (TCG) with
# v4l2loopback, feeds a recording into /dev/video0 with the project's loopback sink, grabs it back
# with the project's capture source, and checks it bit-exact; then (when `relume process` takes a
# live V4L2 source) relights live from /dev/video0 to /dev/video1 and compares with the offline run.
# See README.md beside this file.
#
# Exit status: 0 = passed; 1 = the guest ran and a check failed (or the project's own build
# failed); 2 = the guest could not be set up (printed as `V4L2 GUEST TEST COULD NOT RUN: <why>`: a
# package missing from apt, no qemu, the kernel did not boot). CI installs what the test needs,
# so a test that could not run fails the CI run too.
#
# Environment: V4L2_GUEST_TIMEOUT (s, whole boot, default 300), V4L2_GUEST_FRAMES (default 210),
# V4L2_GUEST_PHASE (the live run's demux.phase, default tracking), V4L2_GUEST_EXCLUSIVE_CAPS (0|1, default 0), V4L2_GUEST_RELAY_FPS (pass-through scenario, default 25),
# V4L2_GUEST_FULL_FPS (the rate the full scenario is fed at, default the capture's 100), V4L2_GUEST_WORK (work dir, default
# target/v4l2-guest), V4L2_GUEST_RELUME (a relume binary built with --features v4l2 to use instead
# of building one), V4L2_GUEST_KERNEL (e.g. 6.1.0-58-amd64; default: what linux-headers-amd64
# depends on).
set -uo pipefail
cd "$(dirname "$0")/../.."
ROOT=$PWD
T_START=$(date +%s)
export DEBIAN_FRONTEND=noninteractive
SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
WORK=${V4L2_GUEST_WORK:-$ROOT/target/v4l2-guest}
TIMEOUT=${V4L2_GUEST_TIMEOUT:-300}
K=${V4L2_GUEST_FRAMES:-210}
EXCL=${V4L2_GUEST_EXCLUSIVE_CAPS:-0}
W=64; H=64; FPS=100; PRIME=1
mkdir -p "$ROOT/target"  # logs go there before cargo has made it (a fresh clone)
# The demuxer's phase lock for the unlabelled live stream. `tracking` never locks on this 9+11
# capture (offline from the recording too: 210 frames rejected, 0 steps); `signature` does.
PHASE=${V4L2_GUEST_PHASE:-tracking}

skip() {
    echo
    echo "################################################################"
    echo "V4L2 GUEST TEST COULD NOT RUN: $*"
    echo "################################################################"
    exit 2
}
fail() {
    echo
    echo "################################################################"
    echo "V4L2 GUEST TEST FAILED: $*"
    echo "################################################################"
    exit 1
}
step() { echo "== v4l2-guest [$(( $(date +%s) - T_START ))s]: $*"; }

# --- 1. packages -------------------------------------------------------------------------------
step "apt"
command -v apt-get >/dev/null || skip "no apt-get on this machine"
$SUDO apt-get update -qq || skip "apt-get update failed"
if [ -n "${V4L2_GUEST_KERNEL:-}" ]; then
    KVER=$V4L2_GUEST_KERNEL
else
    KVER=$(apt-cache depends linux-headers-amd64 2>/dev/null | sed -n 's/^ *Depends: linux-headers-\(.*-amd64\)$/\1/p' | head -n 1)
    [ -n "$KVER" ] || skip "apt offers no linux-headers-amd64 to resolve the kernel version"
fi
PKGS="qemu-system-x86 busybox-static v4l2loopback-dkms linux-image-$KVER-unsigned linux-headers-$KVER libclang-dev clang cpio"
for p in $PKGS; do
    apt-cache show "$p" >/dev/null 2>&1 || skip "package $p is not offered by apt"
done
$SUDO apt-get install -y -qq --no-install-recommends $PKGS >"$ROOT/target/v4l2-guest-apt.log" 2>&1 \
    || { tail -20 "$ROOT/target/v4l2-guest-apt.log"; skip "apt-get install failed (see above)"; }
command -v qemu-system-x86_64 >/dev/null || skip "qemu-system-x86_64 not installed"
KERNEL=/boot/vmlinuz-$KVER
[ -r "$KERNEL" ] || skip "$KERNEL missing after installing linux-image-$KVER-unsigned"
MODDIR=/lib/modules/$KVER
find_ko() { find "$MODDIR" -name "$1.ko" -o -name "$1.ko.xz" -o -name "$1.ko.zst" 2>/dev/null | head -n 1; }
if [ -z "$(find_ko v4l2loopback)" ]; then
    step "dkms build of v4l2loopback for $KVER"
    $SUDO dkms autoinstall -k "$KVER" >"$ROOT/target/v4l2-guest-dkms.log" 2>&1 || true
fi
LOOP_KO=$(find_ko v4l2loopback)
[ -n "$LOOP_KO" ] || { tail -20 "$ROOT/target/v4l2-guest-dkms.log" 2>/dev/null; skip "dkms did not build v4l2loopback for $KVER"; }

# --- 2. the project's binaries -----------------------------------------------------------------
step "cargo build (examples, relume) with --features v4l2"
cargo build --release --features v4l2 -p relume-pipeline --examples || fail "cargo build of the V4L2 examples failed"
BIN=${CARGO_TARGET_DIR:-$ROOT/target}/release
EX=$BIN/examples
RELUME=${V4L2_GUEST_RELUME:-}
if [ -z "$RELUME" ]; then
    cargo build --release --features v4l2 || fail "cargo build of relume --features v4l2 failed"
    RELUME=$BIN/relume
fi

# --- 3. data made on the host ------------------------------------------------------------------
step "recording, reference, offline run"
rm -rf "$WORK"; mkdir -p "$WORK/data"
sed -e "s/^width = .*/width = $W/" -e "s/^height = .*/height = $H/" configs/scenes/head.toml >"$WORK/head-$W.toml"
"$RELUME" capture --scene "$WORK/head-$W.toml" --stage ls253 --conditions 9+11 --frames "$K" \
    --fps "$FPS" --tracking-period 21 --no-exr --out "$WORK/data/rec" >"$WORK/capture.log" 2>&1 \
    || { tail "$WORK/capture.log"; fail "relume capture failed"; }
# The YUYV bytes the loopback sink sends for each frame: what the grab must get back.
# And those bytes as the capture source decodes them: the frames a live run reading the device
# gets (8-bit, chroma shared by pixel pairs), recorded for the offline run to start from.
"$EX/v4l2_feed" --recording "$WORK/data/rec" --encode-only --frames "$K" --reference "$WORK/data/ref.yuyv" \
    --decoded-recording "$WORK/decoded" >/dev/null || fail "v4l2_feed --encode-only failed"

# The live run (the planned [source] device syntax) and, from the recording, the same run offline.
live_toml() { # $1 = device, $2 = sink
    cat <<EOF
[source]
device = "$1"
pixel_format = "YUYV"
width = $W
height = $H
fps = $FPS
buffers = 4
tracking_period = 21
frames = $K
timeout_s = 30
[basis]
stage = "ls253"
conditions = "9+11"
[demux]
mode = "block"
phase = "$PHASE"
# v4l2loopback stamps a frame when it is written: only the driver's sequence reveals a lost frame.
gaps = "index"
# The paper's fit: the joint fit (the default) calibrates a camera on its first step, which on the
# guest's emulated CPU stalls the live run for seconds (and the offline reference would calibrate
# on other photographs); this test checks the V4L2 path, not the fit.
[fit]
method = "paper"
[output]
sink = "$2"
mode = "live"
EOF
}
live_toml /dev/video0 v4l2:/dev/video1 >"$WORK/data/live.toml"
live_toml /dev/relume-probe-video "png:$WORK/probe" >"$WORK/probe.toml"
timeout 60 "$RELUME" process "$WORK/probe.toml" >"$WORK/probe.log" 2>&1
if grep -q "relume-probe-video" "$WORK/probe.log"; then
    FULL=available
    # The same run offline, from the recording as the device delivered it (the gate, PSNR >= 40 dB)
    # and from the original linear recording (reported: 8-bit YUYV input costs ~40 dB by itself).
    for which in decoded original; do
    if [ $which = decoded ]; then src=$WORK/decoded; out=$WORK/data/offline; else src=$WORK/data/rec; out=$WORK/data/offline-original; fi
    cat >"$WORK/offline.toml" <<EOF
[source]
recording = "$src"
strip_labels = true
[basis]
stage = "ls253"
conditions = "9+11"
[demux]
mode = "block"
phase = "$PHASE"
[fit]
method = "paper"
[output]
sink = "png:$out"
mode = "offline"
EOF
    "$RELUME" process "$WORK/offline.toml" >"$WORK/offline-$which.log" 2>&1 \
        || { tail "$WORK/offline-$which.log"; fail "the offline reference run ($which) failed"; }
    done
else
    FULL="not available: $( (grep -m1 'unknown field' "$WORK/probe.log" || grep -m1 -i 'error' "$WORK/probe.log") | tr -d '"`' | cut -c1-200)"
fi
step "full scenario: $FULL"

# --- 4. initramfs --------------------------------------------------------------------------------
step "initramfs"
R=$WORK/root
mkdir -p "$R"/{bin,lib/modules,etc,proc,sys,dev,tmp,data}
cp /bin/busybox "$R/bin/busybox"
file "$R/bin/busybox" 2>/dev/null | grep -q dynamic && skip "/bin/busybox is not static (busybox-static missing?)"
for m in "$(find_ko mc)" "$(find_ko videodev)" "$LOOP_KO"; do
    [ -n "$m" ] || skip "a media module is missing from $MODDIR"
    b=$(basename "$m")
    case "$b" in
        *.xz) xz -dc "$m" >"$R/lib/modules/${b%.xz}" ;;
        *.zst) zstd -dcq "$m" >"$R/lib/modules/${b%.zst}" ;;
        *) cp "$m" "$R/lib/modules/$b" ;;
    esac
done
# mc and videodev are all v4l2loopback needs here; check modules.dep says so.
deps=$(grep "v4l2loopback.ko" "$MODDIR/modules.dep" | cut -d: -f2)
for d in $deps; do
    case "$(basename "$d")" in mc.ko*|videodev.ko*) ;; *) fail "v4l2loopback depends on $d, which the guest does not load" ;; esac
done
for b in "$EX/v4l2_feed" "$EX/v4l2_grab" "$EX/v4l2_relay" "$EX/v4l2_check" "$RELUME"; do
    n=$(basename "$b"); [ "$b" = "$RELUME" ] && n=relume
    strip -o "$R/bin/$n" "$b" || cp "$b" "$R/bin/$n"
    ldd "$b" | grep -o '/[^ ]*' | while read -r lib; do
        mkdir -p "$R$(dirname "$lib")"; cp -L "$lib" "$R$lib"
    done
done
[ -e "$R/lib64" ] || ln -s lib "$R/lib64" 2>/dev/null || true
cp -a "$WORK/data/." "$R/data/"
cp tools/v4l2-guest/guest-init.sh "$R/init"; chmod +x "$R/init"
cat >"$R/etc/relume.env" <<EOF
K=$K
PRIME=$PRIME
W=$W
H=$H
FPS=$FPS
EXCL=$EXCL
RELAY_FPS=${V4L2_GUEST_RELAY_FPS:-25}
FULL_FPS=${V4L2_GUEST_FULL_FPS:-$FPS}
FULL="$FULL"
EOF
(cd "$R" && find . | cpio -o -H newc --quiet | gzip -1) >"$WORK/initrd.gz" || fail "cpio failed"
step "initramfs $(du -h "$WORK/initrd.gz" | cut -f1)"

# --- 5. boot --------------------------------------------------------------------------------------
step "boot $KERNEL under qemu (TCG, timeout ${TIMEOUT}s)"
T_BOOT=$(date +%s)
timeout "$TIMEOUT" qemu-system-x86_64 -accel tcg -m 1024M -smp 2 -kernel "$KERNEL" -initrd "$WORK/initrd.gz" \
    -append "console=ttyS0 rdinit=/init panic=-1" -nographic -no-reboot \
    </dev/null >"$WORK/console.log" 2>&1
QRC=$?
T_END=$(date +%s)
step "qemu exited $QRC after $((T_END - T_BOOT))s"
LINE=$(grep -a -m1 '^RELUME-V4L2-RESULT ' "$WORK/console.log" | tr -d '\r')
if [ -z "$LINE" ]; then
    tail -40 "$WORK/console.log"
    if ! grep -aq "Linux version\|Run /init\|relume-guest:" "$WORK/console.log"; then
        skip "the guest kernel did not boot under qemu (qemu exit $QRC; see $WORK/console.log)"
    fi
    fail "the guest gave no result line within ${TIMEOUT}s (qemu exit $QRC; see $WORK/console.log)"
fi
echo "$LINE"
echo "$LINE" >"$WORK/result.line"
JSON=${LINE#RELUME-V4L2-RESULT }
case "$JSON" in *'"full":"not available"'*)
    echo
    echo "################################################################"
    echo "V4L2 GUEST FULL SCENARIO NOT AVAILABLE: relume process has no live V4L2 [source] device yet"
    echo "  ($FULL)"
    echo "################################################################" ;;
esac
step "total $((T_END - T_START))s (boot and guest $((T_END - T_BOOT))s)"
case "$JSON" in
    '{"ok":true,'*) echo "V4L2 GUEST TEST PASSED" ;;
    *) fail "the guest reported a failure (result line above; console log $WORK/console.log)" ;;
esac
