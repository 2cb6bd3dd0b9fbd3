// Validate a glTF 2.0 file with the Khronos glTF validator (the gltf-validator npm
// package); prints its report as JSON: node tests/gltf_validate.js FILE
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

const file = process.argv[2];
const data = new Uint8Array(fs.readFileSync(file));
validator.validateBytes(data, {
    uri: path.basename(file),
    maxIssues: 200,
    externalResourceFunction: () => Promise.reject(new Error("no external resources")),
}).then((report) => {
    console.log(JSON.stringify(report));
}).catch((err) => {
    console.error(String(err));
    process.exit(1);
});
