#!/usr/bin/env bash
# Builds the operator's browser UI into processes/operator/ui/dist (served by `operator run`,
# config/operator.toml [server] ui_dir): installs the locked packages from the npm registry
# (three.js, esbuild) with `npm ci`, bundles src/main.js with esbuild and copies index.html.
# The bundle is not versioned (dist/ and node_modules/ are ignored): run this after a checkout.
set -euo pipefail
cd "$(dirname "$0")"
npm ci --no-audit --no-fund
rm -rf dist
mkdir -p dist
npm run --silent build
cp src/index.html dist/index.html
echo "operator UI built: $(pwd)/dist ($(du -sh dist | cut -f1))"
