#!/usr/bin/env bash
# Installs the Debian packages pushpick needs, only when one is missing:
#   libusb-1.0-0            Open3D's pybind module links against it
#   libgomp1, libgl1        Open3D (CPU) runtime
#   chromium-headless-shell browser tests of the viser dashboard
set -euo pipefail
pkgs=(libusb-1.0-0 libgomp1 libgl1 chromium-headless-shell)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing Debian packages: ${missing[*]}" >&2
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
