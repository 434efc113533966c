#!/usr/bin/env bash
# Deploys the on-board program to one simulator's PC, and rolls back on any failure
# (docs/deploy.md):
#
#   scripts/deploy.sh sim2              # build, copy, install, check, restart, wait for HEARTBEAT
#   scripts/deploy.sh --dry-run sim2    # print every step, do nothing
#
# Steps: 1 build the package (scripts/package.sh); 2 keep the PC's current package, configs
# and profile for a rollback; 3 copy the package, configs and profile over ssh; 4 install
# (dpkg -i --force-confold, then the configs and profile); 5 check-config there, as the
# service user; 6 restart the unit; 7 wait for the simulator's HEARTBEAT through the ground
# link (groundctl status); 8 keep the new package as the one to roll back to next time.
# If 4..7 fail: reinstall the previous package, restore the previous configs and profile,
# restart, wait for the HEARTBEAT again, and say so.
#
# Options:
#   --dry-run          print every step and command without running them
#   --ssh USER@HOST    the PC (default: $DEPLOY_SSH, else root@<simulator>)
#   --port N           its ssh port (default: $DEPLOY_SSH_PORT, else 22)
#   --identity FILE    the ssh key (default: $DEPLOY_SSH_IDENTITY, else ssh's own)
#   --deb FILE         install this package instead of building one
#   --configs DIR      the configuration set (default: configs/): rig.toml, gains.toml and
#                      onboard/<simulator>.toml
#   --keep-gains       leave the PC's gains.toml (saved gains) as it is; the package's
#                      upgrade keeps it too (a conffile)
#   --profile FILE     the profile (default: out/floor-deploy-2/profile-<simulator>.csv);
#                      "none" for an on-board file that flies a [reference]
#   --station FILE     the ground station's configuration for groundctl (default:
#                      $GROUNDCTL_CONFIG, else configs/ground-station.toml)
#   --heartbeat-s N    how long to wait for the HEARTBEAT (default 30)
# Environment:
#   DEPLOY_START       the command run on the PC to (re)start the unit (default: systemctl
#                      restart firmware-host@<simulator>); the tests' stand-in service manager
#                      is plugged in here
#   DEPLOY_SSH_OPTS    more ssh options, split on blanks (e.g. -o UserKnownHostsFile=...)
#   GROUNDCTL          the groundctl to ask (default: the one built beside the package, else
#                      groundctl on PATH)
# Exit codes: 0 deployed, HEARTBEAT seen; 1 failed and rolled back, the previous version runs
# and sends HEARTBEATs; 2 usage; 3 failed and the rollback failed too (or there was nothing
# to roll back to); 4 failed before anything on the PC changed.
set -uo pipefail
cd "$(dirname "$0")/.."

usage() { sed -n '2,40p' "$0"; }
dry_run=0
ssh_target=${DEPLOY_SSH:-}
ssh_port=${DEPLOY_SSH_PORT:-22}
identity=${DEPLOY_SSH_IDENTITY:-}
deb=""
configs=configs
keep_gains=0
profile=""
station=${GROUNDCTL_CONFIG:-configs/ground-station.toml}
heartbeat_s=30
sim=""
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) dry_run=1; shift ;;
        --ssh) ssh_target=$2; shift 2 ;;
        --port) ssh_port=$2; shift 2 ;;
        --identity) identity=$2; shift 2 ;;
        --deb) deb=$2; shift 2 ;;
        --configs) configs=$2; shift 2 ;;
        --keep-gains) keep_gains=1; shift ;;
        --profile) profile=$2; shift 2 ;;
        --station) station=$2; shift 2 ;;
        --heartbeat-s) heartbeat_s=$2; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        -*) echo "deploy: unknown option $1" >&2; exit 2 ;;
        *) [ -z "$sim" ] || { echo "deploy: one simulator only" >&2; exit 2; }; sim=$1; shift ;;
    esac
done
case "$sim" in
    sim[0-9]*) id=${sim#sim} ;;
    *) echo "deploy: name the simulator, e.g. sim2 (see --help)" >&2; exit 2 ;;
esac
[ -n "$ssh_target" ] || ssh_target="root@$sim"
[ -n "$profile" ] || profile="out/floor-deploy-2/profile-$sim.csv"
start_cmd=${DEPLOY_START:-systemctl restart firmware-host@$sim}
onboard_file=/etc/firmware-host/onboard/$sim.toml
state=/var/lib/firmware-host/deploy
target_dir=${CARGO_TARGET_DIR:-target}
groundctl=${GROUNDCTL:-}
if [ -z "$groundctl" ]; then
    if [ -x "$target_dir/release/groundctl" ]; then groundctl=$target_dir/release/groundctl; else groundctl=groundctl; fi
fi
ssh_cmd=(ssh -p "$ssh_port" -o BatchMode=yes -o ConnectTimeout=10)
[ -z "$identity" ] || ssh_cmd+=(-i "$identity")
if [ -n "${DEPLOY_SSH_OPTS:-}" ]; then
    read -r -a extra <<<"$DEPLOY_SSH_OPTS"
    ssh_cmd+=("${extra[@]}")
fi

say() { echo "deploy $sim: $*" >&2; }
step() { echo "deploy $sim: step $1: $2" >&2; }
# Run a shell script on the PC (or print it in a dry run).
remote() {
    if [ "$dry_run" = 1 ]; then
        printf '  [on %s] %s\n' "$ssh_target" "$1" >&2
        return 0
    fi
    "${ssh_cmd[@]}" "$ssh_target" "set -e; PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin; $1"
}
local_run() {
    if [ "$dry_run" = 1 ]; then
        printf '  [here] %s\n' "$*" >&2
        return 0
    fi
    "$@"
}

wait_heartbeat() {
    local deadline=$((SECONDS + heartbeat_s))
    if [ "$dry_run" = 1 ]; then
        printf '  [here] until %s --config %s --sim %s status exits 0, at most %s s\n' \
            "$groundctl" "$station" "$id" "$heartbeat_s" >&2
        return 0
    fi
    while [ $SECONDS -lt $deadline ]; do
        if "$groundctl" --config "$station" --sim "$id" status >/dev/null 2>&1; then
            return 0
        fi
        sleep 1
    done
    return 1
}

# 1. The package.
step 1 "build the package"
if [ -n "$deb" ]; then
    printf '  [here] use %s\n' "$deb" >&2
elif [ "$dry_run" = 1 ]; then
    printf '  [here] scripts/package.sh\n' >&2
    deb="$target_dir/deb/firmware-host_<version>_<arch>.deb"
else
    deb=$(scripts/package.sh | tail -n 1) || { say "FAILED: the package did not build; nothing on the PC changed"; exit 4; }
fi
files=("$configs/rig.toml" "$configs/onboard/$sim.toml")
[ "$keep_gains" = 1 ] || files+=("$configs/gains.toml")
[ "$profile" = none ] || files+=("$profile")
if [ "$dry_run" = 0 ]; then
    for f in "$deb" "${files[@]}"; do
        [ -f "$f" ] || { say "FAILED: $f is missing; nothing on the PC changed"; exit 4; }
    done
fi

# 2. What to roll back to.
step 2 "keep the PC's current package, configs and profile in $state/previous"
remote "rm -rf $state/previous $state/new && mkdir -p $state/previous/onboard $state/new && \
dpkg-query -W -f='\${Version}' firmware-host > $state/previous/version 2>/dev/null || true; \
if [ -f $state/current.deb ]; then cp $state/current.deb $state/previous/package.deb; fi; \
for f in rig.toml gains.toml onboard/$sim.toml; do if [ -f /etc/firmware-host/\$f ]; then cp -p /etc/firmware-host/\$f $state/previous/\$f; fi; done; \
if [ -f /var/lib/firmware-host/profile-$sim.csv ]; then cp -p /var/lib/firmware-host/profile-$sim.csv $state/previous/; fi" \
    || { say "FAILED: cannot reach or prepare the PC; nothing on the PC changed"; exit 4; }

# 3. Copy.
step 3 "copy the package, configs and profile to $ssh_target:$state/new"
if [ "$dry_run" = 1 ]; then
    printf '  [here] tar of %s | ssh %s tar -x -C %s/new\n' "$deb ${files[*]}" "$ssh_target" "$state" >&2
else
    staging=$(mktemp -d)
    trap 'rm -rf "$staging"' EXIT
    mkdir -p "$staging/onboard"
    cp "$deb" "$staging/package.deb"
    cp "$configs/rig.toml" "$staging/"
    [ "$keep_gains" = 1 ] || cp "$configs/gains.toml" "$staging/"
    cp "$configs/onboard/$sim.toml" "$staging/onboard/"
    [ "$profile" = none ] || cp "$profile" "$staging/profile-$sim.csv"
    tar -C "$staging" -cf - . | "${ssh_cmd[@]}" "$ssh_target" "tar -C $state/new -xf -" \
        || { say "FAILED: the copy failed; nothing installed"; exit 4; }
fi

rollback() {
    say "FAILED at step $1: $2; rolling back"
    step R1 "reinstall the previous package, restore the previous configs and profile"
    if ! remote "if [ -f $state/previous/package.deb ]; then dpkg -i --force-confold $state/previous/package.deb; \
else echo 'no previous package kept: the new one stays installed' >&2; exit 7; fi; \
for f in rig.toml gains.toml onboard/$sim.toml; do if [ -f $state/previous/\$f ]; then cp -p $state/previous/\$f /etc/firmware-host/\$f; fi; done; \
if [ -f $state/previous/profile-$sim.csv ]; then cp -p $state/previous/profile-$sim.csv /var/lib/firmware-host/; fi"; then
        say "ROLLBACK FAILED: the previous package could not be reinstalled"
        exit 3
    fi
    step R2 "restart the unit: $start_cmd"
    remote "$start_cmd" || { say "ROLLBACK FAILED: the previous version did not start"; exit 3; }
    step R3 "wait for the HEARTBEAT of simulator $id"
    if wait_heartbeat; then
        local v
        v=$(remote "cat $state/previous/version" 2>/dev/null)
        say "ROLLED BACK to the previous version ${v:-(unknown)}: it runs and sends HEARTBEATs"
        exit 1
    fi
    say "ROLLBACK FAILED: no HEARTBEAT from the previous version within ${heartbeat_s} s"
    exit 3
}

# 4. Install.
step 4 "install the package (dpkg -i --force-confold), then the configs and profile"
remote "dpkg -i --force-confold $state/new/package.deb && \
install -m 0644 $state/new/rig.toml /etc/firmware-host/ && \
if [ -f $state/new/gains.toml ]; then install -m 0644 $state/new/gains.toml /etc/firmware-host/; fi && \
install -m 0644 $state/new/onboard/$sim.toml /etc/firmware-host/onboard/ && \
if [ -f $state/new/profile-$sim.csv ]; then install -m 0644 $state/new/profile-$sim.csv /var/lib/firmware-host/; fi" \
    || rollback 4 "the install failed"

# 5. Check.
step 5 "check-config as the service user"
remote "runuser -u firmware-host -- firmware-host check-config --onboard $onboard_file" \
    || rollback 5 "check-config refused the new set"

# 6. Restart.
step 6 "restart the unit: $start_cmd"
remote "$start_cmd" || rollback 6 "the unit did not start"

# 7. Heartbeat.
step 7 "wait for the HEARTBEAT of simulator $id (groundctl status, at most ${heartbeat_s} s)"
wait_heartbeat || rollback 7 "no HEARTBEAT within ${heartbeat_s} s"

# 8. Keep it.
step 8 "keep the new package as the one to roll back to"
remote "mv $state/new/package.deb $state/current.deb"
if [ "$dry_run" = 1 ]; then
    say "dry run: nothing done; on a failure of steps 4..7 it would reinstall $state/previous/package.deb, restore the configs and profile kept in step 2, run $start_cmd and wait for the HEARTBEAT"
else
    say "deployed $(remote "dpkg-query -W -f='\${Version}' firmware-host"): HEARTBEAT seen"
fi
exit 0
