#!/usr/bin/env bash
# Installs the Debian packages the GLSL backend needs to run compute shaders headless (EGL and
# Mesa's llvmpipe) when they are missing, and Clang when no Clang is present (the tests check
# that the generated C keeps its bits under Clang too). Everything else comes from the package
# index. Without root or apt-get it only warns: those tests then skip with the reason (and fail
# in CI).
set -u
pkgs=(libegl1 libegl-mesa0 libgl1-mesa-dri)
command -v dpkg >/dev/null 2>&1 || { echo "system-deps: not a Debian system; install EGL, Mesa and Clang yourself"; exit 0; }
missing=()
for p in "${pkgs[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if ! command -v clang >/dev/null 2>&1 && ! compgen -G "/usr/bin/clang-[0-9]*" >/dev/null; then
  missing+=(clang)
fi
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null \
    || echo "system-deps: could not install ${missing[*]}; the GLSL backend or the Clang tests will be unavailable"
else
  echo "system-deps: missing ${missing[*]} (need root and apt-get); the GLSL backend or the Clang tests will be unavailable"
fi
exit 0
