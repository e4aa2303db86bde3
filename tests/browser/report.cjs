// The treatment report opened as a physicist would: a file in headless Chromium. Prints one
// JSON line with its sections, plots and figures as the page shows them, and writes a
// screenshot of the whole page and a PDF print of it when asked.
// node report.cjs REPORT.html [SCREENSHOT.png] [PRINT.pdf]
"use strict";

const { say, launch } = require("./page.cjs");

(async () => {
  const [file, screenshot, pdf] = process.argv.slice(2);
  const browser = await launch();
  try {
    const page = await browser.newPage({ viewport: { width: 1000, height: 900 } });
    const errors = [];
    page.on("pageerror", (e) => errors.push(String(e)));
    page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
    await page.goto("file://" + file);
    const shown = await page.evaluate(() => ({
      title: document.title,
      sections: [...document.querySelectorAll("h2")].map((h) => h.id),
      plots: document.querySelectorAll("svg").length,
      beamOn: (document.getElementById("beam-on") || {}).textContent || "",
      inhibitRows: document.querySelectorAll("#inhibits tr").length - 1,
      sessionSteps: [...document.querySelectorAll("#session tr")].slice(1)
        .map((tr) => [...tr.children].slice(3, 5).map((td) => td.textContent)),
      damaged: !!document.getElementById("damaged"),
      text: document.body.innerText,
    }));
    if (screenshot) await page.screenshot({ path: screenshot, fullPage: true });
    if (pdf) await page.pdf({ path: pdf, format: "A4", printBackground: true });
    say("shown", { ...shown, errors });
  } catch (e) {
    say("error", { error: String(e) });
  } finally {
    await browser.close();
  }
})();
