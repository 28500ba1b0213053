#!/usr/bin/env bash
# Bundles the browser page into OUT (default build/web): the page's own files
# from client/web/src, three.js and @pixiv/three-vrm from the npm registry (pinned in
# package-lock.json; installed into client/web/node_modules, nothing from a
# CDN at run time). `undriven web` serves OUT.
#   client/web/build.sh [OUT]
set -euo pipefail
cd "$(dirname "$0")"
OUT="${1:-../../build/web}"
if ! command -v npm >/dev/null; then
  echo "web: npm is not installed (deploy/install-deps.sh installs Node.js and npm)" >&2
  exit 1
fi
# npm ci when nothing is installed yet or the lock changed since.
if [ ! -f node_modules/.package-lock.json ] || [ package-lock.json -nt node_modules/.package-lock.json ]; then
  npm ci --no-audit --no-fund --loglevel=error
fi
mkdir -p "$OUT/three/addons/loaders" "$OUT/three/addons/utils" "$OUT/three/addons/controls" "$OUT/three-vrm"
cp src/index.html src/style.css src/*.js "$OUT/"
cp node_modules/three/build/three.module.js node_modules/three/build/three.core.js "$OUT/three/"
cp node_modules/three/LICENSE "$OUT/three/LICENSE"
# The addons the page imports (GLTFLoader for VRM files, OrbitControls) and theirs.
cp node_modules/three/examples/jsm/loaders/GLTFLoader.js "$OUT/three/addons/loaders/"
cp node_modules/three/examples/jsm/utils/BufferGeometryUtils.js \
   node_modules/three/examples/jsm/utils/SkeletonUtils.js "$OUT/three/addons/utils/"
cp node_modules/three/examples/jsm/controls/OrbitControls.js "$OUT/three/addons/controls/"
# @pixiv/three-vrm: one ES module that imports only 'three' (the import map's).
cp node_modules/@pixiv/three-vrm/lib/three-vrm.module.js "$OUT/three-vrm/"
cp node_modules/@pixiv/three-vrm/LICENSE "$OUT/three-vrm/LICENSE"
echo "web: page built in $(cd "$OUT" && pwd)"
