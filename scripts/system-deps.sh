#!/usr/bin/env bash
# Installs the Debian packages that the tests need beyond the package index, those missing:
#   libegl1 libegl-mesa0 libgl1-mesa-dri  EGL and Mesa's llvmpipe, for GLSL compute shaders headless
#   chromium                              headless Chromium (SwiftShader), for the WebGL2 and Shadertoy tests
#   mesa-vulkan-drivers                   Mesa's lavapipe, a Vulkan CPU device, for the Vulkan GLSL test (wgpu)
#   ocl-icd-opencl-dev                    OpenCL headers and ICD loader, for the plain C OpenCL host of examples/embed
#   pocl-opencl-icd                       Debian's PoCL (LLVM 15): the pip PoCL's LLVM 14 cannot compile for CPUs
#                                         newer than it (an AMD Zen 5); sdflang uses the first device that builds
#   clang                                 only when no Clang is present (the generated C keeps its bits under Clang)
# It waits up to SDFLANG_APT_LOCK_WAIT seconds (default 600) for another apt-get or dpkg to release
# its locks, and exits non-zero when a package could not be installed, so that `make` writes no
# stamp and tries again next time. Without root or apt-get, or off Debian, it only warns: those
# tests then skip with the reason (and fail in CI).
set -u
pkgs=(libegl1 libegl-mesa0 libgl1-mesa-dri chromium mesa-vulkan-drivers ocl-icd-opencl-dev pocl-opencl-icd)
wait_s=${SDFLANG_APT_LOCK_WAIT:-600}
poll_s=${SDFLANG_APT_LOCK_POLL:-5}

say() { echo "system-deps: $*" >&2; }

have_clang() {
  command -v clang >/dev/null 2>&1 || compgen -c clang- | grep -qE '^clang-[0-9]+$'
}

if ! command -v dpkg >/dev/null 2>&1; then
  say "warning: not a Debian system; install EGL, Mesa (with its Vulkan drivers), Chromium and Clang yourself"
  exit 0
fi
missing=()
for p in "${pkgs[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
have_clang || missing+=(clang)
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  say "warning: missing ${missing[*]} (installing them needs root and apt-get); the GLSL backend, the WebGL2 test or the Clang tests will be unavailable"
  exit 0
fi

deadline=$((SECONDS + wait_s))
# apt CMD...: runs apt-get, again while another apt-get or dpkg holds a lock (the lists lock of
# `apt-get update`, the dpkg lock of `apt-get install`), until the deadline. Its output goes to
# stderr when it fails.
apt() {
  local out rc waited=0
  while :; do
    out=$(apt-get -o DPkg::Lock::Timeout=$((deadline > SECONDS ? deadline - SECONDS : 0)) "$@" 2>&1)
    rc=$?
    [ $rc -eq 0 ] && return 0
    if grep -qE 'Could not get lock|Unable to acquire the dpkg frontend lock|Unable to lock' <<<"$out" \
        && [ $SECONDS -lt $deadline ]; then
      [ $waited -eq 1 ] || say "another apt-get or dpkg holds a lock; waiting up to ${wait_s} s"
      waited=1
      sleep "$poll_s"
      continue
    fi
    printf '%s\n' "$out" >&2
    return $rc
  done
}

export DEBIAN_FRONTEND=noninteractive
say "installing ${missing[*]}"
if ! apt update -qq; then
  say "error: apt-get update failed; not installed: ${missing[*]}"
  exit 1
fi
if ! apt install -y -qq "${missing[@]}"; then
  say "error: apt-get install failed; not installed: ${missing[*]}"
  exit 1
fi
still=()
for p in "${missing[@]}"; do
  if [ "$p" = clang ]; then
    have_clang || still+=(clang)
  else
    dpkg -s "$p" >/dev/null 2>&1 || still+=("$p")
  fi
done
if [ ${#still[@]} -ne 0 ]; then
  say "error: apt-get install succeeded, but these are still missing: ${still[*]}"
  exit 1
fi
say "installed ${missing[*]}"
exit 0
