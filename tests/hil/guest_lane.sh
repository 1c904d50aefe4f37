#!/usr/bin/env bash
# The vcan lane's inside half: runs on a machine with a real SocketCAN vcan interface (the
# virtme-ng guest started by run_lane.sh, or this host when it has vcan) and only RUNS
# things; tests/hil/check_lane.py judges the files it leaves, on the host.
#
#   guest_lane.sh OUT_DIR        (parameters come from OUT_DIR/lane.env, written by run_lane.sh)
#
# Phases (each one appends "<unix time s> <event>" lines to OUT_DIR/events.log):
#   setup      modprobe vcan, create/raise the channel, size socket buffers, bring up lo
#   preflight  can-utils round trip: cansend N frames, candump must see all N
#   probe      (LANE_PROBE=1) python-can socketcan send/recv, tests/hil/bus_probe.py
#   lane       candump -L, hil record, hil gateway, hil emulator as separate processes;
#              LANE_STEPS_A lock-step steps of driving, vcan down for LANE_DOWN_S and up
#              again, LANE_STEPS_B more demand frames, SIGTERM to the gateway, then stop
#              emulator, recorder and candump (each exit code in OUT_DIR/<name>.rc)
#   real time  (LANE_RT_DURATION_S > 0) hil record and hil emulator (--await-gateway-s:
#              it holds step 0 until the gateway is heard) together, then hil gateway,
#              without --sync, for LANE_RT_DURATION_S s: rt_gateway.log, rt_emulator.log,
#              rt_run.rrd, rt_lane.json, rt_<name>_startup.json, rt_cpu.log (judged by
#              tests/hil/rt_startup.py and rt_checks.py on the host)
# The last thing written is OUT_DIR/status: "done" or "fail: <reason>". The VM does not
# return our exit code, so the host reads that file instead.
set -u
OUT=${1:?usage: guest_lane.sh OUT_DIR}
# shellcheck source=/dev/null
source "$OUT/lane.env"
exec >>"$OUT/guest.log" 2>&1

CH=$LANE_CHANNEL
T0=$(date +%s.%N)
declare -A PIDS=()
CREATED_CHANNEL=0

elapsed() { awk -v a="$T0" -v b="$1" 'BEGIN { printf "%6.1f", b - a }'; }
# event_at UNIX_S TEXT: log TEXT as having happened at UNIX_S (taken before the action, so
# the judge's phase boundaries never miss a frame); event TEXT: now
event_at() { local t=$1; shift; printf '%s %s\n' "$t" "$*" >>"$OUT/events.log"; echo "[$(elapsed "$t") s] $*"; }
event() { event_at "$(date +%s.%N)" "$@"; }

cleanup() {  # SIGTERM what is left (the recorder then closes a valid .rrd), then SIGKILL
    local name t=0
    for name in "${!PIDS[@]}"; do kill -TERM "${PIDS[$name]}" 2>/dev/null; done
    for name in "${!PIDS[@]}"; do
        while kill -0 "${PIDS[$name]}" 2>/dev/null && (( t < 100 )); do sleep 0.1; t=$((t + 1)); done
        if kill -0 "${PIDS[$name]}" 2>/dev/null; then
            kill -KILL "${PIDS[$name]}" 2>/dev/null
            echo "killed" >"$OUT/$name.rc"
            event "cleanup: killed $name"
        else
            wait "${PIDS[$name]}"; echo "$?" >"$OUT/$name.rc"
            event "cleanup: stopped $name"
        fi
    done
    PIDS=()
    [[ $CREATED_CHANNEL == 1 ]] && ip link del dev "$CH" 2>/dev/null
    if [[ -n ${WATCHDOG_PID:-} ]]; then  # the subshell first, so it cannot fire
        kill "$WATCHDOG_PID" 2>/dev/null
        [[ -f $OUT/.watchdog.pid ]] && kill "$(cat "$OUT/.watchdog.pid")" 2>/dev/null
        WATCHDOG_PID=
    fi
}

fail() {
    event "FAIL $*"
    cleanup
    echo "fail: $*" >"$OUT/status"
    sync
    exit 1
}

trap 'fail "deadline of ${LANE_DEADLINE_S} s passed (watchdog)"' USR1
# Watchdog: nothing in here may hang the VM or the CI job.
( sleep "$LANE_DEADLINE_S" & echo $! >"$OUT/.watchdog.pid"; wait; kill -USR1 $$ ) >/dev/null 2>&1 &
WATCHDOG_PID=$!

# start NAME CMD... : run CMD in the background, output in OUT/NAME.log (stderr in
# OUT/NAME.stderr when STDERR_APART=1, for candump whose stdout is the frame log)
start() {
    local name=$1; shift
    if [[ ${STDERR_APART:-0} == 1 ]]; then
        "$@" >"$OUT/$name.log" 2>"$OUT/$name.stderr" &
    else
        "$@" >"$OUT/$name.log" 2>&1 &
    fi
    PIDS[$name]=$!
    echo "${PIDS[$name]}" >"$OUT/$name.pid"
    event "start $name pid=${PIDS[$name]}: $*"
}

alive() { kill -0 "${PIDS[$1]}" 2>/dev/null; }

# stop NAME SIGNAL TIMEOUT_S : signal one process we started, wait, record its exit code
stop() {
    local name=$1 sig=$2 timeout_s=$3 pid=${PIDS[$1]} rc t=0 ts
    ts=$(date +%s.%N)
    kill -"$sig" "$pid" 2>/dev/null
    event_at "$ts" "signal $name SIG$sig"
    while kill -0 "$pid" 2>/dev/null && (( t < timeout_s * 10 )); do sleep 0.1; t=$((t + 1)); done
    if kill -0 "$pid" 2>/dev/null; then
        kill -KILL "$pid" 2>/dev/null
        wait "$pid" 2>/dev/null
        echo "killed" >"$OUT/$name.rc"
        event "exit $name: did not stop within ${timeout_s} s, killed"
    else
        wait "$pid"; rc=$?
        echo "$rc" >"$OUT/$name.rc"
        event "exit $name rc=$rc"
    fi
    unset "PIDS[$name]"
}

# wait_for TIMEOUT_S WHAT CMD... : poll CMD every 0.2 s; fail if a started process dies
wait_for() {
    local timeout_s=$1 what=$2 t=0 name; shift 2
    until "$@"; do
        for name in "${!PIDS[@]}"; do
            alive "$name" || { wait "${PIDS[$name]}"; echo "$?" >"$OUT/$name.rc";
                               fail "$name exited while waiting for $what (see $name.log)"; }
        done
        (( t >= timeout_s * 5 )) && fail "timed out after ${timeout_s} s waiting for $what"
        sleep 0.2; t=$((t + 1))
    done
    event "ready: $what"
}

# A TCP socket listening on 127.0.0.1:PORT (zenoh endpoint)
tcp_listening() {
    local hex; hex=$(printf '%04X' "$1")
    grep -q "^ *[0-9]*: 0100007F:$hex 00000000:0000 0A" /proc/net/tcp
}

# Some socket on the bus has a kernel receive filter for CAN id $1 (hex, e.g. 050), or,
# for a process without kernel filters, the number of unfiltered receivers went up.
rx_filter_for() {
    awk -v ch="$CH" -v id="$1" '$1 == ch && tolower($2) ~ "^0*" tolower(id) "$" { f = 1 }
        END { exit !f }' /proc/net/can/rcvlist_fil 2>/dev/null && return 0
    (( $(rx_all_count) > RX_ALL_BASE ))
}
rx_all_count() { awk -v ch="$CH" '$1 == ch { n++ } END { print n + 0 }' /proc/net/can/rcvlist_all 2>/dev/null || echo 0; }

frames_of() { grep -c " $1#" "$OUT/candump.log" 2>/dev/null || true; }
at_least() { (( $(frames_of "$1") >= $2 )); }

# ---------------------------------------------------------------------------------------
event "guest start: $(uname -r), mode $LANE_MODE, channel $CH"

if [[ $LANE_MODE == vm ]]; then
    # The host's Python, venv and libraries from a block-device image (page-cached, unlike
    # the 9p root), bind-mounted over their own paths; see run_lane.sh build_image.
    if [[ ${LANE_IMAGE:-0} == 1 ]]; then
        if ! { modprobe virtio_blk && modprobe ext4 && mkdir -p /run/lanefs &&
               mount -o ro /dev/vda /run/lanefs; }; then
            fail "cannot mount the lane image /dev/vda"
        fi
        while read -r src dst; do
            mount --bind "/run/lanefs/$src" "$dst" || fail "cannot bind /run/lanefs/$src over $dst"
        done </run/lanefs/binds.txt
        event "image mounted: $(cut -d" " -f2 /run/lanefs/binds.txt | tr "\n" " ")"
    fi
    ip link set lo up
    # Default socket receive buffers are ~208 kB (about 300 CAN frames); a fast sender
    # overflows them (NOTES.md section 1). Size every socket in this throwaway kernel.
    sysctl -q -w net.core.rmem_max=8388608 net.core.rmem_default=4194304
    modprobe vcan || fail "modprobe vcan failed"
fi
if ! ip link show dev "$CH" >/dev/null 2>&1; then
    ip link add dev "$CH" type vcan || fail "ip link add dev $CH type vcan failed"
    CREATED_CHANNEL=1
fi
ip link set dev "$CH" txqueuelen 1000 2>/dev/null
ip link set up dev "$CH" || fail "ip link set up $CH failed"
ip -details link show dev "$CH"
event "setup: $CH up"

# --- preflight: the kernel and can-utils, no Python -------------------------------------
# No sleeps: under TCG on a loaded host candump may take seconds to bind, or to write the
# last frames (once it saw 18 of 20). Sentinels on id 7F1 mark "listening" and "all seen".
candump -L -r 4194304 "$CH" >"$OUT/preflight.log" 2>&1 &
DUMP=$!
logged() { grep -q " $1" "$OUT/preflight.log"; }
sent_start() { cansend "$CH" 7F1#00 && logged "7F1#00"; }
wait_for 120 "candump listening on $CH" sent_start
for i in $(seq 1 "$LANE_PREFLIGHT_FRAMES"); do
    cansend "$CH" "$(printf '7F0#%016X' "$i")" || fail "cansend failed"
done
cansend "$CH" 7F1#FF || fail "cansend failed"
wait_for 120 "candump wrote the preflight frames" logged "7F1#FF"
kill -INT "$DUMP"; wait "$DUMP"
n=$(grep -c " 7F0#" "$OUT/preflight.log")
[[ $n == "$LANE_PREFLIGHT_FRAMES" ]] || fail "preflight: candump saw $n of $LANE_PREFLIGHT_FRAMES frames"
event "preflight: $n/$LANE_PREFLIGHT_FRAMES frames round-tripped through $CH"

# --- probe: python-can socketcan ----------------------------------------------------------
export PYTHONDONTWRITEBYTECODE=1 NUMBA_CACHE_DIR=$LANE_NUMBA_CACHE NUMBA_CPU_NAME=generic
if [[ $LANE_PROBE == 1 ]]; then
    "$LANE_PY" "$LANE_REPO/tests/hil/bus_probe.py" --channel "$CH" --frames "$LANE_PROBE_FRAMES" \
        --out "$OUT/bus_probe.json" >"$OUT/bus_probe.log" 2>&1 || fail "bus_probe.py failed (bus_probe.log)"
    event "probe: python-can socketcan done"
fi

if [[ $LANE_RUN == 0 ]]; then
    event "lane not run: $LANE_NOT_RUN_REASON"
    cleanup
    echo "done" >"$OUT/status"
    exit 0
fi

# --- lane ---------------------------------------------------------------------------------
ZEP="tcp/127.0.0.1:$LANE_ZENOH_PORT"
STDERR_APART=1 start candump candump -L -d -D -r 4194304 "$CH"
sleep 0.3
RX_ALL_BASE=$(rx_all_count)

# shellcheck disable=SC2086  # LANE_*_ARGS are word lists on purpose
start recorder "$LANE_HIL" record "$OUT/run.rrd" --rig "$LANE_RIG" --listen "$ZEP" \
    --flush-s 1 --progress-s 10 $LANE_RECORD_ARGS
wait_for 180 "recorder listening on $ZEP" tcp_listening "$LANE_ZENOH_PORT"

# shellcheck disable=SC2086
start gateway "$LANE_HIL" gateway --interface socketcan --channel "$CH" --sync \
    --rig "$LANE_RIG" $LANE_GATEWAY_ARGS
wait_for 180 "gateway receiving SIM_Step on $CH" rx_filter_for 050
RX_ALL_BASE=$(rx_all_count)

# shellcheck disable=SC2086
start emulator "$LANE_HIL" emulator --interface socketcan --channel "$CH" --sync \
    --cycle "$LANE_CYCLE" --soc-start "$LANE_SOC_START" \
    --rig "$LANE_RIG" $LANE_EMULATOR_ARGS
wait_for 180 "first SIM_Step frame" at_least 050 1
wait_for 180 "first EMS_ApuDemand frame" at_least 200 1
wait_for "$LANE_DRIVE_TIMEOUT_S" "$LANE_STEPS_A SIM_Step frames" at_least 050 "$LANE_STEPS_A"

ts=$(date +%s.%N)
ip link set dev "$CH" down || fail "ip link set down $CH failed"
event_at "$ts" "link_down $CH"
sleep "$LANE_DOWN_S"
ts=$(date +%s.%N)
ip link set dev "$CH" up || fail "ip link set up $CH failed"
event_at "$ts" "link_up $CH"
N_UP=$(frames_of 200)
wait_for 120 "$LANE_STEPS_B EMS_ApuDemand frames after link up" at_least 200 $((N_UP + LANE_STEPS_B))

stop gateway TERM 30  # logs "signal gateway SIGTERM" just before the kill
sleep 1
stop emulator TERM 30
stop recorder TERM 120
sleep 0.3
stop candump INT 5

# --- real-time phase: the same three processes without --sync (tests/hil/rt_checks.py) -----
# Each process keeps its own CAN log (Tx/Rx, its own clock: the telemetry's bus_time); the
# emulator stops itself after LANE_RT_DURATION_S s of real time, then the gateway and the
# recorder get SIGTERM. Judged on the host like the udp_multicast lane (check_lane.py).
# Process output goes to rtgw.log/rtemu.log/rtrec.log, copied to rt_<name>.out at the end.
await_exit() {  # await_exit NAME TIMEOUT_S: a process that stops by itself
    local name=$1 timeout_s=$2 pid=${PIDS[$1]} t=0
    while kill -0 "$pid" 2>/dev/null && (( t < timeout_s * 10 )); do sleep 0.1; t=$((t + 1)); done
    if kill -0 "$pid" 2>/dev/null; then
        kill -KILL "$pid" 2>/dev/null; wait "$pid" 2>/dev/null
        echo "killed" >"$OUT/$name.rc"; event "exit $name: still running after ${timeout_s} s, killed"
    else
        wait "$pid"; echo "$?" >"$OUT/$name.rc"; event "exit $name rc=$(cat "$OUT/$name.rc")"
    fi
    unset "PIDS[$name]"
}
# rt_hil NAME: how the real-time phase starts hil: through tests/hil/startup_probe.py, which
# times each start-up step into rt_NAME_startup.json
rt_hil() { echo "$LANE_PY $LANE_REPO/tests/hil/startup_probe.py $OUT/rt_$1_startup.json --"; }
# CPU use of the real-time processes every 2 s (clock ticks of user+system time), and load
cpu_sampler() {
    local name pid line
    while :; do
        line="$(date +%s.%N) load $(cut -d' ' -f1-3 /proc/loadavg)"
        for name in rtrec rtgw rtemu; do
            pid=$(cat "$OUT/$name.pid" 2>/dev/null)  # a subshell: PIDS is a copy from its start
            [[ -n $pid && -r /proc/$pid/stat ]] &&
                line+=" $name=$(awk '{ print $14 + $15 }' "/proc/$pid/stat" 2>/dev/null)"
        done
        echo "$line" >>"$OUT/rt_cpu.log"
        sleep 2
    done
}
if [[ ${LANE_RT_DURATION_S:-0} != 0 ]]; then
    event "real-time phase: ${LANE_RT_DURATION_S} s"
    [[ ${LANE_NUMBA_DEBUG:-0} == 1 ]] && export NUMBA_DEBUG_CACHE=1
    cpu_sampler & SAMPLER_PID=$!
    # The recorder and the emulator start together; the emulator holds its step 0 until it
    # hears the gateway (--await-gateway-s), so the gateway, started once both are ready,
    # runs alone for one tick, not for the emulator's whole start (150 s here before).
    # shellcheck disable=SC2086
    start rtrec $(rt_hil recorder) record "$OUT/rt_run.rrd" --rig "$LANE_RIG" --listen "$ZEP" \
        --flush-s 1 --quiet $LANE_RECORD_ARGS
    # shellcheck disable=SC2086
    start rtemu $(rt_hil emulator) emulator --interface socketcan --channel "$CH" \
        --cycle "$LANE_RT_CYCLE" --soc-start "$LANE_SOC_START" --duration-s "$LANE_RT_DURATION_S" \
        --await-gateway-s "$LANE_RT_READY_S" \
        --rig "$LANE_RIG" --log "$OUT/rt_emulator.log" $LANE_EMULATOR_ARGS
    wait_for "$LANE_RT_READY_S" "real-time recorder listening on $ZEP" tcp_listening "$LANE_ZENOH_PORT"
    wait_for "$LANE_RT_READY_S" "real-time emulator waiting for a gateway" \
        grep -q "emulator waiting for a gateway" "$OUT/rtemu.log"
    # shellcheck disable=SC2086
    start rtgw $(rt_hil gateway) gateway --interface socketcan --channel "$CH" --rig "$LANE_RIG" \
        --log "$OUT/rt_gateway.log" $LANE_GATEWAY_ARGS
    wait_for "$LANE_RT_READY_S" "real-time emulator stepping (it heard the gateway)" \
        grep -q "emulator running" "$OUT/rtemu.log"
    await_exit rtemu $((LANE_RT_DURATION_S + 120))
    sleep 0.5
    stop rtgw TERM 30
    sleep 1
    stop rtrec TERM 120
    rc_json() { local v; v=$(cat "$OUT/$1.rc" 2>/dev/null || echo missing); [[ $v =~ ^[0-9]+$ ]] && echo "$v" || echo "\"$v\""; }
    printf '{"where": "vcan", "interface": "socketcan", "channel": "%s", "cycle": "%s", "soc_start": %s, "duration_s": %s, "dt_s": 0.1, "rc": {"recorder": %s, "gateway": %s, "emulator": %s}}\n' \
        "$CH" "$LANE_RT_CYCLE" "$LANE_SOC_START" "$LANE_RT_DURATION_S" \
        "$(rc_json rtrec)" "$(rc_json rtgw)" "$(rc_json rtemu)" >"$OUT/rt_lane.json"
    cp "$OUT/rtgw.log" "$OUT/rt_gateway.out"; cp "$OUT/rtemu.log" "$OUT/rt_emulator.out"
    kill "$SAMPLER_PID" 2>/dev/null
    event "real-time phase done"
fi
[[ $LANE_MODE == vm ]] && dmesg >"$OUT/dmesg.log" 2>&1
cleanup
event "guest end"
echo "done" >"$OUT/status"
sync
