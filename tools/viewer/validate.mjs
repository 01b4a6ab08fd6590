#!/usr/bin/env node
// Validates a glTF file with the Khronos glTF-Validator (npm gltf-validator;
// runs offline). Prints one line "VALIDATOR RESULT {json}" with the counts
// and every error and warning; exit 0 without errors, 1 with errors, 2 when
// the file cannot be validated.
//   node validate.mjs FILE.glb
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import validator from 'gltf-validator';

const file = process.argv[2];
if (!file) {
  console.error('usage: node validate.mjs FILE.glb');
  process.exit(2);
}
const full = path.resolve(file);
try {
  const bytes = new Uint8Array(await readFile(full));
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(full),
    maxIssues: 0,
    writeTimestamp: false,
    externalResourceFunction: (uri) =>
      readFile(path.resolve(path.dirname(full), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
  const serious = messages.filter((m) => m.severity <= 1).map((m) => `${m.code} ${m.pointer || ''}: ${m.message}`);
  console.log('VALIDATOR RESULT ' + JSON.stringify({
    validator: report.validatorVersion, errors: numErrors, warnings: numWarnings, infos: numInfos, hints: numHints,
    issues: serious, info: report.info,
  }));
  process.exit(numErrors > 0 ? 1 : 0);
} catch (e) {
  console.error(`cannot validate ${full}: ${e}`);
  process.exit(2);
}
