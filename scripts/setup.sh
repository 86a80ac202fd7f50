#!/usr/bin/env bash
# endotwin set-up: idempotent, uses only the package registries.
#  - checks the Rust toolchain;
#  - fetches the ONNX Runtime shared library from the PyPI wheel onnxruntime==1.31.1 into
#    $ENDOTWIN_CACHE/onnxruntime (nothing is downloaded at build or run time);
# Prints the environment to use (ORT_DYLIB_PATH). Safe to run again: it skips what is there.
set -euo pipefail
CACHE="${ENDOTWIN_CACHE:-$HOME/.cache/endotwin}"
ORT_VERSION=1.31.1
ORT_DIR="$CACHE/onnxruntime-$ORT_VERSION"
ORT_LIB="$ORT_DIR/libonnxruntime.so.$ORT_VERSION"
mkdir -p "$CACHE"

command -v cargo >/dev/null || { echo "setup: cargo not found; install Rust (rustup) first" >&2; exit 1; }

if [ ! -f "$ORT_LIB" ]; then
  echo "setup: fetching ONNX Runtime $ORT_VERSION from PyPI" >&2
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  py=$(command -v python3 || command -v python)
  "$py" -m pip download --quiet --no-deps --only-binary=:all: "onnxruntime==$ORT_VERSION" -d "$tmp" >&2
  whl=$(ls "$tmp"/onnxruntime-*.whl | head -n 1)
  mkdir -p "$ORT_DIR"
  "$py" - "$whl" "$ORT_DIR" <<'PY'
import sys, zipfile, os
whl, out = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(whl) as z:
    for name in z.namelist():
        if name.startswith("onnxruntime/capi/libonnxruntime") and ".so" in name:
            target = os.path.join(out, os.path.basename(name))
            with z.open(name) as src, open(target + ".part", "wb") as dst:
                dst.write(src.read())
            os.replace(target + ".part", target)
PY
  [ -f "$ORT_LIB" ] || { echo "setup: $ORT_LIB missing after extracting $whl" >&2; exit 1; }
fi
# Mesa's GL (llvmpipe) wants a private runtime folder on headless machines.
XDG="${XDG_RUNTIME_DIR:-$CACHE/xdg-runtime}"
if [ ! -d "$XDG" ] || [ ! -w "$XDG" ]; then XDG="$CACHE/xdg-runtime"; fi
mkdir -p "$XDG" && chmod 700 "$XDG"
echo "export ORT_DYLIB_PATH=$ORT_LIB"
echo "export XDG_RUNTIME_DIR=$XDG"
