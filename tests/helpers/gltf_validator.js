// Validate GLB files with the Khronos glTF-Validator: prints one JSON line per file
// {"path": ..., "errors": N, "messages": [...]}. Run by tests/helpers in conftest.py.
const fs = require("fs");
const validator = require(process.env.GLTF_VALIDATOR || "gltf-validator");

(async () => {
  for (const path of process.argv.slice(2)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(path)));
    const messages = report.issues.messages.filter((m) => m.severity === 0).map((m) => `${m.code}: ${m.message} (${m.pointer || ""})`);
    console.log(JSON.stringify({ path, errors: report.issues.numErrors, warnings: report.issues.numWarnings, messages }));
  }
})().catch((e) => { console.error(e); process.exit(2); });
