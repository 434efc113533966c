#!/bin/sh
# A stand-in for systemd where it is not PID 1 (the deploy test's scratch Debian root): it
# reads the installed unit file itself and runs its lines as systemd would, so the tests
# exercise the same unit the PC runs. On a real PC systemd does this; docs/deploy.md says
# what this covers and what it does not.
#
#   unit-runner.sh restart firmware-host@sim2   # stop if running, ExecStartPre, ExecStart
#   unit-runner.sh stop firmware-host@sim2      # KillSignal, TimeoutStopSec, then SIGKILL
#   unit-runner.sh status firmware-host@sim2    # exit 0 if the main process runs
#
# From [Service] it takes User, Group, every ExecStartPre (each must exit 0), ExecStart,
# KillSignal, TimeoutStopSec, LimitRTPRIO, LimitMEMLOCK and CPUAffinity, with %i replaced by
# the instance. The main process runs as User with the limits and affinity set, in its own
# session; its output goes to /var/log/unit-runner/<unit>.log. Restart=, StartLimit*,
# the sandboxing lines and the cgroup are systemd's alone and are not imitated.
set -eu

action=${1:?action: restart, stop or status}
unit=${2:?unit, e.g. firmware-host@sim2}
template=${unit%%@*}
instance=${unit#*@}
file=${UNIT_DIR:-/lib/systemd/system}/$template@.service
[ -f "$file" ] || { echo "unit-runner: no $file" >&2; exit 1; }
# UNIT_DIR and UNIT_RUNNER_STATE move the unit files and the pid and log files (tests).
run_dir=${UNIT_RUNNER_STATE:-/run/unit-runner}
log_dir=${UNIT_RUNNER_STATE:-/var/log/unit-runner}
mkdir -p "$run_dir" "$log_dir"
pid_file=$run_dir/$unit.pid

# The values of a [Service] key, one per line, %i replaced.
key() {
    sed -n '/^\[Service\]/,/^\[/p' "$file" | sed -n "s/^$1=//p" | sed "s/%i/$instance/g"
}
seconds() { echo "$1" | sed 's/s$//'; }

running() {
    [ -f "$pid_file" ] && kill -0 "$(cat "$pid_file")" 2>/dev/null
}

stop() {
    running || { rm -f "$pid_file"; return 0; }
    pid=$(cat "$pid_file")
    signal=$(key KillSignal | tail -n 1)
    timeout=$(seconds "$(key TimeoutStopSec | tail -n 1)")
    kill -s "${signal#SIG}" "$pid" 2>/dev/null || true
    waited=0
    while kill -0 "$pid" 2>/dev/null && [ "$waited" -lt "$((timeout * 10))" ]; do
        sleep 0.1
        waited=$((waited + 1))
    done
    if kill -0 "$pid" 2>/dev/null; then
        echo "unit-runner: $unit did not stop within ${timeout} s: SIGKILL" >&2
        kill -s KILL "$pid" 2>/dev/null || true
    fi
    rm -f "$pid_file"
}

as_user() {
    user=$(key User | tail -n 1)
    group=$(key Group | tail -n 1)
    if [ -n "$user" ]; then
        setpriv --reuid="$user" --regid="${group:-$user}" --init-groups --reset-env -- "$@"
    else
        "$@"
    fi
}

start() {
    key ExecStartPre | while IFS= read -r line; do
        # shellcheck disable=SC2086 # the unit's command line splits on blanks, as systemd's
        if ! as_user $line; then
            echo "unit-runner: $unit: ExecStartPre failed: $line" >&2
            exit 1
        fi
    done
    exec_start=$(key ExecStart | tail -n 1)
    rtprio=$(key LimitRTPRIO | tail -n 1)
    memlock=$(key LimitMEMLOCK | tail -n 1)
    cpus=$(key CPUAffinity | tail -n 1)
    [ "$memlock" = infinity ] && memlock=unlimited
    (
        # A limit the caller may not raise is reported; the program says what it then lacks.
        [ -z "$rtprio" ] || ulimit -r "$rtprio" || echo "unit-runner: LimitRTPRIO=$rtprio refused" >&2
        [ -z "$memlock" ] || ulimit -l "$memlock" || echo "unit-runner: LimitMEMLOCK=$memlock refused" >&2
        affinity=""
        [ -z "$cpus" ] || affinity="taskset -c $cpus"
        # shellcheck disable=SC2086 # the unit's command line splits on blanks, as systemd's
        exec setsid $affinity "$0" as-user "$unit" $exec_start
    ) >>"$log_dir/$unit.log" 2>&1 </dev/null &
    echo $! >"$pid_file"
    sleep 1
    if ! running; then
        echo "unit-runner: $unit exited at once (see $log_dir/$unit.log)" >&2
        tail -n 20 "$log_dir/$unit.log" >&2 || true
        exit 1
    fi
}

case "$action" in
    # The main process: each step execs the next, so the pid recorded is the program's.
    as-user)
        shift 2
        user=$(key User | tail -n 1)
        group=$(key Group | tail -n 1)
        [ -z "$user" ] || exec setpriv --reuid="$user" --regid="${group:-$user}" --init-groups --reset-env -- "$@"
        exec "$@"
        ;;
    restart) stop; start ;;
    stop) stop ;;
    status) running ;;
    *) echo "unit-runner: unknown action $action" >&2; exit 2 ;;
esac
