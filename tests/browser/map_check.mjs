// Drives headless Chromium through the live map as a user would, and prints what it saw as one
// JSON object:
//   node tests/browser/map_check.mjs URL SCREENSHOT.png PROFILE_DIR [full|load]
// "load" stops once the page has loaded its data (for the API-key checks). The pytest test
// (tests/api/test_map_page.py) starts the server and checks the figures.
import { chromium } from "playwright-core";

const [url, screenshot, profile, mode = "full"] = process.argv.slice(2);
const STEP_MS = 180_000;
// The README's two agents: open water, far enough apart to get paths of their own.
const AGENTS = [
  { lat: 25.5, lon: -86.5 },
  { lat: 24.5, lon: -84.0 },
];

const context = await chromium.launchPersistentContext(profile, {
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  viewport: { width: 1440, height: 900 },
  args: [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
  ],
});
const result = { errors: [], requests: [] };
class Done extends Error {}
try {
  const page = context.pages()[0] || (await context.newPage());
  page.setDefaultTimeout(STEP_MS);
  page.on("console", (message) => {
    if (message.type() === "error") result.errors.push(`console: ${message.text()}`);
  });
  page.on("pageerror", (error) => result.errors.push(`page: ${error.message}`));
  page.on("requestfailed", (request) => result.errors.push(`request failed: ${request.url()}`));
  page.on("request", (request) => result.requests.push(request.url()));

  await page.goto(url, { waitUntil: "load" });
  await page.waitForSelector("#map[data-state=ready]");
  const mapData = () => page.$eval("#map", (el) => ({ ...el.dataset }));
  result.loaded = await mapData();
  result.waypointMarkers = await page.locator("path.waitr-waypoint").count();
  result.activeMarkers = await page.locator("path.waitr-waypoint.active").count();
  result.coastPaths = await page.locator(".leaflet-land-pane path").count();
  result.frameLabel = await page.textContent("#frame-label");
  result.message = await page.$$eval(".message", (boxes) => boxes.map((b) => b.textContent).join(" | "));
  if (mode === "load") throw new Done();

  // Place the agents by clicking the map where they are.
  const box = await page.locator("#map").boundingBox();
  for (const agent of AGENTS) {
    const point = await page.evaluate(
      ([lat, lon]) => window.waitrMap.latLngToContainerPoint([lat, lon]),
      [agent.lat, agent.lon],
    );
    await page.mouse.click(box.x + point.x, box.y + point.y);
  }
  result.agentRows = await page.locator("#agents tbody tr[data-agent]").count();
  await page.selectOption("#planner", "waitr");
  await page.fill("#horizon", "6");
  await page.click("#submit");
  await page.waitForFunction(
    () => Number(document.getElementById("map").dataset.paths) >= 2 || document.querySelector(".message"),
  );
  result.message = await page.$$eval(".message", (boxes) => boxes.map((b) => b.textContent).join(" | "));
  result.afterPlan = await mapData();
  result.pathLines = await page.locator("path.waitr-path").count();
  result.stepMarkers = await page.locator("path.waitr-step").count();
  result.summaryRows = await page.locator("#plan-summary tbody tr").count();
  result.planListed = await page.locator("#plans li[data-plan]").count();

  // Move the slider with the keyboard, as a user would: two frames on.
  const before = (await mapData()).frame;
  await page.focus("#frame");
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("ArrowRight");
  await page.waitForFunction(
    (old) => {
      const el = document.getElementById("map");
      return el.dataset.frame !== old && el.dataset.loading === "false";
    },
    before,
  );
  result.frameBefore = before;
  result.frameAfter = (await mapData()).frame;
  result.frameLabelAfter = await page.textContent("#frame-label");
  result.nowCircles = await page.locator("path.waitr-observation.now").count();
  result.eventCellsShown = await page.textContent("#counts");

  await page.click("#compare");
  await page.waitForFunction(() => ["ready", "failed"].includes(document.getElementById("map").dataset.comparison));
  result.comparison = await page.$$eval("#comparison-table tr", (rows) =>
    rows.map((row) => Array.from(row.children, (cell) => cell.textContent.trim())),
  );
  result.message = await page.$$eval(".message", (boxes) => boxes.map((b) => b.textContent).join(" | "));

  // The panel scrolled to the comparison, the map with the plan at the slider's frame.
  await page.$eval("#comparison", (el) => el.scrollIntoView({ block: "end" }));
  await page.screenshot({ path: screenshot });
  result.screenshot = screenshot;

  // A plan made elsewhere, found through its holds and loaded by its id.
  await page.click("#find-held");
  await page.waitForSelector("#held li");
  result.heldPlans = await page.$$eval("#held li[data-held-plan]", (items) => items.map((li) => li.dataset.heldPlan));
  if (result.heldPlans.length) {
    await page.click("#held li[data-held-plan] button");
    await page.waitForFunction(() => document.getElementById("map").dataset.plans === "2");
    result.afterLoad = await mapData();
  }
} catch (error) {
  if (!(error instanceof Done)) result.failure = String(error && error.stack ? error.stack : error);
} finally {
  await context.close();
}
console.log(JSON.stringify(result));
