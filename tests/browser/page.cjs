// What the browser tests share: headless Chromium (Debian's /usr/bin/chromium) through
// playwright-core, the test's lines on stdin, one JSON line per phase on stdout, and what the
// monitor's page shows, read from the DOM.
"use strict";

const path = require("path");
const readline = require("readline");
const { chromium } = require(path.join(process.env.EYEGATE_NODE_MODULES, "playwright-core"));

const lines = readline.createInterface({ input: process.stdin });
const waiting = [];
lines.on("line", (line) => { const w = waiting.shift(); if (w) w(line.trim()); });
const nextLine = () => new Promise((resolve) => waiting.push(resolve));
const say = (phase, data) => console.log(JSON.stringify({ phase, ...data }));

const launch = () => chromium.launch({
  executablePath: "/usr/bin/chromium",
  args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync"],
});

const look = (page) => page.evaluate(() => {
  const d = (id) => document.getElementById(id);
  return {
    state: d("gate").dataset.state,
    title: d("gate-state").textContent,
    why: d("gate-why").textContent,
    seq: d("gate").dataset.seq,
    reasons: [...d("gate-reasons").children].map((li) => li.textContent),
    left: Number(d("camera-left").dataset.drawn),
    right: Number(d("camera-right").dataset.drawn),
    leftFrame: d("camera-left").dataset.frame,
    rightFrame: d("camera-right").dataset.frame,
    displacementEnd: d("plot-displacement").dataset.end,
    displacementSamples: Number(d("plot-displacement").dataset.samples),
    rotationEnd: d("plot-rotation").dataset.end,
    healthRows: d("health").children.length,
    events: d("events").children.length,
    controls: document.querySelectorAll("#operator-controls, [data-command]").length,
    signIn: !!d("signin"),
  };
});

// Milliseconds until what the page shows meets `shows`, read every 20 ms; null after `limitMs`.
const msUntil = async (page, shows, limitMs) => {
  const from = Date.now();
  while (Date.now() - from < limitMs) {
    if (shows(await look(page))) return Date.now() - from;
    await page.waitForTimeout(20);
  }
  return null;
};

module.exports = { nextLine, say, launch, look, msUntil };
