#!/usr/bin/env bash
# Packs what benchmarks/gpu_check.sh needs on a GPU machine that has no package registry: the Warp wheel, pydantic
# and what it needs, the exporters' packages (plyfile, meshio, usd-core) and tomli-w for the tests, as Python 3.12
# x86-64 wheels in one tar, cut into three equal pieces .gpu/w0, .gpu/w1 and .gpu/w2 (git-ignored), one per device
# call: a call carries at most 64 MiB, the working tree included. Prints the three calls to make.
# The machine's image already has numpy, tqdm, imageio, rich, pytest, pytest-timeout and hypothesis (device KINDS.md);
# VTK, pyvista and imageio-ffmpeg (the video, about 200 MiB more) are not carried, so the run there has no video.
# Usage, from the project root: benchmarks/gpu_pack.sh [--no-usd]
set -euo pipefail
root="$(git rev-parse --show-toplevel)"
cd "$root"
# the project's pins (pyproject.toml) and the versions its environment resolved for their dependencies
wheels=(warp-lang==1.19.0 pydantic==2.14.4 pydantic-core==2.50.5 annotated-types==0.8.0 typing-inspection==0.4.5
  typing-extensions==4.16.0 plyfile==1.1.5 meshio==5.3.5 tomli-w==1.2.0)
[ "${1:-}" = "--no-usd" ] || wheels+=(usd-core==26.11)
rm -rf .gpu && mkdir -p .gpu/dl
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 --platform manylinux_2_34_x86_64 -d .gpu/dl "${wheels[@]}" 2> >(grep -v 'is ignored' >&2)
tar -cf .gpu/bundle.tar -C .gpu/dl .
split -n 3 -d .gpu/bundle.tar .gpu/bundle.tar.
for i in 0 1 2; do mkdir -p ".gpu/w$i"; mv ".gpu/bundle.tar.0$i" ".gpu/w$i/"; done
sha256sum .gpu/bundle.tar | cut -d' ' -f1 > .gpu/w0/SHA256
git rev-parse --short HEAD > .gpu/w0/COMMIT
rm -rf .gpu/dl .gpu/bundle.tar
tree=$(git ls-files -z -co --exclude-standard | du -cb --files0-from=- 2>/dev/null | tail -1 | cut -f1)
for i in 0 1 2; do
  piece=$(du -sb ".gpu/w$i" | cut -f1)
  mib=$(( (tree + piece) / 1048576 ))
  echo ".gpu/w$i: $(( piece / 1048576 )) MiB; with the working tree $mib MiB of the 64 a call carries"
  [ "$mib" -lt 63 ] || echo "  too close to 64 MiB: pack again with --no-usd, or make the working tree smaller" >&2
done
cat <<CALLS
Device calls, one right after another (the machine goes back 30 s after a call, and the pieces with it):
  run(carry=[".gpu/w0"], timeout_s=60,  command="ls -la .gpu/w0; nvidia-smi")
  run(carry=[".gpu/w1"], timeout_s=60,  command="ls -la .gpu/w0 .gpu/w1")
  run(carry=[".gpu/w2"], timeout_s=600, command="bash benchmarks/gpu_check.sh --out \$OUT")
CALLS
