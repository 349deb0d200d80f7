#!/usr/bin/env bash
# Installs what partpose needs on a fresh Debian/Ubuntu machine beyond the Rust toolchain:
# a Vulkan driver. Without a GPU that is Mesa's lavapipe (Vulkan on the CPU). Idempotent.
set -euo pipefail
have_vulkan_driver() {
  ls /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json >/dev/null 2>&1
}
if ! have_vulkan_driver || ! ldconfig -p | grep -q libvulkan.so.1; then
  sudo=""
  [ "$(id -u)" -ne 0 ] && sudo="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update -qq
  $sudo apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
fi
echo "setup: Vulkan driver present ($(ls /usr/share/vulkan/icd.d/ 2>/dev/null | tr '\n' ' '))"
