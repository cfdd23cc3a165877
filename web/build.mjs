// Bundle the page for the Python wheel: `npm run build` (after `npm ci`).
//
//   node build.mjs [--outdir DIR]     (default: ../tactar/_web, the package data; git-ignored)
//
// The page itself needs no build step: `tactar serve` in a checkout serves web/ as it is,
// with an import map into node_modules. A wheel has no node_modules, so this script makes a
// self-contained copy of the page:
//   - js/main.js and everything it imports, statically or dynamically (api.js + bench.js,
//     IWER for ?emulate=, the IWER DevUI), bundled by esbuild into ES modules: js/main.js
//     plus js/chunks/*.js loaded on demand. Bare specifiers resolve through the import map
//     of index.html, so the bundle holds exactly the files the checkout page loads (three,
//     iwer, @iwer/devui from node_modules, pinned by package-lock.json);
//   - index.html without the import map, loading the bundle;
//   - every other asset of web/ (css/, ...) copied as it is;
//   - THIRD_PARTY_LICENSES.txt (the licences of the npm packages in the bundle) and
//     bundle.json (what was bundled, at which versions).
// Nothing is fetched at run time: the bundle works on an offline LAN.

import { build, version as esbuildVersion } from "esbuild";
import { cpSync, existsSync, mkdirSync, readdirSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { dirname, join, relative, resolve, sep } from "node:path";
import { fileURLToPath } from "node:url";

const WEB = dirname(fileURLToPath(import.meta.url));
// web/ entries that are not copied into the bundle as they are
const NOT_ASSETS = new Set([
  "index.html", "js", "node_modules", "package.json", "package-lock.json", "build.mjs",
  "README.md", "dist",
]);

function parseArgs(argv) {
  let outdir = resolve(WEB, "..", "tactar", "_web");
  for (let i = 0; i < argv.length; i++) {
    if (argv[i] === "--outdir" && i + 1 < argv.length) outdir = resolve(argv[++i]);
    else if (argv[i].startsWith("--outdir=")) outdir = resolve(argv[i].slice("--outdir=".length));
    else throw new Error(`unknown argument ${argv[i]} (usage: node build.mjs [--outdir DIR])`);
  }
  return { outdir };
}

const IMPORT_MAP_RE = /[ \t]*<script type="importmap">([\s\S]*?)<\/script>[ \t]*\r?\n?/;

function importMap(html) {
  const m = IMPORT_MAP_RE.exec(html);
  if (!m) throw new Error("web/index.html has no <script type=\"importmap\">");
  return JSON.parse(m[1]).imports;
}

/** esbuild plugin: bare specifiers resolve exactly as the browser resolves them. */
function importMapPlugin(imports) {
  const exact = new Map();
  const prefixes = [];
  for (const [key, target] of Object.entries(imports)) {
    const path = resolve(WEB, target);
    if (key.endsWith("/")) prefixes.push([key, path]);
    else exact.set(key, path);
  }
  prefixes.sort((a, b) => b[0].length - a[0].length); // longest prefix wins, as in browsers
  return {
    name: "import-map",
    setup(b) {
      b.onResolve({ filter: /^[^./]/ }, (args) => {
        let path = exact.get(args.path);
        if (path === undefined) {
          const hit = prefixes.find(([key]) => args.path.startsWith(key));
          if (hit) path = join(hit[1], args.path.slice(hit[0].length));
        }
        if (path === undefined) {
          return { errors: [{ text: `"${args.path}" is not in the import map of index.html` }] };
        }
        if (!existsSync(path)) {
          return { errors: [{ text: `"${args.path}" -> ${path} is missing: run \`npm ci\` in web/` }] };
        }
        return { path };
      });
    },
  };
}

function bundledHtml(html) {
  let out = html.replace(IMPORT_MAP_RE, "");
  out = out.replace(/<!--\s*\n\s*Libraries come from web\/node_modules[\s\S]*?-->/,
    "<!--\n  Bundled by web/build.mjs: three.js and IWER are inside js/ (no import map, no\n" +
    "  node_modules). Nothing is loaded from a CDN.\n-->");
  out = out.replace("If the libraries are missing, run `npm ci` in web/ on the server.",
    "The bundled page is incomplete: reinstall tactar.");
  const entry = '<script type="module" src="./js/main.js"></script>';
  if (!out.includes(entry)) throw new Error(`web/index.html does not load ${entry}`);
  if (out.includes("importmap")) throw new Error("index.html still has an import map");
  return out;
}

function packageOf(input) {
  // "node_modules/@iwer/devui/build/x.js" -> "node_modules/@iwer/devui"
  const parts = input.split(/[\\/]/);
  const i = parts.lastIndexOf("node_modules");
  if (i < 0) return null;
  const n = parts[i + 1].startsWith("@") ? 3 : 2;
  return parts.slice(0, i + n).join("/");
}

function licences(inputs) {
  const pkgs = [...new Set(inputs.map(packageOf).filter((p) => p !== null))].sort();
  const found = {};
  let text = "Third-party software bundled into this page (from web/node_modules, pinned by\n" +
    "web/package-lock.json). Each package's licence follows.\n";
  for (const dir of pkgs) {
    const meta = JSON.parse(readFileSync(join(WEB, dir, "package.json"), "utf8"));
    found[meta.name] = meta.version;
    const file = readdirSync(join(WEB, dir)).find((f) => /^(licen[cs]e|copying)/i.test(f));
    text += `\n${"=".repeat(78)}\n${meta.name} ${meta.version} (${meta.license || "see below"})\n` +
      `${"=".repeat(78)}\n`;
    text += file ? readFileSync(join(WEB, dir, file), "utf8").trimEnd() + "\n"
      : `no licence file in the package; package.json says: ${meta.license}\n`;
  }
  return { text, packages: found };
}

async function main() {
  const { outdir } = parseArgs(process.argv.slice(2));
  if (outdir === WEB || WEB.startsWith(outdir + sep)) throw new Error(`refusing to write into ${outdir}`);
  const html = readFileSync(join(WEB, "index.html"), "utf8");
  const imports = importMap(html);

  rmSync(outdir, { recursive: true, force: true });
  mkdirSync(outdir, { recursive: true });
  const result = await build({
    absWorkingDir: WEB,
    entryPoints: { main: "js/main.js" },
    outdir: join(outdir, "js"),
    chunkNames: "chunks/[name]-[hash]",
    bundle: true,
    splitting: true, // dynamic imports (api.js, iwer, @iwer/devui) stay separate chunks
    format: "esm",
    platform: "browser",
    minify: true,
    legalComments: "eof",
    charset: "utf8",
    metafile: true,
    logLevel: "warning",
    plugins: [importMapPlugin(imports)],
  });

  writeFileSync(join(outdir, "index.html"), bundledHtml(html));
  for (const entry of readdirSync(WEB, { withFileTypes: true })) {
    if (NOT_ASSETS.has(entry.name) || entry.name.startsWith(".")) continue;
    cpSync(join(WEB, entry.name), join(outdir, entry.name), { recursive: true });
  }
  const inputs = Object.keys(result.metafile.inputs);
  const lic = licences(inputs);
  writeFileSync(join(outdir, "THIRD_PARTY_LICENSES.txt"), lic.text);
  const outputs = Object.entries(result.metafile.outputs)
    .map(([file, o]) => [relative(outdir, resolve(WEB, file)).split(sep).join("/"), o.bytes]);
  const info = {
    built_by: "web/build.mjs",
    esbuild: esbuildVersion,
    packages: lic.packages,
    sources: inputs.filter((f) => packageOf(f) === null).sort(),
    outputs: Object.fromEntries(outputs.sort()),
  };
  writeFileSync(join(outdir, "bundle.json"), JSON.stringify(info, null, 2) + "\n");
  const total = outputs.reduce((s, [, n]) => s + n, 0);
  console.log(`web/build.mjs: ${outputs.length} files, ${(total / 1024).toFixed(0)} KiB of JS -> ${outdir}`);
}

main().catch((err) => {
  console.error(`web/build.mjs: ${err && err.message ? err.message : err}`);
  process.exit(1);
});
