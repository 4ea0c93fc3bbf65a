#!/bin/bash
# PID 1 of the systemd-tier guest (booted by systemd_harness.py through tests/vcan/uml.py), until it execs
# systemd 252. The root is the host's / READ-ONLY (never boot systemd on a writable root: systemd-tmpfiles
# would clean the host's files); /tmp, /run, /var are tmpfs. The host prepared $SLOPE_OUT (/tmp/out here):
#   units/    unit files for /run/systemd/system (the shipped slope-daemon@.service, the test target, ...)
#   etc/      files to add under /etc (slope-daemon/vcan0.toml)
#   system.conf.d/, guest-env.sh   the guest's CPU-feature environment for systemd and its services
# vcan0 exists before systemd starts, so the daemon's device unit can appear as soon as udev has run.
set -u
. "$(dirname "$0")/../vcan/guest-lib.sh"
guest_mounts /var
# systemd listens to udev only when /dev is devtmpfs (or udev already runs): no vcan0 device unit otherwise.
dev_fstype() { awk '$5 == "/dev" { split($0, a, " - "); split(a[2], b, " "); t = b[1] } END { print t }' /proc/self/mountinfo; }
[ "$(dev_fstype)" = devtmpfs ] || guest_fail "/dev is not devtmpfs: $(grep " /dev " /proc/self/mountinfo)"
mkdir -p /var/lib /var/log /var/tmp /var/cache
chmod 1777 /var/tmp
chmod 755 /var /var/lib /var/log /var/cache
guest_can_modules
guest_vcan vcan0

# /etc stays read-only, but with our config in it: a copy on tmpfs plus our files, bind-mounted over /etc
# and remounted read-only (the host's /etc is never written).
mkdir -p /run/slope-etc || guest_fail "mkdir /run/slope-etc"
cp -a /etc/. /run/slope-etc/ || guest_fail "copy /etc to tmpfs"
cp -r "$GUEST_OUT/etc/." /run/slope-etc/ || guest_fail "add the test's /etc files"
mount --bind /run/slope-etc /etc || guest_fail "bind /etc"
mount -o remount,bind,ro /etc || guest_fail "remount /etc read-only"

mkdir -p /run/systemd/system /run/systemd/system.conf.d || guest_fail "mkdir /run/systemd/..."
cp -r "$GUEST_OUT/units/." /run/systemd/system/ || guest_fail "install the test units"
cp -r "$GUEST_OUT/system.conf.d/." /run/systemd/system.conf.d/ || guest_fail "install system.conf.d"
# No AVX-512 in guest processes (tests/vcan/uml_xstate.c): for systemd itself; its services get it from
# DefaultEnvironment= in system.conf.d.
. "$GUEST_OUT/guest-env.sh" || guest_fail "source guest-env.sh"
{
    echo "kernel: $(uname -sr)"
    echo "systemd: $(/lib/systemd/systemd --version | head -1)"
    ip -details link show vcan0
    ls -lR /run/systemd/system
} >"$GUEST_OUT/setup.log" 2>&1
# The host root may carry /.dockerenv (CI runs in a container): systemd would then think it runs in a Docker
# container and disable device units (no udev in containers). An empty container= tells PID 1 it is not.
export container=
echo "guest: exec systemd"
# journal-or-kmsg: systemd's boot messages land in the kernel log until journald runs, then in the journal
# (scenario.py saves it); the UML console does not show systemd's own console output.
exec /lib/systemd/systemd --unit=slope-tier.target --log-target=journal-or-kmsg --log-level=info
