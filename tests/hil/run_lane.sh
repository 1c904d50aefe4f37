#!/usr/bin/env bash
# The vcan lane (`make test-vcan`): hil gateway, hil emulator, hil record and candump as
# separate processes on a real SocketCAN vcan0, judged by tests/hil/check_lane.py.
#
#   tests/hil/run_lane.sh [--mode auto|native|vm] [--probe] [--out DIR]
#
# Where it runs (--mode auto, the default):
#   native  this kernel can make a vcan interface (`ip link add type vcan` works, or vcan0
#           already exists): guest_lane.sh runs right here;
#   vm      otherwise, as root: a virtme-ng guest (Debian kernel, qemu TCG, the host's own
#           filesystem and Python) gives a real vcan0 (../shared/NOTES.md section 1);
#   skip    otherwise (not root, no vcan): prints why and exits 0 -- but under CI=true the
#           lane must run, so that is an error.
# Everything the VM needs is installed here: apt-get qemu-system-x86 kmod can-utils
# busybox-static e2fsprogs; `apt-get download` of the Debian linux-image-*-amd64 that
# linux-image-amd64 points at; virtme-ng in its own tools venv (not the project .venv).
# Downloads and the tools venv are cached in $HIL_LANE_CACHE
# (default ~/.cache/series-hybrid-hil/vcan-lane).
#
# --probe checks the harness only (boot, vcan, can-utils and python-can round trips).
# Logs go to --out DIR (default out/vcan-lane/, wiped at start) and stay there; the last
# lines name the directory. Exit status: 0 all checks passed (or skipped outside CI).
#
# Knobs (environment): HIL_LANE_MODE, HIL_LANE_OUT, HIL_LANE_CACHE, HIL_VCAN_CHANNEL
# (vcan0), HIL_LANE_STEPS (900 lock-step steps = 90 s of driving before the link flap),
# HIL_LANE_RT_S (0: seconds of the real-time phase after the lock-step one; 0 skips it. Off
# by default: its start order and the backward log timestamp are fixed (docs/VCAN.md "Real
# time in the TCG VM"), but on this loaded 2-core host qemu got 0.76 cores for its 2 vCPUs
# and the guest could not keep 10 Hz: 136 missed gateway deadlines and 134 late plant steps in
# 60 s, stale-input faults; with the host quieter (qemu 1.21 cores) 17 of 18 checks passed
# and one stall still faulted. The real-time udp_multicast lane of make test covers real time),
# HIL_LANE_RT_READY_S (300: how long each real-time process may take to start; the emulator
# waits that long for the gateway), HIL_LANE_NUMBA_DEBUG (1: numba's cache log in the
# real-time processes' output), HIL_LANE_VM_CPUS (2), HIL_LANE_VM_MEMORY (3G),
# HIL_LANE_TIMEOUT_S (guest deadline, 600; 900 with the real-time phase),
# HIL_LANE_KVM=1 (use KVM where it works; it hangs on the CI machines, so TCG by default).
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
PY=$REPO/.venv/bin/python
HIL=$REPO/.venv/bin/hil
MODE=${HIL_LANE_MODE:-auto}
OUT=${HIL_LANE_OUT:-$REPO/out/vcan-lane}
CACHE=${HIL_LANE_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/series-hybrid-hil/vcan-lane}
CH=${HIL_VCAN_CHANNEL:-vcan0}
PROBE=0
VIRTME_NG_VERSION=1.42
while (($#)); do
    case $1 in
        --mode) MODE=$2; shift 2 ;;
        --out) OUT=$2; shift 2 ;;
        --probe) PROBE=1; shift ;;
        -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) echo "error: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
case $MODE in auto|native|vm) ;; *) echo "error: --mode $MODE: expected auto, native or vm" >&2; exit 2 ;; esac

T_START=$(date +%s.%N)
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
say() { echo "vcan-lane: $*"; }
timing() { echo "$1 $2" >>"$OUT/timings.txt"; say "$1 took $2 s"; }

skip_or_fail() {
    if [[ ${CI:-} == true ]]; then
        echo "vcan-lane: error: the lane must run under CI but cannot: $1" >&2
        exit 1
    fi
    say "SKIPPED: $1"
    exit 0
}

[[ $(uname -s) == Linux ]] || skip_or_fail "needs Linux (SocketCAN), this is $(uname -s)"
[[ -x $PY ]] || { echo "vcan-lane: error: $PY missing: run 'make venv' first" >&2; exit 2; }

SUDO=()
if [[ $(id -u) != 0 ]] && command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
    SUDO=(sudo -n)
fi

native_ok() {
    command -v ip >/dev/null || return 1
    ip -details link show dev "$CH" 2>/dev/null | grep -q ' vcan ' && return 0
    "${SUDO[@]}" modprobe vcan 2>/dev/null || true
    if "${SUDO[@]}" ip link add dev hilprobe0 type vcan 2>/dev/null; then
        "${SUDO[@]}" ip link del dev hilprobe0
        return 0
    fi
    return 1
}

if [[ $MODE == auto ]]; then
    if native_ok; then MODE=native
    elif [[ $(id -u) == 0 ]]; then MODE=vm
    else skip_or_fail "this kernel cannot create vcan interfaces (no CONFIG_CAN_VCAN / not allowed) and the VM fallback needs root"
    fi
fi

if [[ -d $OUT && -n $(ls -A "$OUT") && ! -f $OUT/lane.env ]]; then
    echo "vcan-lane: error: $OUT is not empty and holds no earlier lane run; pick another --out" >&2
    exit 2
fi
rm -rf "$OUT"
mkdir -p "$OUT" "$CACHE"
OUT=$(cd "$OUT" && pwd)
say "mode $MODE; logs in $OUT"

# --- which commands exist (other parts of the project may still be missing) -------------
MISSING=()
for cmd in gateway emulator record; do
    "$HIL" "$cmd" --help >/dev/null 2>&1 || MISSING+=("hil $cmd")
done
LANE_RUN=1
REASON=""
if ((PROBE)); then
    LANE_RUN=0; REASON="--probe: harness only"
elif ((${#MISSING[@]})); then
    LANE_RUN=0; REASON="missing commands: ${MISSING[*]}"
    say "cannot run the lane processes: $REASON"
fi

# --- VM prerequisites -----------------------------------------------------------------------
install_vm_tools() {
    local t0 pkgs=() kpkg kdir
    t0=$(now)
    command -v qemu-system-x86_64 >/dev/null || pkgs+=(qemu-system-x86)
    command -v modprobe >/dev/null || pkgs+=(kmod)
    command -v candump >/dev/null || pkgs+=(can-utils)
    command -v busybox >/dev/null || pkgs+=(busybox-static)  # virtme-ng's initramfs
    command -v mkfs.ext4 >/dev/null || pkgs+=(e2fsprogs)
    if ((${#pkgs[@]})); then
        say "apt-get install ${pkgs[*]}"
        apt-get update -q >"$OUT/apt.log" 2>&1
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${pkgs[@]}" \
            >>"$OUT/apt.log" 2>&1 || { tail -20 "$OUT/apt.log"; exit 1; }
    fi
    kpkg=$(apt-cache show --no-all-versions linux-image-amd64 2>/dev/null |
           sed -n 's/^Depends: \(linux-image-[^ ,]*\).*/\1/p' | head -1)
    if [[ -z $kpkg ]]; then  # an empty apt list: refresh once
        apt-get update -q >>"$OUT/apt.log" 2>&1
        kpkg=$(apt-cache show --no-all-versions linux-image-amd64 |
               sed -n 's/^Depends: \(linux-image-[^ ,]*\).*/\1/p' | head -1)
    fi
    [[ -n $kpkg ]] || { echo "vcan-lane: error: no linux-image-amd64 in apt" >&2; exit 1; }
    kdir=$CACHE/kernel/$kpkg
    if ! compgen -G "$kdir/boot/vmlinuz-*" >/dev/null; then
        say "apt-get download $kpkg"
        rm -rf "$CACHE/kernel"; mkdir -p "$kdir"
        (cd "$CACHE/kernel" && apt-get download -q "$kpkg" >>"$OUT/apt.log" 2>&1 &&
            dpkg -x "$kpkg"_*.deb "$kdir" && rm -f "$kpkg"_*.deb) || { tail -5 "$OUT/apt.log"; exit 1; }
    fi
    VMLINUZ=$(compgen -G "$kdir/boot/vmlinuz-*" | head -1)
    if [[ ! -x $CACHE/tools/bin/vng ]] || ! grep -q "^$VIRTME_NG_VERSION\$" "$CACHE/tools/.virtme-ng" 2>/dev/null; then
        say "pip install virtme-ng==$VIRTME_NG_VERSION into $CACHE/tools"
        rm -rf "$CACHE/tools"
        python3 -m venv "$CACHE/tools"
        "$CACHE/tools/bin/python" -m pip install -q "virtme-ng==$VIRTME_NG_VERSION" >>"$OUT/apt.log" 2>&1 ||
            { tail -5 "$OUT/apt.log"; exit 1; }
        echo "$VIRTME_NG_VERSION" >"$CACHE/tools/.virtme-ng"
    fi
    timing install "$(since "$t0")"
}

# The guest reads the host's files over 9p without caching, so every Python start pays
# for thousands of file reads and for page-faulting big shared libraries over the wire.
# An ext4 image of the venv, the interpreter's stdlib and its shared libraries, attached
# read-only and bind-mounted over the same paths inside the guest, is page-cached there.
build_image() {
    local t0 stage=$CACHE/image/stage real stdlib lib
    t0=$(now)
    real=$("$PY" -c 'import os, sys; print(os.path.realpath(sys.executable))')
    stdlib=$("$PY" -c 'import sysconfig; print(sysconfig.get_path("stdlib"))')
    rm -rf "$CACHE/image"; mkdir -p "$stage/lib" "$stage/bin"
    link_tree() { cp -al "$1" "$2" 2>/dev/null || cp -a "$1" "$2"; }
    link_tree "$REPO/.venv" "$stage/venv"
    link_tree "$stdlib" "$stage/stdlib"
    rm -rf "$stage/stdlib/site-packages"; mkdir "$stage/stdlib/site-packages"  # venv does not use it
    # python-can imports its MF4 support (asammdf, which loads pandas) at `import can` when it
    # is installed: 39-49 s of every gateway and emulator start in the TCG guest (0.6 s of 2 s
    # on the host). The lane writes .log files only, so its image leaves asammdf out.
    rm -rf "$stage"/venv/lib/python3*/site-packages/asammdf "$stage"/venv/lib/python3*/site-packages/asammdf-*.dist-info
    cp -L "$real" "$stage/bin/python"
    {
        echo "venv $REPO/.venv"
        echo "stdlib $stdlib"
        echo "bin/python $real"
        ldd "$real" | awk '$2 == "=>" && $3 ~ /^\// { print $3 }' | while read -r lib; do
            cp -L "$lib" "$stage/lib/${lib##*/}"
            echo "lib/${lib##*/} $(readlink -f "$lib")"
        done
    } >"$stage/binds.txt"
    local mb; mb=$(du -sm "$stage" | cut -f1)
    truncate -s $((mb * 12 / 10 + 256))M "$CACHE/image/lane.img"
    mkfs.ext4 -q -F -O ^has_journal -E root_owner=0:0 -d "$stage" "$CACHE/image/lane.img"
    rm -rf "$stage"
    IMAGE=$CACHE/image/lane.img
    timing image "$(since "$t0")"
}

# numba compiles the EMS and plant kernels on first use; in the TCG guest that takes
# minutes. Compile them here for a generic x86-64 CPU into the cache the guest will use.
prewarm_numba() {
    local t0; t0=$(now)
    NUMBA_CACHE_DIR=$NUMBA_CACHE NUMBA_CPU_NAME=generic \
        "$PY" "$REPO/tests/hil/prewarm.py" >"$OUT/prewarm.log" 2>&1 ||
        say "numba prewarm failed (see prewarm.log); the guest will compile, slowly"
    timing prewarm "$(since "$t0")"
}

# Telemetry endpoints: the recorder listens on the lane's port, the others connect to it
# (loopback only, multicast scouting is off in the project's zenoh defaults).
ZENOH_PORT=${HIL_LANE_ZENOH_PORT:-$((20000 + RANDOM % 20000))}
zenoh_args() {
    if "$HIL" "$1" --help 2>/dev/null | grep -q -- '--connect'; then
        echo "--connect tcp/127.0.0.1:$ZENOH_PORT --listen tcp/127.0.0.1:0"
    fi
}

RT_S=${HIL_LANE_RT_S:-0}
[[ $RT_S =~ ^[0-9]+$ ]] || { echo "vcan-lane: error: HIL_LANE_RT_S=$RT_S: expected whole seconds" >&2; exit 2; }
LANE_TIMEOUT_S=${HIL_LANE_TIMEOUT_S:-$((RT_S > 0 ? 900 : 600))}
NUMBA_CACHE=$CACHE/numba-generic
mkdir -p "$NUMBA_CACHE"
if [[ $MODE == vm ]]; then
    [[ $(id -u) == 0 ]] || skip_or_fail "--mode vm needs root (apt-get, and vcan inside the guest)"
    install_vm_tools
    build_image
fi
((LANE_RUN)) && prewarm_numba

cat >"$OUT/lane.env" <<EOF
LANE_MODE=$MODE
LANE_REPO=$REPO
LANE_PY=$PY
LANE_HIL=$HIL
LANE_CHANNEL=$CH
LANE_IMAGE=$([[ $MODE == vm ]] && echo 1 || echo 0)
LANE_NUMBA_CACHE=$NUMBA_CACHE
LANE_PROBE=$PROBE
LANE_PROBE_FRAMES=2000
LANE_PREFLIGHT_FRAMES=20
LANE_RUN=$LANE_RUN
LANE_NOT_RUN_REASON="$REASON"
LANE_RIG=lane
LANE_ZENOH_PORT=$ZENOH_PORT
LANE_CYCLE=nedc
LANE_SOC_START=0.40
LANE_STEPS_A=${HIL_LANE_STEPS:-900}
LANE_STEPS_B=50
LANE_DOWN_S=3
LANE_DRIVE_TIMEOUT_S=240
LANE_DEADLINE_S=$LANE_TIMEOUT_S
LANE_RT_DURATION_S=$RT_S
LANE_RT_CYCLE=wltc
LANE_RT_READY_S=${HIL_LANE_RT_READY_S:-300}
LANE_NUMBA_DEBUG=${HIL_LANE_NUMBA_DEBUG:-0}
LANE_RECORD_ARGS=""
LANE_GATEWAY_ARGS="$(zenoh_args gateway)"
LANE_EMULATOR_ARGS="--sync-timeout-s 5 $(zenoh_args emulator)"
EOF

# --- run -------------------------------------------------------------------------------------
T_RUN=$(now)
if [[ $MODE == vm ]]; then
    KVM_FLAG=(--disable-kvm)
    [[ ${HIL_LANE_KVM:-0} == 1 ]] && KVM_FLAG=()
    say "booting the VM ($([[ ${#KVM_FLAG[@]} == 0 ]] && echo KVM || echo 'qemu TCG, no KVM')): $(basename "$VMLINUZ")"
    # The guest's exit code is not passed back: guest_lane.sh writes $OUT/status instead.
    # stdin from /dev/null: virtme-ng reads the terminal settings of stdin and crashes when
    # there is none (CI runs with stdin closed).
    # `time`: how much of the host's CPU qemu got (its vCPUs are threads of one process); a
    # guest that got well under its 2 vCPUs ran everything slower, real time included.
    TIMEFORMAT="%R %U %S"
    { time PATH=$CACHE/tools/bin:$PATH timeout --kill-after=15 $((LANE_TIMEOUT_S + 60)) \
        vng -v "${KVM_FLAG[@]}" --force-9p -r "$VMLINUZ" --append edd=off \
        --cpus "${HIL_LANE_VM_CPUS:-2}" --memory "${HIL_LANE_VM_MEMORY:-3G}" \
        --rwdir "$OUT" --rwdir "$NUMBA_CACHE" \
        --qemu-opts="-drive file=$IMAGE,if=virtio,format=raw,readonly=on -cpu Nehalem" \
        --exec "$REPO/tests/hil/guest_lane.sh $OUT" </dev/null >"$OUT/vng.log" 2>&1 || true; } 2>"$OUT/vm_time.txt"
    read -r vm_wall vm_user vm_sys <"$OUT/vm_time.txt" || true
    if [[ -n ${vm_sys:-} ]]; then
        vm_cores=$(awk -v w="$vm_wall" -v u="$vm_user" -v s="$vm_sys" 'BEGIN { printf "%.2f", (u + s) / w }')
        echo "vm_cpu_cores $vm_cores" >>"$OUT/timings.txt"
        say "qemu used $vm_cores host cores on average (the guest has ${HIL_LANE_VM_CPUS:-2} vCPUs)"
    fi
else
    "${SUDO[@]}" bash "$REPO/tests/hil/guest_lane.sh" "$OUT" || true
fi
timing run "$(since "$T_RUN")"
if [[ ! -f $OUT/status ]]; then
    echo "vcan-lane: the run left no status file; last lines of guest.log and vng.log:" >&2
    tail -15 "$OUT/guest.log" "$OUT/vng.log" 2>/dev/null >&2 || true
elif [[ $(cat "$OUT/status") != "done" ]]; then
    say "guest $(cat "$OUT/status"); see $OUT/events.log and the .log of each process"
fi

# --- judge on the host -----------------------------------------------------------------------
T_CHECK=$(now)
set +e
"$PY" "$REPO/tests/hil/check_lane.py" "$OUT"
RC=$?
set -e
timing check "$(since "$T_CHECK")"
timing total "$(since "$T_START")"
say "logs kept in $OUT"
exit $RC
