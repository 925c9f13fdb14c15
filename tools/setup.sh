#!/usr/bin/env bash
# Set up ehpv on a fresh Debian 12 machine: Python packages always; with --vm also the Debian
# packages that boot the SocketCAN test VM (qemu, a Debian kernel with vcan, busybox, can-utils).
# Idempotent: a second run installs nothing new.
set -euo pipefail
cd "$(dirname "$0")/.."
want_vm=0
[ "${1:-}" = "--vm" ] && want_vm=1

if [ "$want_vm" = 1 ]; then
  need=()
  command -v qemu-system-x86_64 >/dev/null || need+=(qemu-system-x86)
  ls /boot/vmlinuz-* >/dev/null 2>&1 || need+=(linux-image-amd64)
  [ -x /bin/busybox ] || need+=(busybox-static)
  command -v candump >/dev/null || need+=(can-utils)
  if [ ${#need[@]} -gt 0 ]; then
    SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
    $SUDO apt-get -o DPkg::Lock::Timeout=600 update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get -o DPkg::Lock::Timeout=600 install -y -qq --no-install-recommends "${need[@]}" >/dev/null
  fi
fi

python3 -m pip install -q --disable-pip-version-check -e ".[dev,vm]"
command -v pyenv >/dev/null && pyenv rehash || true
