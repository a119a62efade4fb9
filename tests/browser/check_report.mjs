// Opens OUT_DIR/report.html in headless Chromium and checks it, then validates
// OUT_DIR/model.glb (and OUT_DIR/planes/planes.glb where present) with the
// Khronos glTF validator.
//   node check_report.mjs OUT_DIR EXPECTED_IMAGES SCREENSHOT.png
import { chromium } from "playwright-core";
import validator from "gltf-validator";
import fs from "node:fs";
import path from "node:path";
import { pathToFileURL } from "node:url";

const [outDir, expected, shot] = process.argv.slice(2);
if (!outDir || !expected || !shot) {
  console.error("usage: node check_report.mjs OUT_DIR EXPECTED_IMAGES SCREENSHOT.png");
  process.exit(2);
}
const failures = [];
const check = (ok, what) => {
  console.log(`${ok ? "ok  " : "FAIL"} ${what}`);
  if (!ok) failures.push(what);
};

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  args: [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
  ],
});
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
  const errors = [];
  page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
  page.on("pageerror", (e) => errors.push(String(e)));
  page.on("request", (r) => {
    const u = r.url();
    if (!u.startsWith("file:") && !u.startsWith("data:")) errors.push(`network request: ${u}`);
  });
  await page.goto(pathToFileURL(path.resolve(outDir, "report.html")).href);
  await page.waitForFunction(() => window.parallaxViewer && window.parallaxViewer.drawn, null, { timeout: 20000 });
  const canvas = await page.evaluate(() => {
    const c = document.getElementById("viewer");
    return { w: c.width, h: c.height, drawn: window.parallaxViewer.drawnPixels() };
  });
  const frac = canvas.drawn / (canvas.w * canvas.h);
  check(canvas.drawn > 2000 && frac < 0.9,
    `3D canvas drew points: ${canvas.drawn} non-background pixels of ${canvas.w}x${canvas.h} (${(100 * frac).toFixed(1)} %)`);
  const rows = await page.$$eval("#image-table tbody tr", (rs) => rs.map((r) => r.querySelector("td.name").textContent));
  check(rows.length === Number(expected), `image table lists ${rows.length} images (expected ${expected})`);
  const registered = await page.$$eval("#image-table tbody tr.reg", (rs) => rs.length);
  check(registered > 0, `${registered} rows marked registered`);
  // Orbit with the mouse, then click a camera's table row: the panel shows it.
  const box = await page.locator("#viewer").boundingBox();
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.mouse.down();
  await page.mouse.move(box.x + box.width / 2 + 120, box.y + box.height / 2 + 30, { steps: 5 });
  await page.mouse.up();
  const after = await page.evaluate(() => window.parallaxViewer.drawnPixels());
  check(after > 2000, `canvas still drawn after orbiting (${after} pixels)`);
  await page.click("#image-table tbody tr[data-camera]");
  const name = (await page.textContent("#camera-info h3")) || "";
  check(rows.includes(name) && (await page.$("#camera-info img")) !== null,
    `camera panel shows ${name} with its thumbnail`);
  // Click on a camera in the 3D view: the panel shows that camera.
  await page.evaluate(() => window.scrollTo(0, 0));
  const last = await page.evaluate((current) => {
    const v = window.parallaxViewer;
    for (let k = document.querySelectorAll("tr[data-camera]").length - 1; k >= 0; k--) {
      if (v.cameraName(k) === current) continue;
      const s = v.cameraScreenPosition(k);
      const r = document.getElementById("viewer").getBoundingClientRect();
      if (s && s.x > r.left && s.x < r.right && s.y > Math.max(r.top, 0) && s.y < Math.min(r.bottom, window.innerHeight)) return { k, s, name: v.cameraName(k) };
    }
    return null;
  }, name);
  if (last) {
    await page.mouse.click(last.s.x, last.s.y);
    const picked = (await page.textContent("#camera-info h3")) || "";
    check(picked === last.name, `clicking camera ${last.name} in the 3D view selects it (panel: ${picked})`);
  } else {
    check(false, "a camera is visible in the 3D view");
  }
  const plotCount = await page.$$eval("svg.plot", (s) => s.length);
  check(plotCount >= 4, `${plotCount} SVG plots`);
  await page.evaluate(() => window.scrollTo(0, 0));
  await page.screenshot({ path: shot });
  console.log(`screenshot: ${shot}`);
  check(errors.length === 0, `no console errors or network requests${errors.length ? ": " + errors.join(" | ") : ""}`);
} finally {
  await browser.close();
}

// model.glb, and the planar model's planes.glb (textured planes, lines) where
// `parallax planes` made one.
for (const name of ["model.glb", path.join("planes", "planes.glb")]) {
  const glb = path.join(outDir, name);
  if (name !== "model.glb" && !fs.existsSync(glb)) continue;
  const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(glb)));
  const msgs = (report.issues.messages || []).filter((m) => m.severity <= 1).map((m) => `${m.code} ${m.pointer || ""} ${m.message}`);
  check(report.issues.numErrors === 0 && report.issues.numWarnings === 0,
    `glTF validator on ${name}: ${report.issues.numErrors} errors, ${report.issues.numWarnings} warnings${msgs.length ? ": " + msgs.slice(0, 5).join(" | ") : ""}`);
}

if (failures.length) {
  console.error(`${failures.length} check(s) failed`);
  process.exit(1);
}
console.log("browser test passed");
