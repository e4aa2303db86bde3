// Keeps the monitor's page open in headless Chromium for `cargo xtask soak`, as a control
// room would, and says every 10 s what it has drawn (one JSON line each), until killed.
//
//   node watch.cjs URL
"use strict";

const path = require("path");
const { chromium } = require(path.join(process.env.EYEGATE_NODE_MODULES, "playwright-core"));

const url = process.argv[2];
const say = (phase, data) => console.log(JSON.stringify({ phase, ...data }));

async function main() {
  const browser = await chromium.launch({
    executablePath: "/usr/bin/chromium",
    args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync"],
  });
  const page = await browser.newPage({ viewport: { width: 1600, height: 1300 } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(e.message));
  const started = Date.now();
  await page.goto(url);
  for (;;) {
    const seen = await page.evaluate(() => {
      const d = (id) => document.getElementById(id);
      return {
        state: d("gate").dataset.state,
        left: Number(d("camera-left").dataset.drawn),
        right: Number(d("camera-right").dataset.drawn),
        displacementSamples: Number(d("plot-displacement").dataset.samples),
      };
    });
    say("seen", { ...seen, errors: errors.length, atMs: Date.now() - started });
    await page.waitForTimeout(10000);
  }
}

main().catch((e) => {
  say("error", { message: String(e && e.stack || e) });
  process.exit(1);
});
