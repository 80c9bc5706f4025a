// Bundle the dashboard's page scripts (web/src) with uPlot into web/static/vendor.
// Run by `npm run build` (scripts/setup does it). The output is not committed.
import { build } from "esbuild";
import { copyFileSync, mkdirSync } from "node:fs";

const out = "static/vendor";
mkdirSync(out, { recursive: true });
await build({
  entryPoints: ["src/login.js", "src/robots.js", "src/robot.js", "src/live.js", "src/sessions.js", "src/review.js",
    "src/subject.js", "src/subjects.js", "src/admin.js", "src/account.js"],
  bundle: true,
  format: "esm",
  target: "es2022",
  minify: true,
  sourcemap: true,
  outdir: out,
  logLevel: "warning",
});
copyFileSync("node_modules/uplot/dist/uPlot.min.css", `${out}/uPlot.min.css`);
// Swagger UI for /docs (server/http/api_docs.py): 5.x, which reads the OpenAPI 3.1 document
// FastAPI writes (4.x says "Unable to render this definition").
mkdirSync(`${out}/swagger-ui`, { recursive: true });
for (const name of ["swagger-ui.css", "swagger-ui-bundle.js", "swagger-ui-standalone-preset.js",
  "favicon-32x32.png"]) {
  copyFileSync(`node_modules/swagger-ui-dist/${name}`, `${out}/swagger-ui/${name}`);
}
console.log(`talus web: bundled into web/${out}`);
