#!/bin/busybox sh
# /init of the V4L2 test guest (see README.md): loads v4l2loopback, runs the scenarios, prints ONE
# line `RELUME-V4L2-RESULT {json}` on the console and powers off. Settings come from /etc/relume.env
# (written by run.sh): K (frames), PRIME, W, H, FPS, RELAY_FPS, EXCL (exclusive_caps), FULL (`available` or
# why not).
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev 2>/dev/null
mount -t tmpfs tmp /tmp
dmesg -n 1 2>/dev/null  # keep kernel messages off the console the result line goes to
. /etc/relume.env
export RUST_LOG=${RUST_LOG:-warn} NO_COLOR=1
LOG=/tmp/guest.log
say() { echo "relume-guest: $*" | tee -a $LOG >/dev/console; }

result() {
    echo "RELUME-V4L2-RESULT $1" >/dev/console
    sync
    poweroff -f
    sleep 30
}

# One JSON string from a file's last lines (quotes and backslashes escaped, newlines as \n).
jstr() { tail -n "${2:-8}" "$1" 2>/dev/null | tr -d '\033' | sed -e 's/\\/\\\\/g' -e 's/"/\\"/g' -e 's/\t/ /g' | tr -d '\r' | awk 'BEGIN{ORS="\\n"}{print}' | sed 's/^/"/;s/$/"/'; }
# A tool's one JSON line (its last stdout line that starts with `{`), or null.
jline() { l=$(grep '^{' "$1" 2>/dev/null | tail -n 1); [ -n "$l" ] && echo "$l" || echo null; }

for m in mc videodev; do
    insmod /lib/modules/$m.ko || result "{\"ok\":false,\"stage\":\"insmod $m\"}"
done
# Each scenario gets freshly loaded devices: with exclusive_caps=1, v4l2loopback 0.12.7 never
# announces the output capability again after a write()-based writer (the sink) has closed.
load_loopback() {
    rmmod v4l2loopback 2>/dev/null
    insmod /lib/modules/v4l2loopback.ko devices=2 max_buffers=8 exclusive_caps=$EXCL card_label=relume-in,relume-out \
        || result "{\"ok\":false,\"stage\":\"insmod v4l2loopback\"}"
    n=0
    while [ ! -e /dev/video1 ] && [ $n -lt 50 ]; do sleep 0.1; n=$((n + 1)); done
    [ -e /dev/video1 ] || result "{\"ok\":false,\"stage\":\"no /dev/video0 and /dev/video1 after insmod\"}"
}
load_loopback
say "v4l2loopback loaded: $(echo /dev/video*)"

# Scenario 1: v4l2_feed writes the recording into /dev/video0, v4l2_grab reads it back from the same
# device; the grabbed YUYV must be bit-exact what the sink encoded (/data/ref.yuyv, made on the host).
basic() {
    load_loopback
    rm -f /tmp/ready0
    v4l2_grab --device /dev/video0 --out /tmp/g0 --width $W --height $H --fps $FPS --buffers 4 \
        --frames $((K + PRIME)) --open-timeout 60 --first-timeout 60 --idle-timeout 5 \
        --ready-file /tmp/ready0 >/tmp/grab0.out 2>/tmp/grab0.err &
    gpid=$!
    v4l2_feed --recording /data/rec --device /dev/video0 --frames $K --prime $PRIME \
        --wait-for /tmp/ready0 --wait-timeout 60 >/tmp/feed0.out 2>/tmp/feed0.err
    frc=$?
    wait $gpid
    grc=$?
    v4l2_check exact --grab /tmp/g0 --reference /data/ref.yuyv --width $W --height $H \
        --frames $K --prime $PRIME >/tmp/check0.out 2>/tmp/check0.err
    crc=$?
    BASIC_OK=false
    [ $frc = 0 ] && [ $grc = 0 ] && [ $crc = 0 ] && BASIC_OK=true
    BASIC="{\"ok\":$BASIC_OK,\"feed\":$(jline /tmp/feed0.out),\"grab\":$(jline /tmp/grab0.out),\"check\":$(jline /tmp/check0.out)"
    [ $BASIC_OK = true ] || BASIC="$BASIC,\"rc\":[$frc,$grc,$crc],\"stderr\":$(cat /tmp/feed0.err /tmp/grab0.err /tmp/check0.err | uniq -c > /tmp/e0; jstr /tmp/e0 12)"
    BASIC="$BASIC}"
}

# Scenario 2: a pass-through camera. v4l2_feed → /dev/video0 → v4l2_relay (the capture source's
# YUYV → linear conversion, then the sink's linear → YUYV) → /dev/video1 → v4l2_grab; the grab must
# match what was fed within rounding (PSNR ≥ 40 dB per frame), every frame, in order (not
# bit-exact: f16 and the sRGB round trip move some codes by one). Each stage
# starts the one upstream of it once it streams: feed primes video0, relay relays the priming frame
# to video1, grab of video1 gets it and says ready, relay says ready, feed sends the frames.
relay() {
    load_loopback
    rm -f /tmp/ready1 /tmp/ready2
    v4l2_grab --device /dev/video1 --out /tmp/g2 --width $W --height $H --fps $FPS --buffers 4 \
        --frames $((K + PRIME)) --open-timeout 60 --first-timeout 60 --idle-timeout 5 \
        --ready-file /tmp/ready2 >/tmp/grab2.out 2>/tmp/grab2.err &
    gpid=$!
    # At RELAY_FPS (default 25): the relay converts every frame twice on an emulated CPU, and a
    # loopback reader more than two frames behind skips ahead.
    v4l2_feed --recording /data/rec --device /dev/video0 --frames $K --prime $PRIME --fps ${RELAY_FPS:-25} \
        --wait-for /tmp/ready1 --wait-timeout 60 >/tmp/feed2.out 2>/tmp/feed2.err &
    fpid=$!
    n=0
    while [ $n -lt 300 ] && [ -z "$(cat /sys/devices/virtual/video4linux/video0/format 2>/dev/null)" ]; do
        sleep 0.1; n=$((n + 1))
    done
    v4l2_relay --from /dev/video0 --to /dev/video1 --width $W --height $H --fps $FPS --buffers 4 \
        --frames $((K + PRIME)) --first-timeout 30 --idle-timeout 5 --wait-for /tmp/ready2 \
        --ready-file /tmp/ready1 >/tmp/relay2.out 2>/tmp/relay2.err
    rrc=$?
    wait $fpid
    frc=$?
    wait $gpid
    grc=$?
    v4l2_check psnr --grab /tmp/g2 --reference /data/ref.yuyv --prime $PRIME --min-db 40 \
        >/tmp/check2.out 2>/tmp/check2.err
    crc=$?
    v4l2_check exact --grab /tmp/g2 --reference /data/ref.yuyv --width $W --height $H \
        --frames $K --prime $PRIME >/tmp/exact2.out 2>/dev/null
    RELAY_OK=false
    # Every frame must come through: the PSNR check matched all K of them.
    [ $frc = 0 ] && [ $rrc = 0 ] && [ $grc = 0 ] && [ $crc = 0 ] \
        && grep -q "\"grabbed\":$K," /tmp/check2.out && RELAY_OK=true
    RELAY="{\"ok\":$RELAY_OK,\"feed\":$(jline /tmp/feed2.out),\"relay\":$(jline /tmp/relay2.out),\"grab\":$(jline /tmp/grab2.out),\"check\":$(jline /tmp/check2.out | sed -e 's/"matched_to":\[[^]]*\],//' -e 's/"psnr_db":\[[^]]*\],//'),\"bit_exact\":$(jline /tmp/exact2.out | sed -n 's/.*"bit_exact":\([0-9]*\).*/\1/p' | grep . || echo null)"
    [ $RELAY_OK = true ] || RELAY="$RELAY,\"rc\":[$frc,$rrc,$grc,$crc],\"stderr\":$(cat /tmp/feed2.err /tmp/relay2.err /tmp/grab2.err /tmp/check2.err | uniq -c > /tmp/e2; jstr /tmp/e2 12)"
    RELAY="$RELAY}"
}

# Scenario 3: v4l2_feed → /dev/video0 → `relume process live.toml` (live V4L2 source, relight,
# loopback sink) → /dev/video1 → v4l2_grab; the grab is compared with the same run done offline
# on the host from the frames as the device delivered them (/data/offline/*.png): PSNR ≥ 40 dB per
# frame, frames matched in order; and, for the record, with the run from the original recording.
# (relume is stopped with SIGINT 10 s after the feed ends, if its source has not ended it.)
full() {
    if [ "$FULL" != available ]; then
        FULL_JSON="\"not available\""
        FULL_OK=true
        return
    fi
    load_loopback
    rm -f /tmp/go1
    v4l2_grab --device /dev/video1 --out /tmp/g1 --width $W --height $H --fps $FPS --buffers 4 \
        --open-timeout 240 --first-timeout 240 --idle-timeout 15 >/tmp/grab1.out 2>/tmp/grab1.err &
    gpid=$!
    v4l2_feed --recording /data/rec --device /dev/video0 --frames $K --prime $PRIME --fps ${FULL_FPS:-$FPS} \
        --wait-for /tmp/go1 --wait-timeout 240 >/tmp/feed1.out 2>/tmp/feed1.err &
    fpid=$!
    # A reader can set its format only once the writer has primed the device: wait for the
    # driver's sysfs `format` (e.g. `YUYV:64x64@100`) before starting relume.
    n=0
    while [ $n -lt 600 ] && [ -z "$(cat /sys/devices/virtual/video4linux/video0/format 2>/dev/null)" ]; do
        sleep 0.1; n=$((n + 1))
    done
    say "video0 format: $(cat /sys/devices/virtual/video4linux/video0/format 2>/dev/null)"
    relume process /data/live.toml >/tmp/process.out 2>/tmp/process.err &
    ppid=$!
    # Start the feed once relume holds /dev/video0 open, plus a margin for it to start streaming.
    n=0
    while [ $n -lt 600 ] && kill -0 $ppid 2>/dev/null && ! ls -l /proc/$ppid/fd 2>/dev/null | grep -q video0; do
        sleep 0.1; n=$((n + 1))
    done
    sleep 2
    touch /tmp/go1
    wait $fpid
    frc=$?
    # The stream has ended: let relume drain, then ask it to stop (SIGINT: a graceful stop).
    n=0
    while [ $n -lt 100 ] && kill -0 $ppid 2>/dev/null; do sleep 0.1; n=$((n + 1)); done
    kill -INT $ppid 2>/dev/null
    # A source blocked in a dequeue sees the stop only when its timeout fires: give it that long.
    n=0
    while [ $n -lt 400 ] && kill -0 $ppid 2>/dev/null; do sleep 0.1; n=$((n + 1)); done
    kill -KILL $ppid 2>/dev/null
    wait $ppid
    prc=$?
    # relume is done: the grab ends on its idle timeout, or never opened if relume wrote nothing.
    n=0
    while [ $n -lt 300 ] && kill -0 $gpid 2>/dev/null; do sleep 0.1; n=$((n + 1)); done
    kill $gpid 2>/dev/null
    wait $gpid
    grc=$?
    v4l2_check psnr --grab /tmp/g1 --offline /data/offline --min-db 40 >/tmp/check1.out 2>/tmp/check1.err
    crc=$?
    v4l2_check psnr --grab /tmp/g1 --offline /data/offline-original --min-db 0 >/tmp/check1o.out 2>/dev/null
    ACC=$(grep -h '^frames: ' /tmp/process.err /tmp/process.out | tail -n 1)
    # Every frame relume wrote reached the reader: its summary's `N out` is the grab's count.
    OUT=$(grep -h -m1 '^steps: *[0-9]* out' /tmp/process.err /tmp/process.out | sed -e 's/^steps: *\([0-9]*\) out.*/\1/')
    GOT=$(grep -o '"frames":[0-9]*' /tmp/grab1.out | head -n 1 | cut -d: -f2)
    FULL_OK=false
    [ $frc = 0 ] && [ $prc = 0 ] && [ $grc = 0 ] && [ $crc = 0 ] && [ -n "$ACC" ] && [ -n "$OUT" ] \
        && [ "$OUT" -gt 0 ] && [ "$OUT" = "$GOT" ] && FULL_OK=true
    FULL_JSON="{\"ok\":$FULL_OK,\"accounting\":\"$ACC\",\"relume_out\":\"$OUT\",\"grabbed\":\"$GOT\",\"process_rc\":$prc,\"feed\":$(jline /tmp/feed1.out),\"grab\":$(jline /tmp/grab1.out),\"check\":$(jline /tmp/check1.out),\"vs_original_recording\":$(jline /tmp/check1o.out | sed -e 's/"matched_to":\[[^]]*\],//')"
    [ $FULL_OK = true ] || FULL_JSON="$FULL_JSON,\"rc\":[$frc,$prc,$grc,$crc],\"process_stderr\":$(jstr /tmp/process.err 12),\"stderr\":$(cat /tmp/feed1.err /tmp/grab1.err /tmp/check1.err | uniq -c > /tmp/e1; jstr /tmp/e1 12)"
    FULL_JSON="$FULL_JSON}"
}

# A loopback reader more than two frames behind the writer skips ahead (the driver's sequence
# numbers show it): on an emulated CPU a stall of 30 ms does that at 100 fps. A scenario that
# failed only that way (frames missing, sequence gaps reported, nothing corrupted) runs again, up
# to 3 times; the result says how many attempts it took.
lagged() { # $1 = scenario's JSON: only missing frames that the driver says the reader skipped
    echo "$1" | grep -q '"sequence_gaps":[1-9]' || return 1
    echo "$1" | grep -q '"mismatched":[1-9]\|"duplicated":[1-9]\|"out_of_order":[1-9]\|"short_buffers":[1-9]\|"error":"' && return 1
    echo "$1" | grep -q '"min_db":[0-3]\?[0-9]\.' && return 1
    return 0
}
T0=$(cut -d' ' -f1 /proc/uptime)
a=1; basic
while [ $BASIC_OK != true ] && [ $a -lt 3 ] && lagged "$BASIC"; do say "basic: reader lagged, again"; a=$((a + 1)); basic; done
BASIC="${BASIC%\}},\"attempts\":$a}"
T1=$(cut -d' ' -f1 /proc/uptime)
a=1; relay
while [ $RELAY_OK != true ] && [ $a -lt 3 ] && lagged "$RELAY"; do say "relay: reader lagged, again"; a=$((a + 1)); relay; done
RELAY="${RELAY%\}},\"attempts\":$a}"
T2=$(cut -d' ' -f1 /proc/uptime)
full
T3=$(cut -d' ' -f1 /proc/uptime)
OK=false
[ "$BASIC_OK" = true ] && [ "$RELAY_OK" = true ] && [ "$FULL_OK" = true ] && OK=true
result "{\"ok\":$OK,\"kernel\":\"$(uname -r)\",\"exclusive_caps\":$EXCL,\"uptime_s\":[$T0,$T1,$T2,$T3],\"basic\":$BASIC,\"relay\":$RELAY,\"full\":$FULL_JSON}"
