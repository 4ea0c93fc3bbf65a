# Shared setup for init scripts that run as PID 1 in the user-mode Linux guest (sourced, bash).
# The guest's root is the host's / mounted READ-ONLY (hostfs, `ro` on the kernel command line); never change
# that: a writable root lets guest processes (systemd-tmpfiles, test cleanups) delete the host's files.
# Everything writable lives on tmpfs, plus one host folder ($SLOPE_OUT, from the kernel command line) at
# /tmp/out. Used by guest-init.sh (vcan tier) and meant to be reused by a systemd tier's init.

GUEST_OUT=/tmp/out

guest_log() { echo "guest: $*"; }

# guest_fail MESSAGE: record why the guest could not run its payload, then power off.
guest_fail() {
    guest_log "SETUP FAILED: $*"
    if mountpoint -q "$GUEST_OUT" 2>/dev/null; then echo "$*" >"$GUEST_OUT/setup-failed"; fi
    guest_poweroff
}

guest_poweroff() {
    sync
    # hostfs may keep written data in the guest's page cache: unmount so the host sees it before the halt.
    umount "$GUEST_OUT" 2>/dev/null || mount -o remount,ro "$GUEST_OUT" 2>/dev/null
    poweroff -f 2>/dev/null || halt -f 2>/dev/null || echo o >/proc/sysrq-trigger
    sleep 30
}

# guest_mounts [extra tmpfs dirs...]: proc, sysfs, devtmpfs, tmpfs on /tmp /run (and any extra, e.g. /var),
# then the host results folder $SLOPE_OUT writable at /tmp/out.
guest_mounts() {
    export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
    mount -t proc proc /proc || guest_fail "mount /proc"
    mount -t sysfs sysfs /sys || guest_fail "mount /sys"
    # The kernel mounts devtmpfs on /dev itself (CONFIG_DEVTMPFS_MOUNT): keep it; mount it only if missing.
    if [ "$(awk '$2 == "/dev" { t = $3 } END { print t }' /proc/mounts)" != devtmpfs ]; then
        mount -t devtmpfs devtmpfs /dev 2>/dev/null || mount -t tmpfs -o mode=755 tmpfs /dev || guest_fail "mount /dev"
    fi
    [ -e /dev/null ] || mknod -m 666 /dev/null c 1 3
    [ -e /dev/zero ] || mknod -m 666 /dev/zero c 1 5
    [ -e /dev/urandom ] || mknod -m 666 /dev/urandom c 1 9
    mkdir -p /dev/shm /dev/pts
    mount -t tmpfs -o mode=1777 tmpfs /dev/shm || guest_fail "mount /dev/shm"
    mount -t devpts devpts /dev/pts 2>/dev/null || true
    local d
    for d in /tmp /run "$@"; do
        mount -t tmpfs -o mode=1777 tmpfs "$d" || guest_fail "mount tmpfs on $d"
    done
    # Host folders hidden by those tmpfs mounts (a repo or venv under the host's /tmp): show them again,
    # read-only, from the host ($SLOPE_HOST_RO on the kernel command line, colon-separated).
    local IFS=: p
    for p in ${SLOPE_HOST_RO:-}; do
        [ -e "$p" ] && continue
        mkdir -p "$p" && mount -r -t hostfs none "$p" -o "$p" || guest_fail "mount host $p read-only"
    done
    unset IFS
    [ -n "${SLOPE_OUT:-}" ] || guest_fail "SLOPE_OUT missing from the kernel command line"
    mkdir -p "$GUEST_OUT"
    mount -t hostfs none "$GUEST_OUT" -o "$SLOPE_OUT" || guest_fail "mount hostfs $SLOPE_OUT on $GUEST_OUT"
    # Belt and braces: refuse to go on if the root is writable.
    if touch /.slope-rw-probe 2>/dev/null; then
        rm -f /.slope-rw-probe
        guest_fail "guest root is writable; boot with 'ro'"
    fi
}

# guest_insmod FILE.ko: insmod, or finit_module(2) from Python where kmod is not installed.
guest_insmod() {
    if command -v insmod >/dev/null; then
        insmod "$1"
    else
        /usr/bin/python3 -c 'import ctypes, os, sys
libc = ctypes.CDLL(None, use_errno=True)
fd = os.open(sys.argv[1], os.O_RDONLY)
if libc.syscall(313, fd, b"", 0) != 0 and ctypes.get_errno() != 17:  # finit_module; 17 = EEXIST
    sys.exit("finit_module %s: %s" % (sys.argv[1], os.strerror(ctypes.get_errno())))' "$1"
    fi
}

# guest_can_modules: load the CAN stack and vcan from the UML module tree, in dependency order.
guest_can_modules() {
    local m="/usr/lib/uml/modules/$(uname -r)/kernel" ko
    for ko in drivers/net/can/dev/can-dev.ko net/can/can.ko net/can/can-raw.ko net/can/can-bcm.ko \
        drivers/net/can/vcan.ko; do
        guest_insmod "$m/$ko" || guest_fail "insmod $m/$ko"
    done
}

# guest_vcan NAME...: create and bring up vcan interfaces.
guest_vcan() {
    local i
    for i in "$@"; do
        ip link add dev "$i" type vcan || guest_fail "ip link add dev $i type vcan"
        ip link set up "$i" || guest_fail "ip link set up $i"
    done
}
