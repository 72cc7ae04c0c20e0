#!/usr/bin/env bash
# The GPU check on the device machine: installs the wheels that benchmarks/gpu_pack.sh cut into .gpu/w0..w2 (or the
# Warp wheel that split-warp-wheel.sh cut there) into /tmp/sphcloth-site with pip --no-index, checks that the
# packages every part needs import, then runs benchmarks/gpu_check.py with the arguments given (see its docstring).
# Installs once per machine: a rerun on the same warm machine goes straight to the check.
# Usage, from anywhere: bash benchmarks/gpu_check.sh --out $OUT [--parts ...] [--budget S]
# PYTHON picks the interpreter (default python3: on the device image, the one with numpy and pytest).
set -uo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
py="${PYTHON:-python3}"
site=/tmp/sphcloth-site
wheels=/tmp/sphcloth-wheels
if ! "$py" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))'; then
  echo "gpu_check.sh: $py is not Python 3.12, which the packed wheels are for: using its own packages" >&2
elif [ ! -f "$site/.installed" ] && { [ -e .gpu/w0/SHA256 ] || [ -e .gpu/w0/NAME ]; }; then
  rm -rf "$wheels" && mkdir -p "$wheels"
  if [ -e .gpu/w0/SHA256 ]; then
    pieces=(.gpu/w0/bundle.tar.00 .gpu/w1/bundle.tar.01 .gpu/w2/bundle.tar.02)
    for p in "${pieces[@]}"; do [ -f "$p" ] || { echo "gpu_check.sh: $p is missing: carry .gpu/w0, w1, w2" >&2; exit 3; }; done
    sum=$(cat "${pieces[@]}" | sha256sum | cut -d' ' -f1)
    [ "$sum" = "$(cat .gpu/w0/SHA256)" ] || { echo "gpu_check.sh: the pieces do not make the packed tar" >&2; exit 3; }
    cat "${pieces[@]}" | tar -x -C "$wheels" || exit 3
  else  # split-warp-wheel.sh: the Warp wheel alone
    cat .gpu/w0/part-00 .gpu/w1/part-01 .gpu/w2/part-02 > "$wheels/$(cat .gpu/w0/NAME)" || exit 3
  fi
  "$py" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$site" "$wheels"/*.whl \
    || exit 3
  touch "$site/.installed"
fi
if [ -f "$site/.installed" ]; then
  export PYTHONPATH="$site:$root/src"
else
  export PYTHONPATH="$root/src${PYTHONPATH:+:$PYTHONPATH}"
fi
if [ -z "${SPHCLOTH_COMMIT:-}" ]; then
  SPHCLOTH_COMMIT="$(git rev-parse --short HEAD 2>/dev/null || cat .gpu/w0/COMMIT 2>/dev/null || echo unknown)"
fi
export SPHCLOTH_COMMIT PYTHONUNBUFFERED=1
"$py" -c "import warp, numpy, pydantic, tqdm, sphcloth" || { echo "gpu_check.sh: a package every part needs is missing" >&2; exit 4; }
exec "$py" benchmarks/gpu_check.py "$@"
