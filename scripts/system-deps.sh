#!/usr/bin/env bash
# Installs the Debian packages that the hardware-simulation tests need (the AVR
# toolchain and simavr for the trigger firmware) and the independent checkers the
# tests run (prometheus for promtool, which checks the /metrics exposition;
# chromium, the real browser the dashboard tests drive through Playwright; Aravis
# with its fake GigE Vision camera, and iproute2 to give it a second loopback address).
# Runs only as root with apt-get; otherwise it says why and leaves the tests to
# skip (or fail under CI=true).
set -euo pipefail
packages=(gcc-avr avr-libc binutils-avr arduino-core-avr g++ simavr libsimavr-dev libelf-dev pkg-config prometheus chromium aravis-tools iproute2)

missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
    exit 0
fi
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "system-deps: not root or no apt-get; missing ${missing[*]} (hardware-simulation tests will skip)" >&2
    exit 0
fi
echo "system-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
