#!/usr/bin/env node
// Builds dist/viewer.js: src/viewer.js with three.js, its GLTFLoader and
// OrbitControls bundled by esbuild into ONE classic script (an IIFE), because
// a page opened from disk (file://) may not load ES modules nor fetch().
// The built file is committed; `gaitstage run` embeds it into the report.
//   cd tools/viewer && npm ci && node build.mjs
import { build } from 'esbuild';
import { statSync } from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const outfile = path.join(here, 'dist/viewer.js');
await build({
  entryPoints: [path.join(here, 'src/viewer.js')],
  bundle: true,
  format: 'iife',
  minify: true,
  target: ['es2020'],
  legalComments: 'eof', // keeps three.js's MIT licence notice
  outfile,
  logLevel: 'warning',
});
const size = statSync(outfile).size;
console.log(`${path.relative(process.cwd(), outfile)}: ${size} bytes (${(size / 1024).toFixed(0)} KiB)`);
