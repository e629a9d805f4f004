#!/usr/bin/env bash
# The fabric under a real systemd, and its recovery figures (issue 12).
#
#   deploy/systemd-test.sh [--bin-dir DIR] [--rounds N]        # under systemd (default)
#   deploy/systemd-test.sh up [--bin-dir DIR] [--rounds N]     # the same kills under `skyweave up`
#
# --bin-dir: the binaries (default: the debug build, as CI builds); --rounds: kill each kind
# N times (for the figures); --config: another deployment than deploy/systemd-test.toml.
#
# systemd mode boots systemd as PID 1 of private pid, mount and net namespaces on a throwaway
# overlay root (every write stays in a tmpfs; never the machine's own root), installs with
# deploy/install.sh into it, starts skyweave.target on deploy/systemd-test.toml (four
# simulated drones at 30 Hz), and checks: every unit active and data flowing end to end; each
# kind of service SIGKILLed in turn comes back (NRestarts up for that unit alone, its topic
# flowing again from a new process, the global tracks after it); a SIGSTOPped detector is
# killed by its watchdog and restarted; a restart of the detector with another model file
# swaps the model while the trackers keep their tracks; `systemctl stop skyweave.target`
# leaves no shared memory or iceoryx2 node files behind. It prints the recovery table: the
# time from the kill until the stage's data flows downstream again (`skyweave flow`).
#
# up mode runs `skyweave up` in private pid, mount and net namespaces (its own /dev/shm and
# /tmp) and measures the same kills.
#
# Exits 0 when every check passed, 1 when one failed, 77 (skipped) only where the kernel
# refuses the namespaces or the overlay. Needs root. Every wait is bounded.
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
TARGET_DIR=${CARGO_TARGET_DIR:-$REPO/target}
[[ $TARGET_DIR = /* ]] || TARGET_DIR=$REPO/$TARGET_DIR
BIN_DIR=$TARGET_DIR/debug
CONFIG=$REPO/deploy/systemd-test.toml
ORT_LIB=$TARGET_DIR/onnxruntime/lib/libonnxruntime.so
SYSTEMD=/lib/systemd/systemd
EXIT_SKIP=77
MODE=systemd
ROUNDS=1

while (($#)); do
    case $1 in
        systemd | up) MODE=$1; shift ;;
        --bin-dir) BIN_DIR=$(cd "${2:?--bin-dir needs a directory}" && pwd); shift 2 ;;
        --rounds) ROUNDS=${2:?--rounds needs a number}; shift 2 ;;
        --config) CONFIG=$(realpath "${2:?--config needs a file}"); shift 2 ;;
        -h | --help) sed -n '2,24p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "systemd-test: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
[[ $ROUNDS =~ ^[1-9][0-9]*$ ]] || { echo "systemd-test: --rounds '$ROUNDS' is not a positive number" >&2; exit 2; }
cd "$REPO"

DRONES=(0 1 2 3)
# The kills: service kind, unit (systemd), unit (skyweave up), the topic it publishes.
KILLS=(
    "ingest skyweave-ingest.service ingest drone/0/frame"
    "detector skyweave-detector.service detector drone/0/detections"
    "tracker skyweave-tracker@2.service tracker-2 drone/2/tracks"
    "localizer skyweave-localizer@1.service localizer-1 drone/1/targets"
    "guidance skyweave-guidance@3.service guidance-3 drone/3/command"
    "global-tracker skyweave-global-tracker.service global-tracker global/tracks"
)
# Every unit of skyweave.target: the six kinds above (per drone for three of them) and the
# operator console (checked active, left alone by the kills, stopped cleanly; not killed: it
# publishes only an operator's selections).
UNITS=(skyweave-ingest.service skyweave-detector.service skyweave-global-tracker.service skyweave-console.service)
for d in "${DRONES[@]}"; do
    UNITS+=("skyweave-tracker@$d.service" "skyweave-localizer@$d.service" "skyweave-guidance@$d.service")
done
# The gateway: opt-in (install.sh does not enable it), started here beside the target; it
# must boot under the unit's sandbox with no certificate directory, report, stay up through
# the kills and stop cleanly with the target (PartOf=).
UNITS+=(skyweave-gateway.service)
ALL_TOPICS=(global/tracks)
for d in "${DRONES[@]}"; do
    ALL_TOPICS+=("drone/$d/frame" "drone/$d/detections" "drone/$d/tracks" "drone/$d/targets" "drone/$d/command")
done

log() { echo "systemd-test: $*"; }
die() { echo "systemd-test: error: $*" >&2; exit 1; }
FAILED=0
FAILURES=()
# Each failure is printed where it happens and again, first line only, at the end (a CI log
# cut to its tail still names what failed).
fail() {
    echo "systemd-test: FAIL: $*" >&2
    FAILED=$((FAILED + 1))
    local all="$*"
    FAILURES+=("${all%%$'\n'*}")
}
pass() { echo "systemd-test: ok: $*"; }

# ---- what the test needs (missing tools are a set-up failure, not a skip)

((EUID == 0)) || die "needs root (namespaces, mounts, systemd); run it as root"
for t in unshare nsenter setpriv ip timeout flock mktemp; do
    command -v "$t" >/dev/null || die "'$t' not found; fix: apt-get install util-linux iproute2 coreutils"
done
for b in skyweave skyweave-ingest skyweave-detector skyweave-tracker skyweave-localizer skyweave-guidance skyweave-global-tracker skyweave-console; do
    [[ -x $BIN_DIR/$b ]] || die "no $BIN_DIR/$b; fix: cargo build --workspace --bins"
done
[[ -e $ORT_LIB ]] || die "no ONNX Runtime at $ORT_LIB; fix: cargo xtask setup"
if [[ $MODE = systemd ]]; then
    [[ -x $SYSTEMD ]] || die "no $SYSTEMD; fix: apt-get install systemd"
fi

# Can the kernel give us the namespaces (and, below, the overlay)? Only this is a skip.
if ! err=$(unshare --fork --pid --mount --net --mount-proc true 2>&1); then
    echo "systemd-test: SKIPPED: the kernel refuses private pid/mount/net namespaces: $err" >&2
    exit "$EXIT_SKIP"
fi

# One run at a time on a machine: the namespaced systemd shares the machine's cgroup tree.
# (Outside the repository and the target dir, which are bound into the namespace's root.)
TMP_BASE=${TMPDIR:-/tmp}
exec 9>"$TMP_BASE/skyweave-systemd-test.lock"
flock -w 600 9 || die "another deploy/systemd-test.sh held $TMP_BASE/skyweave-systemd-test.lock for 10 minutes"

WORK=$(mktemp -d "$TMP_BASE/skyweave-systemd-test.XXXXXX")
NS_PID=
SHELL_PID=

cleanup() {
    local rc=$?
    # PID 1 of the namespace: killing it ends every process in it, and the namespace's
    # mounts (the overlay root, its tmpfs) go with the last of them.
    if [[ -n $NS_PID ]] && kill -0 "$NS_PID" 2>/dev/null; then
        kill -KILL "$NS_PID" 2>/dev/null || true
    fi
    if [[ -n $SHELL_PID ]]; then
        timeout 10 tail --pid="$SHELL_PID" -f /dev/null 2>/dev/null || true
    fi
    rm -rf "$WORK"
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# ns CMD...: runs CMD inside the namespace (as root), bounded.
ns() { timeout 90 nsenter -t "$NS_PID" -p -m -n -r -w "$@"; }

# The time of one kill, one row per round: "kind unit ms".
ROWS=()

# ---- the namespace

# boot: starts the namespace in the background; PID 1 is systemd (systemd mode) or a shell
# that runs `skyweave up` (up mode). Sets NS_PID.
boot() {
    local root=$WORK/ns
    mkdir -p "$root"
    # The inner script: its arguments are the tmpfs mount point, the repository, the target
    # dir and the mode.
    # shellcheck disable=SC2016
    local inner='
        set -eu
        D=$1 REPO=$2 TARGET=$3 MODE=$4 SYSTEMD=$5
        mount --make-rprivate /
        mount -t tmpfs -o mode=0755 tmpfs "$D"
        if [ "$MODE" = up ]; then
            mount -t tmpfs -o mode=1777 tmpfs /dev/shm
            mount -t tmpfs -o mode=1777 tmpfs /tmp
            ip link set lo up
            exec sleep infinity
        fi
        mkdir -p "$D/upper" "$D/work" "$D/root"
        if ! mount -t overlay overlay -o "lowerdir=/,upperdir=$D/upper,workdir=$D/work" "$D/root" 2>"$D/err"; then
            echo "overlay: $(cat "$D/err")"
            exit 77
        fi
        R=$D/root
        mount -t proc proc "$R/proc"
        mount --rbind /sys "$R/sys"
        mount --rbind /dev "$R/dev"
        mount -t tmpfs -o mode=1777 tmpfs "$R/dev/shm"
        mount -t tmpfs -o mode=0755 tmpfs "$R/run"
        mount -t tmpfs -o mode=1777 tmpfs "$R/tmp"
        # The repository and the build, read-only, where install.sh is run from.
        for p in "$REPO" "$TARGET"; do
            mkdir -p "$R$p"
            mount --rbind "$p" "$R$p"
            mount -o remount,bind,ro "$R$p"
        done
        ip link set lo up
        exec chroot "$R" "$SYSTEMD" --system --unit=basic.target'
    unshare --fork --pid --mount --net --mount-proc --kill-child \
        sh -c "$inner" sh "$root" "$REPO" "$TARGET_DIR" "$MODE" "$SYSTEMD" \
        >"$WORK/boot.log" 2>&1 &
    SHELL_PID=$!
    local i
    for ((i = 0; i < 100; i++)); do
        NS_PID=$(cat "/proc/$SHELL_PID/task/$SHELL_PID/children" 2>/dev/null | awk '{ print $1 }') || true
        [[ -n $NS_PID ]] && break
        kill -0 "$SHELL_PID" 2>/dev/null || break
        sleep 0.1
    done
    [[ -n $NS_PID ]] || boot_failed
    # PID 1 is ready to be entered once it is the program it ends as (after the mounts and,
    # for systemd, the chroot): nsenter -r takes the root PID 1 has then.
    local comm=systemd
    [[ $MODE = up ]] && comm=sleep
    for ((i = 0; i < 100; i++)); do
        [[ $(cat "/proc/$NS_PID/comm" 2>/dev/null) = "$comm" ]] && break
        kill -0 "$NS_PID" 2>/dev/null || break
        sleep 0.1
    done
    [[ $(cat "/proc/$NS_PID/comm" 2>/dev/null) = "$comm" ]] || boot_failed
    [[ $MODE = up ]] && return 0
    local state rc=0
    # Until systemd has made /run/systemd/system ("offline") and opened its socket ("Failed to
    # connect"), systemctl cannot ask it: try again, bounded.
    for ((i = 0; i < 150; i++)); do
        rc=0
        state=$(ns systemctl is-system-running --wait 2>&1) || rc=$?
        [[ $state = offline || $state = *"Failed to connect"* ]] || break
        sleep 0.1
    done
    # "degraded": a unit of the host's own set failed in the namespace (udev, ...): not ours.
    [[ $state = running || $state = degraded ]] \
        || die "systemd in the namespace did not boot ($state, exit $rc): $(tail -20 "$WORK/boot.log")"
    log "systemd booted in the namespace (PID $NS_PID outside, $state)"
}

# boot_failed: the namespace's first process ended (or never became PID 1's program): a skip
# where it said the kernel refused the overlay (exit 77), else a failure.
boot_failed() {
    local rc=0
    if ! timeout 10 tail --pid="$SHELL_PID" -f /dev/null; then
        die "the namespace did not come up within 10 s: $(cat "$WORK/boot.log")"
    fi
    wait "$SHELL_PID" || rc=$?
    SHELL_PID=
    NS_PID=
    if ((rc == EXIT_SKIP)); then
        echo "systemd-test: SKIPPED: the kernel refuses the overlay root: $(cat "$WORK/boot.log")" >&2
        exit "$EXIT_SKIP"
    fi
    die "the namespace did not start (exit $rc): $(cat "$WORK/boot.log")"
}

# ---- systemd mode

# as_sw CMD...: as the skyweave user inside the namespace, in the units' working directory,
# as the services run.
as_sw() {
    local wd
    wd=$(prop skyweave-detector.service WorkingDirectory)
    ns setpriv --reuid=skyweave --regid=skyweave --init-groups -- \
        sh -c 'cd "$0" && exec "$@"' "${wd:-/}" "$@"
}
SW=/opt/skyweave/bin/skyweave
ETC_CONFIG=/etc/skyweave/skyweave.toml

prop() { ns systemctl show -p "$2" --value "$1"; }

# nrestarts: "unit=N ..." of every unit.
nrestarts() {
    local u out=()
    for u in "${UNITS[@]}"; do
        out+=("$u=$(prop "$u" NRestarts)")
    done
    echo "${out[*]}"
}

# changed_restarts BEFORE AFTER: the units whose NRestarts differ ("unit+N").
changed_restarts() {
    local -A b
    local kv
    for kv in $1; do b[${kv%=*}]=${kv#*=}; done
    for kv in $2; do
        [[ ${b[${kv%=*}]} = "${kv#*=}" ]] || echo "${kv%=*}+$((${kv#*=} - ${b[${kv%=*}]}))"
    done
}

# wait_active TIMEOUT_S: every unit active; prints the ones that are not on timeout.
wait_active() {
    local deadline=$((SECONDS + $1)) u bad state failed
    while :; do
        bad=()
        failed=0
        for u in "${UNITS[@]}"; do
            state=$(prop "$u" ActiveState)
            [[ $state = active ]] || bad+=("$u")
            # failed: given up (the start limit), no restart is coming.
            [[ $state = failed ]] && failed=1
        done
        ((${#bad[@]} == 0)) && return 0
        if ((failed || SECONDS >= deadline)); then
            echo "${bad[*]}"
            return 1
        fi
        sleep 0.3
    done
}

journal_of() { ns journalctl --no-pager -q -u "$1" -n "${2:-15}" 2>&1 | sed 's/^/    /'; }

# sd_flow TIMEOUT FLOW_ARGS... -- CMD...: `skyweave flow` as the skyweave user, whose action
# lets a root shell in the namespace run CMD (systemctl needs root) through a FIFO. Prints
# flow's lines; returns flow's status (or the action's, when it failed).
sd_flow() {
    local timeout=$1
    shift
    local args=() cmd
    while (($#)) && [[ $1 != -- ]]; do args+=("$1"); shift; done
    shift
    cmd=("$@")
    local fifo=/run/skyweave-test-go
    ns sh -c "rm -f $fifo && mkfifo -m 0622 $fifo"
    # shellcheck disable=SC2016
    ns bash -c 'exec 3<>"$1"; shift; read -r -t 120 w <&3 || exit 3; [ "$w" = go ] || exit 4; exec "$@"' \
        _ "$fifo" "${cmd[@]}" \
        >"$WORK/action.log" 2>&1 &
    local helper=$! rc=0 arc=0
    as_sw "$SW" flow --config "$ETC_CONFIG" --timeout "$timeout" "${args[@]}" -- sh -c "echo go >$fifo" \
        2>"$WORK/flow.err" | grep '^flow ' || rc=$?
    # A watch that failed before the action tells the helper not to run it.
    ((rc == 0)) || timeout 2 nsenter -t "$NS_PID" -m -r sh -c "echo skip >$fifo" || true
    if ! timeout 60 tail --pid="$helper" -f /dev/null; then
        kill "$helper" 2>/dev/null || true
    fi
    wait "$helper" || arc=$?
    if ((rc != 0)); then
        sed 's/^/    /' "$WORK/flow.err" >&2
        return "$rc"
    fi
    if ((arc != 0)); then
        echo "    action ${cmd[*]} failed (exit $arc): $(cat "$WORK/action.log")" >&2
        return "$arc"
    fi
}

# back_ms LINES TOPIC: the back_ms of TOPIC in flow's lines.
back_ms() { awk -v t="skyweave/$2" '$1 == "flow" && $2 == t && $3 ~ /^back_ms=/ { sub("back_ms=", "", $3); print $3 }' <<<"$1"; }

run_systemd() {
    boot

    # Install as an operator would, into the namespace's / (sysusers, daemon-reload).
    local out
    out=$(ns bash "$REPO/deploy/install.sh" --bin-dir "$BIN_DIR" --ort-lib "$ORT_LIB" --config "$CONFIG" 2>&1) \
        || die "install.sh failed:"$'\n'"$out"
    log "installed: $(tail -2 <<<"$out" | head -1)"
    ns getent passwd skyweave >/dev/null || die "install.sh made no skyweave user"

    ns systemctl start skyweave.target skyweave-gateway.service \
        || die "systemctl start skyweave.target skyweave-gateway.service failed"
    local bad
    if bad=$(wait_active 90); then
        pass "all ${#UNITS[@]} units active"
    else
        for u in $bad; do
            echo "  $u: $(prop "$u" ActiveState)/$(prop "$u" SubState), NRestarts $(prop "$u" NRestarts)" >&2
            journal_of "$u" 8 >&2
        done
        die "units not active (failed, or not within 90 s): $bad"
    fi

    # Data flows end to end: every topic of every drone, and the global tracks.
    local probe missing
    probe=$(as_sw "$SW" probe --config "$ETC_CONFIG" --name probe-test --for 5s --every 5s "${ALL_TOPICS[@]}" 2>&1) \
        || die "skyweave probe failed:"$'\n'"$probe"
    missing=$(sed -n '/^-- totals --$/,$p' <<<"$probe" | awk -F': ' '/^skyweave\// && $2 ~ /^0 msgs/ { print $1 }')
    if [[ -z $missing ]] && grep -q '^-- totals --$' <<<"$probe"; then
        pass "data flows on all ${#ALL_TOPICS[@]} topics: $(sed -n '/^-- totals --$/,$p' <<<"$probe" \
            | awk -F'[:,]' '/global\/tracks|drone\/0\// { printf "%s %s; ", $1, $4 }')"
    else
        fail "no data on: ${missing:-(no totals)}"$'\n'"$probe"
    fi
    local status
    status=$(as_sw "$SW" status --config "$ETC_CONFIG" 2>&1) || fail "skyweave status failed: $status"
    local n_health
    n_health=$(grep -cE '^  (ingest|detector|global-tracker|console|gateway|tracker-[0-9]+|localizer-[0-9]+|guidance-[0-9]+) +pid [0-9]+ +up' <<<"$status" || true)
    if ((n_health == ${#UNITS[@]})); then
        pass "skyweave status: ${#UNITS[@]} services with a heartbeat"
    else
        fail "skyweave status shows $n_health of ${#UNITS[@]} services with a heartbeat:"$'\n'"$status"
    fi

    local round k kind unit topic before after changed lines ms
    for ((round = 1; round <= ROUNDS; round++)); do
        for k in "${KILLS[@]}"; do
            read -r kind unit _ topic <<<"$k"
            before=$(nrestarts)
            if ! lines=$(sd_flow 30s "$topic" --ids global/tracks -- systemctl kill -s KILL "$unit"); then
                fail "$kind: no flow on $topic after systemctl kill -s KILL $unit"
                wait_active 30 >/dev/null || true
                continue
            fi
            ms=$(back_ms "$lines" "$topic")
            bad=$(wait_active 30) || fail "$kind: not active again after the kill: $bad"
            after=$(nrestarts)
            changed=$(changed_restarts "$before" "$after" | tr '\n' ' ')
            if [[ $changed = "$unit+1 " ]]; then
                pass "kill -s KILL $unit: back on $topic after $ms ms, NRestarts +1 for it alone, global tracks flowing"
                ROWS+=("$kind $unit $ms $(start_to_ready "$unit")")
            else
                fail "kill -s KILL $unit: NRestarts changed: ${changed:-none}"
            fi
        done
    done

    check_watchdog
    check_model_swap
    check_stop
}

check_watchdog() {
    local unit=skyweave-detector.service wd before after lines ms
    wd=$(prop "$unit" WatchdogUSec)
    if [[ -z $wd || $wd = 0 || $wd = infinity ]]; then
        fail "watchdog: $unit has no WatchdogSec= (WatchdogUSec=$wd): a hung detector is never noticed"
        return
    fi
    before=$(nrestarts)
    if ! lines=$(sd_flow 60s drone/0/detections -- systemctl kill -s STOP "$unit"); then
        fail "watchdog: the SIGSTOPped detector did not come back within 60 s"
        ns systemctl kill -s CONT "$unit" || true
        return
    fi
    ms=$(back_ms "$lines" drone/0/detections)
    wait_active 30 >/dev/null || fail "watchdog: not every unit active again"
    after=$(nrestarts)
    local changed
    changed=$(changed_restarts "$before" "$after" | tr '\n' ' ')
    # (The journal read whole before grep: `grep -q` would end the pipe early, and pipefail
    # would count journalctl's SIGPIPE.)
    local journal
    journal=$(ns journalctl --no-pager -q -u "$unit" --since=-90s 2>&1 || true)
    if grep -q 'Watchdog timeout' <<<"$journal" && grep -q "Failed with result 'watchdog'" <<<"$journal"; then
        if [[ $changed = "$unit+1 " ]]; then
            pass "watchdog ($wd): the SIGSTOPped detector was killed and restarted, back after $ms ms"
            ROWS+=("detector-hung $unit $ms $(start_to_ready "$unit")")
        else
            fail "watchdog: NRestarts changed: ${changed:-none}"
        fi
    else
        fail "watchdog: no 'Watchdog timeout' and result 'watchdog' in the detector's journal:"$'\n'"$(journal_of "$unit" 10)"
    fi
}

check_model_swap() {
    local unit=skyweave-detector.service models=/opt/skyweave/share/models new before after lines ms
    new=$models/person-832-swapped.onnx
    ns cp "$models/person-832.onnx" "$new" || { fail "model swap: cannot copy the model"; return; }
    ns sed -i -E "s|^model[[:space:]]*=.*|model = \"$new\"|" "$ETC_CONFIG"
    ns grep -q "^model = \"$new\"" "$ETC_CONFIG" || { fail "model swap: no model line in $ETC_CONFIG"; return; }
    before=$(nrestarts)
    local args=() d
    for d in "${DRONES[@]}"; do args+=("drone/$d/detections"); done
    for d in "${DRONES[@]}"; do args+=(--ids "drone/$d/tracks"); done
    if ! lines=$(sd_flow 60s "${args[@]}" -- systemctl restart "$unit"); then
        fail "model swap: no detections within 60 s of systemctl restart $unit"
        return
    fi
    ms=$(back_ms "$lines" drone/0/detections)
    after=$(nrestarts)
    local changed
    # A manual restart sets the detector's own counter back to 0; no other unit may restart.
    changed=$(changed_restarts "$before" "$after" | grep -v "^$unit+" | tr '\n' ' ' || true)
    if [[ -z $changed ]]; then
        pass "model swap: no other unit restarted (trackers' NRestarts unchanged)"
    else
        fail "model swap: other units restarted: $changed"
    fi
    local loaded
    loaded=$(ns journalctl --no-pager -q -u "$unit" --since=-90s 2>&1 | grep 'detector model ready' | tail -1 || true)
    if [[ $loaded = *"model=$new "* ]]; then
        pass "model swap: the detector runs $new after systemctl restart, back after $ms ms"
        ROWS+=("detector-new-model $unit $ms $(start_to_ready "$unit")")
    else
        fail "model swap: the detector's journal does not name $new:"$'\n'"$(journal_of "$unit" 10)"
    fi
    # The trackers kept their tracks: ids of the last message before are there after.
    local kept=0 none=() line
    while read -r line; do
        local k=${line##*ids_kept=}
        [[ $line = *"ids_before= "* ]] && continue
        # No tracks at all in the last message after (everyone walked out of that camera's
        # view while the detector was down): nothing to compare; a restarted tracker shows
        # in the NRestarts check above.
        [[ $line = *"ids_after= "* ]] && continue
        if ((k > 0)); then kept=$((kept + 1)); else none+=("$(awk '{ print $2 }' <<<"$line")"); fi
    done < <(grep ' watched ' <<<"$lines")
    if ((kept > 0 && ${#none[@]} == 0)); then
        pass "model swap: the trackers of all drones with tracks kept their track ids ($kept drones)"
    else
        fail "model swap: track ids not kept on ${none[*]:-every drone}:"$'\n'"$(grep ' watched ' <<<"$lines")"
    fi
    model_load
}

# start_to_ready UNIT: ms from its main process's start to READY=1 (Type=notify: the unit
# becomes active then), "-" for another type.
start_to_ready() {
    local start active
    start=$(prop "$1" ExecMainStartTimestampMonotonic)
    active=$(prop "$1" ActiveEnterTimestampMonotonic)
    if [[ $(prop "$1" Type) = notify && $start =~ ^[1-9][0-9]*$ && $active =~ ^[0-9]+$ ]] && ((active > start)); then
        echo $(((active - start) / 1000))
    else
        echo -
    fi
}

# model_load: the detector's start-to-"detector model ready" time of its latest start, from
# the journal's monotonic stamps; and its start-to-READY=1 time (Type=notify).
model_load() {
    local unit=skyweave-detector.service start ready active
    start=$(prop "$unit" ExecMainStartTimestampMonotonic)
    active=$(prop "$unit" ActiveEnterTimestampMonotonic)
    ready=$(ns journalctl --no-pager -q -u "$unit" -o json --output-fields=MESSAGE -n 200 2>/dev/null \
        | grep 'detector model ready' | tail -1 | grep -o '"__MONOTONIC_TIMESTAMP":"[0-9]*"' | grep -o '[0-9]*' || true)
    if [[ -n $start && -n $ready && $start != 0 ]]; then
        MODEL_LOAD_MS=$(((ready - start) / 1000))
        log "detector model load (start to 'detector model ready'): $MODEL_LOAD_MS ms"
    fi
    if [[ $(prop "$unit" Type) = notify && -n $active && $start != 0 ]]; then
        READY_MS=$(((active - start) / 1000))
        log "detector start to READY=1: $READY_MS ms"
    fi
}

check_stop() {
    ns systemctl stop skyweave.target || fail "systemctl stop skyweave.target failed"
    # The target's stop job ends before its services' (PartOf=, no ordering): wait for them,
    # bounded by TimeoutStopSec=.
    local u bad=() deadline=$((SECONDS + 15)) state
    for u in "${UNITS[@]}"; do
        while state=$(prop "$u" ActiveState) && [[ $state = deactivating ]] && ((SECONDS < deadline)); do
            sleep 0.2
        done
        [[ $state = inactive ]] || bad+=("$u:$state")
        # SIGTERM ends each service cleanly (exit 0), not the stop timeout's SIGKILL.
        state=$(prop "$u" Result)
        [[ $state = success ]] || bad+=("$u:Result=$state")
    done
    if ((${#bad[@]} == 0)); then
        pass "systemctl stop skyweave.target: every unit inactive, every one stopped cleanly"
    else
        fail "after stop: ${bad[*]}"
    fi
    check_left
}

# check_left: no shared memory or iceoryx2 node files left in the namespace. Allowed:
# iceoryx2's one global management segment of the domain (a node counter it opens without
# ownership, so that it persists by design: iceoryx2 src/node/global_management_segment.rs);
# no node's or service's file.
check_left() {
    local left
    left=$(ns find /dev/shm /tmp/iceoryx2 -mindepth 1 ! -type d ! -name 'iox2_*_node.*.global_mgmt' 2>/dev/null || true)
    if [[ -z $left ]]; then
        pass "nothing left in /dev/shm or /tmp/iceoryx2 (but iceoryx2's persistent global_mgmt segment)"
    else
        fail "left behind after stop:"$'\n'"$left"
    fi
}

# ---- up mode

run_up() {
    boot
    local log=/tmp/up.log
    # Bounded by the whole run, not by ns's 90 s (its timeout would stop `skyweave up`).
    timeout $((180 + 40 * ROUNDS)) nsenter -t "$NS_PID" -p -m -n -r -w \
        sh -c "cd '$REPO' && ORT_DYLIB_PATH='$ORT_LIB' exec '$BIN_DIR/skyweave' up '$CONFIG' >$log 2>&1" &
    local up=$!
    # The config's [[service]]s (no console: it is the systemd target's).
    local n_up
    n_up=$(grep -c '^\[\[service\]\]' "$CONFIG")
    disown "$up"
    local deadline=$((SECONDS + 90)) ready=0
    while ((SECONDS < deadline)); do
        ready=$(ns grep -c 'ready after' "$log" 2>/dev/null || true)
        ((ready >= $n_up)) && break
        kill -0 "$up" 2>/dev/null || die "skyweave up ended: $(ns cat $log)"
        sleep 0.5
    done
    ((ready >= $n_up)) || die "skyweave up: $ready of $n_up ready after 90 s: $(ns tail -20 $log)"
    pass "skyweave up: $n_up services ready"
    local round k kind name topic pid lines ms start
    for ((round = 1; round <= ROUNDS; round++)); do
        start=$SECONDS
        for k in "${KILLS[@]}"; do
            read -r kind _ name topic <<<"$k"
            pid=$(up_pid "$name") || { fail "$kind: no process for $name"; continue; }
            if lines=$(ns "$BIN_DIR/skyweave" flow --config "$CONFIG" --timeout 30s "$topic" --ids global/tracks \
                -- kill -KILL "$pid" 2>"$WORK/flow.err" | grep '^flow '); then
                ms=$(back_ms "$lines" "$topic")
                local ready
                ready=$(ns grep -h "ready after .* unit=$name\$" "$log" | tail -1 \
                    | sed -E 's/.*ready after ([0-9]+) ms.*/\1/' || true)
                pass "kill -KILL $name (pid $pid): back on $topic after $ms ms (start to ready ${ready:--} ms)"
                ROWS+=("$kind $name $ms ${ready:--}")
            else
                fail "$kind: no flow on $topic after kill -KILL $name: $(cat "$WORK/flow.err")"
            fi
        done
        # `skyweave up` doubles a unit's restart delay unless it ran 10 s since its last start.
        if ((round < ROUNDS && start + 11 > SECONDS)); then
            sleep $((start + 11 - SECONDS))
        fi
    done
    # A SIGSTOPped detector is killed by up's watchdog (no WATCHDOG=1 for watchdog_sec).
    pid=$(up_pid detector) || fail "no process for the detector"
    if [[ -n $pid ]] && lines=$(ns "$BIN_DIR/skyweave" flow --config "$CONFIG" --timeout 60s drone/0/detections \
        -- kill -STOP "$pid" 2>"$WORK/flow.err" | grep '^flow '); then
        ms=$(back_ms "$lines" drone/0/detections)
        if ns grep -q "watchdog: no WATCHDOG=1 .* unit=detector" "$log"; then
            pass "up's watchdog killed the SIGSTOPped detector (pid $pid), back after $ms ms"
            ROWS+=("detector-hung detector $ms $(ns grep -h 'ready after .* unit=detector$' "$log" | tail -1 \
                | sed -E 's/.*ready after ([0-9]+) ms.*/\1/')")
        else
            fail "detector back after SIGSTOP, but no watchdog line in up's log"
        fi
    else
        fail "the SIGSTOPped detector did not come back within 60 s: $(cat "$WORK/flow.err")"
    fi

    # The detector's start-to-READY=1 (its model load and ports) at its latest start.
    READY_MS=$(ns grep -h 'ready after' "$log" | grep 'unit=detector' | tail -1 \
        | sed -E 's/.*ready after ([0-9]+) ms.*/\1/' || true)

    # SIGTERM to `skyweave up` stops every service cleanly and leaves nothing behind.
    local sup
    sup=$(ns pgrep -xf "$BIN_DIR/skyweave up $CONFIG") || die "skyweave up is not running:"$'\n'"$(ns tail -25 "$log")"
    ns kill -TERM "$sup"
    timeout 30 tail --pid="$up" -f /dev/null || fail "skyweave up still running 30 s after SIGTERM"
    local stopped
    stopped=$(ns grep -c 'stopped unit=.* exit=Code(0)' "$log" || true)
    if ((stopped == $n_up)); then
        pass "skyweave up stopped on SIGTERM: $n_up services exited 0"
    else
        fail "skyweave up stopped $stopped of $n_up services with exit 0:"$'\n'"$(ns tail -20 "$log")"
    fi
    check_left
}

# up_pid NAME: the pid of `skyweave up`'s unit NAME, from its command line.
up_pid() {
    local args
    case $1 in
        ingest | detector | global-tracker) args="--config $CONFIG" ;;
        *) args="--config $CONFIG --drone ${1##*-}" ;;
    esac
    # (Any directory: `skyweave up` runs the programs beside its own resolved binary.)
    local prog=skyweave-${1%-[0-9]*}
    ns pgrep -xf "[^ ]*/$prog $args"
}

# ---- the table

print_table() {
    local title=$1
    echo
    echo "recovery, $title: kill -> the stage's data flowing downstream again (skyweave flow),"
    echo "and in brackets the restarted process's start to READY=1, ms, each round"
    printf '  %-20s %-32s %s\n' kind unit "kill to flow [start to ready]"
    local kind seen=() r
    for r in "${ROWS[@]}"; do
        kind=${r%% *}
        [[ " ${seen[*]} " = *" $kind "* ]] && continue
        seen+=("$kind")
        printf '  %-20s %-32s %s\n' "$kind" "$(awk '{ print $2 }' <<<"$r")" \
            "$(printf '%s\n' "${ROWS[@]}" | awk -v k="$kind" '$1 == k { printf "%s [%s]  ", $3, $4 }')"
    done
    if [[ -n $MODEL_LOAD_MS ]]; then
        echo "  detector model load (process start to 'detector model ready'): $MODEL_LOAD_MS ms"
    fi
    if [[ -n $READY_MS ]]; then
        echo "  detector process start to READY=1: $READY_MS ms"
    fi
    echo "  binaries: $BIN_DIR; machine: $(nproc) cores"
}

MODEL_LOAD_MS=
READY_MS=
case $MODE in
    systemd) run_systemd; print_table "under systemd" ;;
    up) run_up; print_table "under skyweave up" ;;
esac
if ((FAILED)); then
    echo "systemd-test: $FAILED check(s) FAILED:" >&2
    printf '  %s\n' "${FAILURES[@]}" >&2
    exit 1
fi
echo "systemd-test: all checks passed"
