#!/usr/bin/env bash
# Packs this machine's jax/jaxlib version for the device machine's Python 3.12 into .jaxwhl/
# (ignored by git), small enough to carry (the device tool carries 64 MiB; the jaxlib wheel is
# 85 MB, stripped and xz-packed about 46 MB). The device image has another jax (0.11): the
# pinned runs' key names the jaxlib, so checking them on the device's CPU needs this one.
# Here, once, with the venv active:  bash experiments/jaxlib_for_device.sh   (about 4 minutes)
# There:       mkdir -p /tmp/site && tar -xJf .jaxwhl/jaxlib.tar.xz -C /tmp/site &&
#              python3 -m pip install -q --no-index --no-deps --target /tmp/site .jaxwhl/jax-*.whl
#              export PYTHONPATH=/tmp/site:$PWD JAX_PLATFORMS=cpu
#              python3 experiments/pin_portability.py
set -euo pipefail
cd "$(dirname "$0")/.."
version=$(python3 -c "import jaxlib; print(jaxlib.__version__)") || {
  echo "jaxlib_for_device.sh: no jaxlib in python3: activate the project's venv first" >&2; exit 2; }
grep -qx '/.jaxwhl/' .git/info/exclude 2>/dev/null || echo '/.jaxwhl/' >> .git/info/exclude
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_27_x86_64 --platform manylinux2014_x86_64 -d "$work" \
  "jaxlib==$version" "jax==$version"
mkdir -p .jaxwhl "$work/x"
rm -f .jaxwhl/*
mv "$work"/jax-*.whl .jaxwhl/
(cd "$work/x" && unzip -q "$work"/jaxlib-*.whl && find . -name '*.so' -exec strip --strip-unneeded {} +)
tar -C "$work/x" -cf - . | xz -9 -T0 > .jaxwhl/jaxlib.tar.xz
ls -la .jaxwhl && du -sh .jaxwhl
