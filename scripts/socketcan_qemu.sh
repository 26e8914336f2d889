#!/usr/bin/env bash
# Run the SocketCAN tests (pytest -m socketcan tests/integration) in a real Linux kernel with vcan0.
#
# The host kernel here has no CAN, so this boots Debian's stock kernel (linux-image-amd64, whose
# config has CONFIG_CAN_VCAN=m, CAN_RAW and CAN_BCM; not the -cloud- flavour, which has no CAN)
# under QEMU software emulation with a small busybox initramfs. The init loads the virtio, 9p and
# CAN modules, creates vcan0, mounts the host's root read-only over 9p, chroots into it and runs
# pytest from the checkout with the host's own Python. It prints a marker line with pytest's exit
# status on the console, which this script reads; then it powers the guest off.
#
# Usage: scripts/socketcan_qemu.sh [--checkout DIR] [--python PY] [--timeout SECONDS] [-- PYTEST ARGS]
#   --checkout  the project checkout to test (default: the one holding this script)
#   --python    the host interpreter with pulsectl's test dependencies (default: python3 on PATH)
#   --timeout   wall-clock limit of the guest, in s (default 1200; exit 124 when it is hit)
# Exit status: pytest's, 124 on timeout, 2 for a setup error, 3 if the guest gave no result.
# Needs the Debian packages qemu-system-x86 busybox-static kmod cpio linux-image-amd64; run as root
# it installs the missing ones with apt-get. Cost: several minutes (everything is emulated).
#
# Environment: QEMU_MEMORY (default 2G), QEMU_SMP (default 2), KERNEL_VERSION (default: the newest
# /boot/vmlinuz-* with a vcan module), KEEP_WORKDIR=1 to keep the initramfs and console log,
# PULSECTL_TEST_STARTUP_S (default 120: a node's Python start-up under emulation, measured 60-80 s;
# the guest measures its own import time first and raises it to 3 times that where that is more).
# The guest sets PULSECTL_TIMING=emulated, HOME=TMPDIR=/dev/shm (a tmpfs) and PYTHONDONTWRITEBYTECODE=1: it
# sees the host read-only, and the live tree (a file half-saved by an editor breaks the run).
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
checkout=$(cd "$here/.." && pwd)
python=python3
timeout_s=1200
pytest_args=()
while [ $# -gt 0 ]; do
    case "$1" in
        --checkout) checkout=$(cd "$2" && pwd); shift 2 ;;
        --python) python=$2; shift 2 ;;
        --timeout) timeout_s=$2; shift 2 ;;
        --) shift; pytest_args=("$@"); break ;;
        -h|--help) sed -n '2,24p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "socketcan_qemu.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
[ ${#pytest_args[@]} -gt 0 ] || pytest_args=(-m socketcan tests/integration -p no:cacheprovider -v -rA -s --color=no)

die() { echo "socketcan_qemu.sh: $*" >&2; exit 2; }

# -- packages -------------------------------------------------------------------------------------
packages=(qemu-system-x86 busybox-static kmod cpio linux-image-amd64)
missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    [ "$(id -u)" = 0 ] || die "missing Debian packages: ${missing[*]} (apt-get install -y ${packages[*]})"
    echo "== installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y "${packages[@]}" >/dev/null \
        || { apt-get update >/dev/null && apt-get install -y "${packages[@]}" >/dev/null; } \
        || die "apt-get install ${packages[*]} failed"
fi

# -- kernel and modules ---------------------------------------------------------------------------
if [ -z "${KERNEL_VERSION:-}" ]; then
    for k in $(ls -1 /boot/vmlinuz-* 2>/dev/null | sort -V -r); do
        v=${k#/boot/vmlinuz-}
        case "$v" in *cloud*) continue ;; esac
        if modinfo -k "$v" -n vcan >/dev/null 2>&1; then KERNEL_VERSION=$v; break; fi
    done
fi
[ -n "${KERNEL_VERSION:-}" ] || die "no /boot/vmlinuz-* with a vcan module (install linux-image-amd64, not -cloud-)"
kernel=/boot/vmlinuz-$KERNEL_VERSION
[ -r "$kernel" ] || die "cannot read $kernel"

# sys.executable as it is, not its realpath: a venv's bin/python must stay the venv's. The chroot
# sees the host's paths, so the same path (and its symlinks) works in the guest.
py=$("$python" -c 'import sys; print(sys.executable)') || die "cannot run $python"
"$py" -c 'import can, pytest, cantools, simpy' 2>/dev/null \
    || die "$py lacks the test dependencies (pip install -e '$checkout[test]')"
busybox=$(command -v busybox) || die "no busybox (apt-get install busybox-static)"
case "$(file -b "$busybox" 2>/dev/null || echo static)" in
    *dynamic*) die "$busybox is dynamically linked; install busybox-static" ;;
esac

work=$(mktemp -d "${TMPDIR:-/tmp}/socketcan_qemu.XXXXXX")
cleanup() { [ "${KEEP_WORKDIR:-0}" = 1 ] && echo "workdir kept: $work" || rm -rf "$work"; }
trap cleanup EXIT

root=$work/initramfs
mkdir -p "$root"/{bin,dev,proc,sys,mnt/host,modules}
cp "$busybox" "$root/bin/busybox"

# Modules in load order, each once, with their dependencies (modprobe --show-depends), uncompressed.
modules=(virtio_pci 9pnet_virtio 9p can can_raw can_bcm can_dev vcan)
: >"$root/modules/order"
for m in "${modules[@]}"; do
    modprobe -S "$KERNEL_VERSION" --show-depends "$m" | while read -r kind path _; do
        [ "$kind" = insmod ] || continue  # "builtin NAME": nothing to load
        name=$(basename "$path"); name=${name%.xz}; name=${name%.zst}; name=${name%.gz}
        grep -qx "$name" "$root/modules/order" && continue
        case "$path" in
            *.xz) xz -dc "$path" >"$root/modules/$name" ;;
            *.zst) zstd -qdc "$path" >"$root/modules/$name" ;;
            *.gz) gzip -dc "$path" >"$root/modules/$name" ;;
            *) cp "$path" "$root/modules/$name" ;;
        esac
        echo "$name" >>"$root/modules/order"
    done
done

# What the guest runs, written here so that no path of this machine is baked into the repo.
# busybox sh has no arrays: the pytest arguments go as one quoted string, for `eval set --`.
{
    printf 'CHECKOUT=%q\n' "$checkout"
    printf 'PY=%q\n' "$py"
    printf 'PYTEST_ARGS=%q\n' "$(printf '%q ' "${pytest_args[@]}")"
    printf 'STARTUP_S=%q\n' "${PULSECTL_TEST_STARTUP_S:-120}"
    printf 'HOST_TMP=%q\n' /tmp
} >"$root/config"

cp "$here/qemu/init" "$root/init"
chmod +x "$root/init"
(cd "$root" && find . | cpio -o -H newc --quiet | gzip -1) >"$work/initramfs.cpio.gz"

# -- boot -----------------------------------------------------------------------------------------
console=$work/console.log
echo "== booting $kernel under QEMU (TCG): pytest ${pytest_args[*]} in $checkout"
start=$(date +%s)
set +e
timeout --kill-after=10 "$timeout_s" qemu-system-x86_64 \
    -accel tcg,thread=multi -cpu max -m "${QEMU_MEMORY:-2G}" -smp "${QEMU_SMP:-2}" \
    -nographic -nic none -no-reboot \
    -kernel "$kernel" -initrd "$work/initramfs.cpio.gz" \
    -append "console=ttyS0 panic=-1 loglevel=4" \
    -virtfs local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap \
    </dev/null 2>&1 | tee "$console"
qemu_rc=${PIPESTATUS[0]}
set -e
elapsed=$(( $(date +%s) - start ))

result=$(grep -a -o 'PULSECTL-QEMU-RESULT rc=[0-9]*' "$console" | tail -n 1 | sed 's/.*rc=//')
if [ "$qemu_rc" = 124 ] || [ "$qemu_rc" = 137 ]; then
    echo "socketcan_qemu.sh: the guest hit the ${timeout_s} s timeout (after ${elapsed} s)" >&2
    exit 124
fi
if [ -z "$result" ]; then
    echo "socketcan_qemu.sh: the guest gave no result (qemu exit $qemu_rc, ${elapsed} s); see the console above" >&2
    exit 3
fi
echo "== guest pytest exit status $result after ${elapsed} s (kernel $KERNEL_VERSION, QEMU TCG)"
exit "$result"
