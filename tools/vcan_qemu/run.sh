#!/usr/bin/env bash
# Run the real-SocketCAN suite (test/vcan) inside a QEMU guest that has vcan0 and vcan1.
#
#   tools/vcan_qemu/run.sh [PYTEST_ARGS...]      (default: test/vcan)
#
# For machines whose kernel has no CAN: boots Debian's kernel under QEMU (TCG, no KVM) with a
# busybox initramfs, mounts this host's root read-only over 9p, creates vcan0/vcan1, chroots
# into the host root and runs <checkout>/.venv/bin/python -m pytest there. Exits with pytest's
# status; harness failures exit 90..99 with a message (see doc/can.md). Works from any
# checkout path. Installs qemu-system-x86 and busybox-static with apt-get when missing.
#
# Environment: WPM_VCAN_PYTHON (default <checkout>/.venv/bin/python), WPM_VCAN_CACHE (kernel
# cache, default ~/.cache/wpm-vcan), WPM_VCAN_TIMEOUT (guest wall-clock limit, s, default
# 900), WPM_VCAN_MEM (MiB, 2048), WPM_VCAN_SMP (2), WPM_VCAN_KERNEL_ABI (e.g. 6.1.0-50-amd64,
# default: what `apt-cache depends linux-image-amd64` names), WPM_VCAN_KEEP=1 keeps the
# results directory, WPM_VCAN_DEBUG=1 lists the guest's processes every 20 s.
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
PY=${WPM_VCAN_PYTHON:-$REPO/.venv/bin/python}
CACHE=${WPM_VCAN_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/wpm-vcan}
GUEST_TIMEOUT=${WPM_VCAN_TIMEOUT:-900}
MEM=${WPM_VCAN_MEM:-2048}
SMP=${WPM_VCAN_SMP:-2}
KEEP=${WPM_VCAN_KEEP:-0}
# the order matters: each module needs the ones before it; '?' marks optional ones
MODULES=(virtio_ring virtio virtio_pci_modern_dev virtio_pci_legacy_dev virtio_pci
         netfs fscache 9pnet 9pnet_virtio 9p can can-raw can-dev vcan '?sch_tbf')
T_START=$(date +%s)

log() { echo "vcan-qemu: $*" >&2; }
die() { local code=$1; shift; echo "vcan-qemu: ERROR: $*" >&2; exit "$code"; }

as_root() {
    if [ "$(id -u)" = 0 ]; then "$@"
    elif command -v sudo >/dev/null 2>&1; then sudo -n "$@" || die 90 "sudo failed: $*"
    else die 90 "need root (or sudo) for: $*"
    fi
}

apt_updated=0
apt_update() {
    [ "$apt_updated" = 1 ] && return 0
    log "apt-get update"
    as_root timeout 300 apt-get update -qq || die 90 "apt-get update failed"
    apt_updated=1
}

ensure_packages() {
    local missing=()
    command -v qemu-system-x86_64 >/dev/null 2>&1 || missing+=(qemu-system-x86)
    if ! dpkg-query -W -f='${Status}' busybox-static 2>/dev/null | grep -q "ok installed"; then
        missing+=(busybox-static)
    fi
    [ ${#missing[@]} -eq 0 ] && return 0
    apt_update
    log "installing ${missing[*]}"
    as_root env DEBIAN_FRONTEND=noninteractive timeout 900 apt-get install -y -q \
        --no-install-recommends -o DPkg::Lock::Timeout=300 "${missing[@]}" >&2 \
        || die 90 "apt-get install ${missing[*]} failed"
}

kernel_abi() {
    if [ -n "${WPM_VCAN_KERNEL_ABI:-}" ]; then echo "$WPM_VCAN_KERNEL_ABI"; return; fi
    local abi
    abi=$(apt-cache depends linux-image-amd64 2>/dev/null \
          | sed -n 's/.*Depends: linux-image-\([0-9][^ ]*-amd64\)$/\1/p' | head -n1)
    if [ -z "$abi" ]; then
        apt_update
        abi=$(apt-cache depends linux-image-amd64 2>/dev/null \
              | sed -n 's/.*Depends: linux-image-\([0-9][^ ]*-amd64\)$/\1/p' | head -n1)
    fi
    if [ -z "$abi" ]; then  # offline: fall back to the newest cached kernel
        abi=$(find "$CACHE" -maxdepth 1 -name 'kernel-*' -printf '%f\n' 2>/dev/null \
              | sed 's/^kernel-//' | sort -V | tail -n1)
    fi
    [ -n "$abi" ] || die 91 "cannot tell which linux-image-*-amd64 to use (no apt lists?)"
    echo "$abi"
}

# vmlinuz and the few modules we need, extracted from the Debian package, cached per ABI
fetch_kernel() {
    local abi=$1 kdir=$CACHE/kernel-$1
    if [ -f "$kdir/vmlinuz" ] && [ -f "$kdir/complete" ]; then echo "$kdir"; return; fi
    mkdir -p "$CACHE"
    local work; work=$(mktemp -d "$CACHE/dl.XXXXXX")
    chmod 777 "$work"  # apt-get download drops privileges to _apt where it can
    log "downloading linux-image-$abi"
    (cd "$work" && timeout 600 apt-get download -q "linux-image-$abi" >&2) \
        || { rm -rf "$work"; die 91 "apt-get download linux-image-$abi failed"; }
    dpkg -x "$work"/linux-image-"$abi"_*.deb "$work/x" \
        || { rm -rf "$work"; die 91 "dpkg -x of the kernel package failed"; }
    rm -rf "$kdir"; mkdir -p "$kdir/modules"
    cp "$work/x/boot/vmlinuz-$abi" "$kdir/vmlinuz"
    local m name path
    for m in "${MODULES[@]}"; do
        name=${m#\?}
        path=$(find "$work/x/lib/modules/$abi" -name "$name.ko*" | head -n1)
        if [ -z "$path" ]; then
            [ "$m" != "$name" ] && continue
            rm -rf "$work"; die 91 "module $name not in linux-image-$abi"
        fi
        case "$path" in
            *.ko) cp "$path" "$kdir/modules/$name.ko" ;;
            *.ko.xz) xz -dc "$path" > "$kdir/modules/$name.ko" ;;
            *.ko.zst) zstd -qdc "$path" > "$kdir/modules/$name.ko" ;;
            *) rm -rf "$work"; die 91 "unsupported module file $path" ;;
        esac
    done
    touch "$kdir/complete"
    rm -rf "$work"
    echo "$kdir"
}

build_initramfs() {
    local kdir=$1 out=$2 root
    root=$(mktemp -d "$RUN/initramfs.XXXXXX")
    mkdir -p "$root"/{bin,dev,proc,sys,mnt/host,lib/modules,tmp}
    cp /bin/busybox "$root/bin/busybox"
    cp "$HERE/init" "$root/init"
    chmod 755 "$root/init" "$root/bin/busybox"
    cp "$kdir"/modules/*.ko "$root/lib/modules/"
    printf '%s\n' "${MODULES[@]}" > "$root/modules.order"
    (cd "$root" && find . | busybox cpio -o -H newc 2>/dev/null) | gzip -1 > "$out" \
        || die 92 "building the initramfs failed"
    rm -rf "$root"
}

write_job() {
    local job=$1; shift
    local args=("$@")
    [ ${#args[@]} -eq 0 ] && args=(test/vcan)
    {
        echo '#!/bin/bash'
        echo '# generated by tools/vcan_qemu/run.sh; runs inside the guest, chrooted'
        echo 'set -u'
        echo 'OUT=/run/wpm-out'
        printf 'REPO=%q\nPY=%q\nPYTEST_TIMEOUT=%q\n' "$REPO" "$PY" "$((GUEST_TIMEOUT - 60))"
        echo 'export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin'
        echo 'export HOME=/run/wpm-home TMPDIR=/run/wpm-tmp PYTHONDONTWRITEBYTECODE=1 MPLBACKEND=Agg'
        echo 'export PYTHONPATH="$REPO" WPM_VCAN_REQUIRED=1'
        # every plugin import costs seconds under TCG; the vcan suite needs none
        echo 'export PYTEST_DISABLE_PLUGIN_AUTOLOAD=1'
        echo 'fail() { echo "wpm-vcan: $*"; echo 95 > "$OUT/rc"; exit 95; }'
        echo 'for i in vcan0 vcan1; do'
        echo '  ip link add dev "$i" type vcan || fail "ip link add $i failed"'
        echo '  ip link set "$i" up || fail "ip link set $i up failed"'
        echo 'done'
        echo 'ip -details link show vcan0'
        echo '[ -x "$PY" ] || fail "no python at $PY in the guest"'
        echo 'cd "$REPO" || fail "no checkout at $REPO in the guest"'
        # numba's on-disk kernel cache lives in each __pycache__, read-only over 9p here: a
        # writable copy bound over each one lets the guest load the kernels the host compiled
        # (compiling them under TCG would take minutes)
        echo 'n=0; for d in $(find "$REPO/wheel_power_manager" -type d -name __pycache__); do'
        echo '  n=$((n + 1)); mkdir -p "/run/wpm-pyc/$n" && cp -a "$d/." "/run/wpm-pyc/$n/" \'
        echo '    && mount --bind "/run/wpm-pyc/$n" "$d" || fail "cannot make $d writable"'
        echo 'done'
        if [ "${WPM_VCAN_DEBUG:-0}" = 1 ]; then  # a process listing every 20 s
            echo '(while sleep 20; do echo "wpm-vcan: t=$(cut -d" " -f1 /proc/uptime) load $(cat /proc/loadavg)";'
            echo '  ps -eo pid,stat,etime,time,wchan:24,args | grep -v " \[" | cut -c1-150; done) &'
        fi
        echo 'echo "wpm-vcan: pytest starts after $(cut -d" " -f1 /proc/uptime) s"'
        printf 'timeout -k 10 "$PYTEST_TIMEOUT" "$PY" -m pytest -c "$REPO/pytest.ini" '
        printf -- '--rootdir "$REPO" -o addopts="-p no:cacheprovider" -o faulthandler_timeout=120 -v -rs '
        printf -- '--junitxml="$OUT/junit.xml"'
        printf ' %q' "${args[@]}"
        echo
        echo 'rc=$?'
        echo 'echo "$rc" > "$OUT/rc"'
        echo 'exit "$rc"'
    } > "$job"
}

# ---------------------------------------------------------------------------- main
[ "$(uname -m)" = x86_64 ] || die 90 "an x86_64 host is needed"
[ -x "$PY" ] || die 90 "no Python at $PY (create <checkout>/.venv or set WPM_VCAN_PYTHON)"
"$PY" -c 'import can, cantools, pytest' 2>/dev/null \
    || die 90 "$PY lacks python-can/cantools/pytest"
# compile (or load) the numba kernels here, at native speed, so the guest finds them cached
(cd "$REPO" && PYTHONPATH="$REPO" "$PY" -c 'import wheel_power_manager.pipeline, wheel_power_manager.sim, wheel_power_manager.replay.engine') \
    || die 90 "importing wheel_power_manager failed on the host"
ensure_packages
command -v busybox >/dev/null 2>&1 || die 90 "busybox not found after installing"
ABI=$(kernel_abi)
KDIR=$(fetch_kernel "$ABI")
RUN=$(mktemp -d "${TMPDIR:-/tmp}/wpm-vcan-run.XXXXXX")
cleanup() { [ "$KEEP" = 1 ] && log "results kept in $RUN" || rm -rf "$RUN"; }
trap cleanup EXIT
mkdir -p "$RUN/out"
chmod 777 "$RUN/out"
build_initramfs "$KDIR" "$RUN/initrd.gz"
write_job "$RUN/out/job.sh" "$@"
T_BOOT=$(date +%s)
log "kernel $ABI, checkout $REPO, guest limit ${GUEST_TIMEOUT}s (setup took $((T_BOOT - T_START)) s)"

set +e
timeout -k 15 "$GUEST_TIMEOUT" qemu-system-x86_64 \
    -machine q35 -accel tcg,thread=multi -cpu max -smp "$SMP" -m "$MEM" \
    -nodefaults -no-user-config -display none -no-reboot \
    -chardev stdio,id=con,logfile="$RUN/out/console.log",signal=on \
    -serial chardev:con -monitor none \
    -kernel "$KDIR/vmlinuz" -initrd "$RUN/initrd.gz" \
    -append "console=ttyS0 rdinit=/init panic=-1 loglevel=3 quiet" \
    -virtfs local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap \
    -virtfs local,path="$RUN/out",mount_tag=wpmout,security_model=none,multidevs=remap \
    < /dev/null
QEMU_RC=$?
set -e
T_END=$(date +%s)
log "guest ran $((T_END - T_BOOT)) s, whole harness $((T_END - T_START)) s"

if [ "$QEMU_RC" = 124 ] || [ "$QEMU_RC" = 137 ]; then
    tail -n 30 "$RUN/out/console.log" >&2 2>/dev/null
    die 93 "the guest did not finish within ${GUEST_TIMEOUT}s (WPM_VCAN_TIMEOUT)"
fi
if [ ! -s "$RUN/out/rc" ]; then
    tail -n 40 "$RUN/out/console.log" >&2 2>/dev/null
    die 94 "the guest ended (qemu exit $QEMU_RC) without a pytest result; console above"
fi
RC=$(cat "$RUN/out/rc")
[ "$RC" = 95 ] && die 95 "the guest could not set up vcan or the checkout; console above"
log "pytest exit status $RC"
exit "$RC"
