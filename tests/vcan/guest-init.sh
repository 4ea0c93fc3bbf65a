#!/bin/bash
# PID 1 of the vcan-tier guest (booted by uml.py). Root is the host's / read-only; see guest-lib.sh.
# Runs $SLOPE_OUT/payload.sh (written by the host), tees its output to /tmp/out/output.log and the console,
# writes its exit code to /tmp/out/rc, then powers off. No rc file on the host = the guest failed.
set -u
. "$(dirname "$0")/guest-lib.sh"
guest_mounts
guest_can_modules
guest_vcan vcan0 vcan1
{
    echo "kernel: $(uname -sr)"
    ip -details link show vcan0
    ip -details link show vcan1
} >"$GUEST_OUT/setup.log" 2>&1
[ -r "$GUEST_OUT/payload.sh" ] || guest_fail "no payload.sh in $SLOPE_OUT"
bash "$GUEST_OUT/payload.sh" </dev/null 2>&1 | tee "$GUEST_OUT/output.log"
echo "${PIPESTATUS[0]}" >"$GUEST_OUT/rc.tmp" && mv "$GUEST_OUT/rc.tmp" "$GUEST_OUT/rc"
guest_poweroff
