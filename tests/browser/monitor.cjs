// Drives the monitor's page in headless Chromium (Debian's /usr/bin/chromium) with
// playwright-core, for tests/tests/monitor_page.rs. It prints one JSON line per phase; the
// Rust test decides. Lines from the test on stdin: "stop" once the graph is being stopped,
// "review" once the recording is closed.
//
//   node monitor.cjs URL OPERATOR_KEY_HEX SCREENSHOT.png
"use strict";

const path = require("path");
const { nextLine, say, launch, look, msUntil } = require(path.join(__dirname, "page.cjs"));

const [url, operatorKey, screenshot] = process.argv.slice(2);

// For the error line: what the page showed and threw when a wait ran out.
let current = null;
const errors = [];
const ACTION_TIMEOUT_MS = 20000;

async function main() {
  const browser = await launch();
  const page = await browser.newPage({ viewport: { width: 1600, height: 1300 } });
  // Every action's own bound (fill, click, screenshot, evaluate): a step that runs out fails
  // with its name; the test's bounds per phase are past the sum of its steps' bounds.
  page.setDefaultTimeout(ACTION_TIMEOUT_MS);
  current = page;
  page.on("pageerror", (e) => errors.push(e.message));
  const started = Date.now();
  await page.goto(url);

  // Live: the first verdict, then what changes over three seconds.
  await page.waitForFunction(() => document.getElementById("gate").dataset.state !== "nodata", null, { timeout: 90000 });
  await page.waitForFunction(() => Number(document.getElementById("camera-left").dataset.drawn) > 0 &&
    Number(document.getElementById("camera-right").dataset.drawn) > 0, null, { timeout: 30000 });
  const first = await look(page);
  // Three seconds at least; on a starved machine (two CPU hogs beside the graph) until both
  // images, the plots and ten verdicts have moved, at most 20 s.
  const seqs = new Set(), states = new Set(), noData = [];
  let samples = 0;
  let later = first;
  const moved = (now) => now.left > first.left && now.right > first.right &&
    now.leftFrame !== first.leftFrame && now.rightFrame !== first.rightFrame &&
    now.displacementEnd !== first.displacementEnd && now.rotationEnd !== first.rotationEnd;
  while (samples < 200 && (samples < 30 || seqs.size < 10 || !moved(later))) {
    await page.waitForTimeout(100);
    const now = await look(page);
    samples += 1;
    if (now.seq) seqs.add(now.seq);
    states.add(now.state);
    if (now.state === "nodata") noData.push(now.why);
    later = now;
  }
  say("live", { first, later, distinctSeqs: seqs.size, states: [...states], samples, noData, atMs: Date.now() - started });

  // Read-only until an operator signs in with their own key.
  const readOnly = {
    ...(await look(page)),
    // The server refuses a command without a signed-in operator, whatever the page shows.
    commandStatus: await page.evaluate(async () => (await fetch("/api/command", {
      method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify({ command: "arm" }),
    })).status),
    sessionStatus: await page.evaluate(async () => (await fetch("/api/session/start", {
      method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify({ treatment_s: 5 }),
    })).status),
    sessionShown: await page.evaluate(() => !document.getElementById("session").hidden),
  };
  // The room's operator (keys/operators/operator.key): a wrong key first.
  await page.fill("#signin-name", "operator");
  await page.fill("#signin-key", "00".repeat(32));
  await page.click("#signin");
  await page.waitForFunction(() => document.getElementById("signin-note").textContent !== "", null, { timeout: 5000 });
  const refused = { ...(await look(page)), note: await page.textContent("#signin-note") };
  await page.fill("#signin-key", operatorKey);
  await page.click("#signin");
  await page.waitForSelector("#operator-controls", { timeout: 10000 });
  const signedIn = await look(page);
  await page.click("[data-command=set_reference]");
  // Beside two CPU hogs the page, Chromium and the graph share two cores: 5 s was too short
  // for the command's event to show (2026-12-23); waiting on it costs nothing when quick.
  const logged = await page.waitForFunction(() => [...document.querySelectorAll("#events li")]
    .some((li) => li.textContent.includes("operator operator: sent set_reference")), null, { timeout: 30000 })
    .then(() => true, () => false);
  const answered = await page.waitForFunction(() => [...document.querySelectorAll("#events li")]
    .some((li) => li.className === "CommandAccepted" || li.className === "CommandRejected"), null, { timeout: 30000 })
    .then(() => true, () => false);
  await page.screenshot({ path: screenshot, fullPage: true });
  await page.click("#signout");
  await page.waitForSelector("#signin", { timeout: 10000 });
  const signedOut = await look(page);
  say("operator", { readOnly, refused, signedIn, logged, answered, signedOut, atMs: Date.now() - started });

  // A treatment session from the page: signed in again, started, every question answered
  // yes as it comes, to its close (the test's bound is the backstop: 200 s here).
  const sessionFrom = Date.now();
  await page.fill("#signin-name", "operator");
  await page.fill("#signin-key", operatorKey);
  await page.click("#signin");
  await page.waitForSelector("#session:not([hidden])", { timeout: 10000 });
  await page.fill("#session-treatment-s", "5");
  await page.check("#session-no-subject");
  await page.click("#session-start");
  await page.waitForFunction(() => document.getElementById("session").dataset.state === "running", null, { timeout: 10000 });
  const questions = [];
  while (Date.now() - sessionFrom < 200000) {
    const now = await page.evaluate(() => ({
      state: document.getElementById("session").dataset.state,
      asked: !document.getElementById("session-question").hidden && !document.getElementById("session-yes").disabled,
      question: document.getElementById("session-question-text").textContent,
    }));
    if (now.state !== "running") break;
    if (now.asked && questions[questions.length - 1] !== now.question) {
      questions.push(now.question);
      await page.click("#session-yes");
    }
    await page.waitForTimeout(200);
  }
  // The session's own signed steps, as the bus brought them back to the page.
  const closed = await page.waitForFunction(() => [...document.querySelectorAll("#events li")]
    .some((li) => /session [0-9a-f]+: close: DONE/.test(li.textContent)), null, { timeout: 10000 })
    .then(() => true, () => false);
  const sessionShot = screenshot.replace(/\.png$/, "-session.png");
  await page.screenshot({ path: sessionShot, fullPage: true });
  const ran = await page.evaluate(() => ({
    state: document.getElementById("session").dataset.state,
    shown: document.getElementById("session-state").textContent,
    lines: document.getElementById("session-lines").textContent,
    startedEvent: [...document.querySelectorAll("#events li")]
      .some((li) => li.textContent.includes("operator operator: started a treatment session")),
  }));
  await page.click("#signout");
  await page.waitForSelector("#signin", { timeout: 10000 });
  say("session", { ...ran, questions, closed, sessionMs: Date.now() - sessionFrom });

  // A hung arbiter (stopped, its liveliness kept): silence alone turns the page to NO DATA.
  say("ready-for-hang", {});
  await nextLine();
  const hungMs = await msUntil(page, (now) => now.state === "nodata", 10000);
  say("hung", { noDataMs: hungMs, shown: await look(page) });
  await nextLine();
  const resumedMs = await msUntil(page, (now) => now.state !== "nodata", 20000);
  say("resumed", { resumedMs, shown: await look(page) });

  // Stopping the graph: NO DATA within a second.
  say("ready-for-stop", {});
  await nextLine();
  const noDataMs = await msUntil(page, (now) => now.state === "nodata", 5000);
  say("stopped", { noDataMs, shown: await look(page) });

  // Review of the recording just made.
  const recording = await nextLine();
  const reviewFrom = Date.now();
  await page.click("#tab-review");
  await page.waitForFunction(() => document.getElementById("recordings").options.length > 0, null, { timeout: 10000 });
  await page.selectOption("#recordings", recording);
  await page.click("#review-open");
  await page.waitForFunction(() => !document.getElementById("scrub").disabled, null, { timeout: 120000 });
  const box = await page.locator("#timeline").boundingBox();
  await page.mouse.click(box.x + box.width * 0.8, box.y + box.height / 2);
  await page.waitForFunction(() => document.getElementById("review-gate-state").textContent.startsWith("RECORDED: BEAM") &&
    Number(document.getElementById("review-camera-left").dataset.drawn) > 0 &&
    Number(document.getElementById("review-camera-right").dataset.drawn) > 0, null, { timeout: 20000 })
    .catch(() => {});
  const reviewed = await page.evaluate(() => ({
    status: document.getElementById("review-status").textContent,
    gate: document.getElementById("review-gate-state").textContent,
    time: document.getElementById("review-time").textContent,
    left: Number(document.getElementById("review-camera-left").dataset.drawn),
    right: Number(document.getElementById("review-camera-right").dataset.drawn),
    samples: Number(document.getElementById("review-plot-displacement").dataset.samples),
    segments: review.status && review.status.segments.length,
  }));
  await page.screenshot({ path: screenshot.replace(/\.png$/, "-review.png"), fullPage: true });
  say("review", { reviewed, errors, reviewMs: Date.now() - reviewFrom });
  await browser.close();
}

main().catch(async (e) => {
  const shown = current ? await look(current).catch((x) => String(x)) : null;
  say("error", { error: String(e && e.stack || e), shown, errors });
  process.exit(1);
});
