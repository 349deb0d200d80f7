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
# The ONNX Runtime library for the model-backed stages (loaded at run time; tests use it on
# the tiny models in tests/data/onnx). Python's wheel ships libonnxruntime.so.
# Python optuna is for the tests and benches only (journal interop, TPE comparison), never
# the product.
if ! python3 -c "import onnxruntime, optuna" >/dev/null 2>&1; then
  if ! python3 -m pip --version >/dev/null 2>&1; then
    sudo=""; [ "$(id -u)" -ne 0 ] && sudo="sudo"
    $sudo apt-get install -y -qq python3-pip >/dev/null
  fi
  python3 -m pip install -q onnxruntime==1.31.1 "optuna>=5,<6" 2>/dev/null \
    || python3 -m pip install -q --break-system-packages onnxruntime==1.31.1 "optuna>=5,<6"
fi
echo "setup: Vulkan driver present ($(ls /usr/share/vulkan/icd.d/ 2>/dev/null | tr '\n' ' '))"
