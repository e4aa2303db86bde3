// The monitor's page as the control room sees it, for tests/tests/clinic.rs: over HTTPS from
// the control PC's namespace, an operator signing in with their password. It prints one JSON
// line per phase; the Rust test decides. Lines from the test on stdin: "cut" once the control
// link is cut, "restored" once it is up again, then the name of a recording of the treatment
// PC to review.
//
//   node control_room.cjs URL OPERATOR PASSWORD
"use strict";

const path = require("path");
const { nextLine, say, launch, look, msUntil } = require(path.join(__dirname, "page.cjs"));

const [url, operator, password] = process.argv.slice(2);

let current = null;
const errors = [];

// p50, p99 and max of a list of milliseconds.
const spread = (ms) => {
  const sorted = [...ms].sort((a, b) => a - b);
  const at = (q) => sorted.length ? sorted[Math.min(sorted.length - 1, Math.floor(q * sorted.length))] : null;
  return { n: sorted.length, p50: at(0.5), p99: at(0.99), max: sorted.length ? sorted[sorted.length - 1] : null };
};

async function main() {
  const browser = await launch();
  // The page's certificate is the control PC's, of the clinic's lab CA, which this browser
  // does not hold: the test checks it with curl against that CA; here the page is what counts.
  const context = await browser.newContext({ ignoreHTTPSErrors: true, viewport: { width: 1600, height: 1300 } });
  const page = await context.newPage();
  page.setDefaultTimeout(20000);
  current = page;
  page.on("pageerror", (e) => errors.push(e.message));
  await page.goto(url);

  // Nothing of the room before signing in; the operator's password signs in.
  await page.waitForSelector("#signin", { timeout: 30000 });
  const before = await look(page);
  await page.fill("#signin-name", operator);
  await page.fill("#signin-key", password);
  await page.click("#signin");
  await page.waitForSelector("#operator-controls", { timeout: 30000 });
  await page.waitForFunction(() => document.getElementById("gate").dataset.state !== "nodata", null, { timeout: 60000 });
  await page.waitForFunction(() => Number(document.getElementById("camera-left").dataset.drawn) > 0 &&
    Number(document.getElementById("camera-right").dataset.drawn) > 0, null, { timeout: 60000 });

  // How late the verdicts and the previews are shown: realtime at the page against the
  // arbiter's stamp and the frame's capture (the namespaces share one clock).
  await page.evaluate(() => {
    window.lateness = { gate: [], preview: [] };
    const gate = document.getElementById("gate");
    let count = gate.dataset.count;
    new MutationObserver(() => {
      if (gate.dataset.count !== count) {
        count = gate.dataset.count;
        window.lateness.gate.push(Date.now() - Number(gate.dataset.producedMs));
      }
    }).observe(gate, { attributes: true, attributeFilter: ["data-count"] });
    for (const camera of ["left", "right"]) {
      const canvas = document.getElementById("camera-" + camera);
      new MutationObserver(() => window.lateness.preview.push(Date.now() - Number(canvas.dataset.captureMs)))
        .observe(canvas, { attributes: true, attributeFilter: ["data-drawn"] });
    }
  });
  await page.waitForTimeout(5000);
  const lateness = await page.evaluate(() => window.lateness);
  // What the page shows when it shows a verdict: beside CPU hogs the page is starved past its
  // 0.5 s of silence, and it truthfully reads NO DATA much of the time (verdicts 2.5 s late
  // at p50 once, 2026-12-24). Read every 100 ms until a verdict shows, at most 30 s.
  let shown = await look(page);
  for (let i = 0; i < 300 && shown.state === "nodata"; i++) {
    await page.waitForTimeout(100);
    shown = await look(page);
  }
  say("live", { before, shown, gateMs: spread(lateness.gate), previewMs: spread(lateness.preview) });

  // The control link cut: NO DATA; back: the page recovers by itself.
  say("ready-for-cut", {});
  await nextLine();
  const noDataMs = await msUntil(page, (now) => now.state === "nodata", 5000);
  say("cut", { noDataMs, shown: await look(page) });
  await nextLine();
  const drawn = (await look(page)).left;
  const recoveredMs = await msUntil(page, (now) => now.state !== "nodata" && now.left > drawn, 90000);
  say("recovered", { recoveredMs, shown: await look(page) });

  // A recording of the treatment PC, reviewed here: fetched over the bus, then indexed.
  const recording = await nextLine();
  const reviewFrom = Date.now();
  await page.click("#tab-review");
  await page.waitForFunction((name) => [...document.getElementById("recordings").options].some((o) => o.value === name),
    recording, { timeout: 30000 });
  const listed = await page.evaluate(() => [...document.getElementById("recordings").options].map((o) => o.textContent));
  await page.selectOption("#recordings", recording);
  await page.click("#review-open");
  await page.waitForFunction(() => !document.getElementById("scrub").disabled, null, { timeout: 120000 });
  const status = await page.textContent("#review-status");
  say("review", { listed, status, errors, reviewMs: Date.now() - reviewFrom });
  await browser.close();
}

main().catch(async (e) => {
  const shown = current ? await look(current).catch((x) => String(x)) : null;
  // The nodes' health as the page lists it (the monitor's own counts its late and refused).
  const health = current ? await current.evaluate(() => document.getElementById("health").innerText).catch((x) => String(x)) : null;
  say("error", { error: String(e && e.stack || e), shown: { ...shown, health }, errors });
  process.exit(1);
});
