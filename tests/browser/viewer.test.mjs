// The viewer page in a real headless Chromium (Debian's), against a real server with the
// bundled models: scripts/browser-test starts both and sets SCENECAST_URL.
//   SCREENSHOT=docs/viewer.png also writes the README's screenshot.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { chromium } from "playwright-core";

const BASE = process.env.SCENECAST_URL;
assert.ok(BASE, "SCENECAST_URL is not set (run scripts/browser-test)");

let browser;
before(async () => {
  browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    args: [
      "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync",
    ],
  });
});
after(async () => browser && (await browser.close()));

// A page on /viewer that fails the test on a script error or on any request leaving the server.
async function open() {
  const page = await browser.newPage({ viewport: { width: 1500, height: 760 } });
  const problems = [];
  page.on("pageerror", (e) => problems.push(`page error: ${e.message}`));
  page.on("request", (r) => {
    if (!r.url().startsWith(BASE)) problems.push(`request outside the server: ${r.url()}`);
  });
  await page.goto(`${BASE}/viewer`);
  return { page, problems };
}

async function predict(page) {
  const response = page.waitForResponse((r) => r.url() === `${BASE}/predict`);
  await page.click("#predict");
  const r = await response;
  await page.waitForFunction(() => ["done", "error"].includes(document.body.dataset.state));
  let sent = null;
  try { sent = JSON.parse(r.request().postData()); } catch (_) { /* posted as typed */ }
  return { status: r.status(), body: await r.json(), sent };
}

test("the page loads with the examples and the model version", async () => {
  const { page, problems } = await open();
  assert.equal(await page.title(), "scenecast viewer");
  const options = await page.$$eval("#example option", (os) => os.map((o) => o.value));
  assert.deepEqual(options, ["request.json (1 target)", "request16.json (16 targets)"]);
  const body = JSON.parse(await page.inputValue("#body"));
  assert.equal(body.targets.length, 1);
  assert.equal(await page.inputValue("#seed"), String(body.seed));
  await page.waitForFunction(() => !document.getElementById("model").textContent.includes("loading"));
  const model = await (await fetch(`${BASE}/model`)).json();
  assert.equal(await page.textContent("#model"), `model: ${model.model_version}`);
  assert.deepEqual(problems, []);
  await page.close();
});

test("a prediction is drawn: road, vehicles, samples, areas by weight, TTLC densities", async () => {
  const { page, problems } = await open();
  const scene = JSON.parse(await page.inputValue("#body")).scene;
  await page.fill("#drawn", "16");
  const { status, body, sent } = await predict(page);
  assert.equal(status, 200);
  assert.equal(sent.output.samples_per_area, 16);
  assert.equal(await page.getAttribute("body", "data-state"), "done");

  const markings = await page.$$eval("#road line.marking", (ls) => ls.length);
  assert.equal(markings, scene.road.lane_markings.length);
  assert.equal(await page.$$eval("#road rect.vehicle", (rs) => rs.length), scene.vehicles.length);
  const target = body.predictions[0];
  assert.equal(await page.getAttribute("#road rect.vehicle.target", "data-id"), String(target.id));

  // One predicted and one reference polyline per sample in the answer, each with a point per step.
  const sampled = body.predictions.flatMap((p) => p.areas.flatMap((a) => a.samples || []));
  assert.ok(sampled.length > 0, "the answer has samples");
  const pred = await page.$$eval("#road polyline.sample.pred", (ps) =>
    ps.map((p) => ({ area: p.dataset.area, points: p.getAttribute("points").split(" ").length })));
  assert.equal(pred.length, sampled.length);
  const steps = Math.round(body.horizon / body.dt);
  for (const p of pred) assert.equal(p.points, steps);
  assert.equal(await page.$$eval("#road polyline.sample.ref", (ps) => ps.length),
    sampled.filter((s) => s.ref).length);
  for (const a of target.areas) {
    assert.equal(pred.filter((p) => p.area === a.name).length, (a.samples || []).length, a.name);
  }

  // The areas table: five rows per target, weights as printed percentages, a density per TTLC.
  const rows = await page.$$eval(".target-card .area", (rs) =>
    rs.map((r) => ({ area: r.dataset.area, text: r.textContent, ttlc: !!r.querySelector("svg.ttlc") })));
  assert.equal(rows.length, 5 * body.predictions.length);
  for (const a of target.areas) {
    const row = rows.find((r) => r.area === a.name);
    assert.ok(row.text.includes(`${(a.weight * 100).toFixed(1)} %`), `${a.name}: ${row.text}`);
    assert.equal(row.ttlc, !!a.ttlc, a.name);
  }
  // Gap discs shaded by weight: the heaviest lane-change area is the most opaque.
  const gaps = await page.$$eval("#road circle.gap", (cs) =>
    cs.map((c) => ({ area: c.dataset.area, opacity: Number(c.getAttribute("fill-opacity")) })));
  const changes = target.areas.filter((a) => a.exists && a.name !== "keep" && a.reference);
  assert.equal(gaps.length, changes.length);
  const heaviest = changes.reduce((a, b) => (b.weight > a.weight ? b : a));
  assert.equal(gaps.reduce((a, b) => (b.opacity > a.opacity ? b : a)).area, heaviest.name);

  const status_text = await page.textContent("#status");
  assert.ok(status_text.includes(`decoder calls ${body.redraws.decoder_calls}`), status_text);

  // What a person sees: the road drawing has the colours of the areas that were sampled.
  const shot = await page.locator("#road").screenshot();
  assert.ok(shot.length > 10_000, `road screenshot of ${shot.length} bytes`);
  if (process.env.SCREENSHOT) await page.screenshot({ path: process.env.SCREENSHOT, fullPage: true });
  assert.deepEqual(problems, []);
  await page.close();
});

test("a target faster than the real-road calibration's speeds says how much of it applied", async () => {
  const { page, problems } = await open();
  const body = JSON.parse(await page.inputValue("#body"));
  // The example's target (about 14 m/s) is inside; at 30 m/s it is past the fastest real frame.
  await predict(page);
  assert.equal(await page.$$eval(".beyond-calibration", (ds) => ds.length), 0);
  body.scene.vehicles.find((v) => v.id === body.targets[0]).speed = 30;
  await page.fill("#body", JSON.stringify(body));
  const { status, body: answer } = await predict(page);
  assert.equal(status, 200);
  assert.equal(answer.predictions[0].calibration_strength, 0);
  const notes = await page.$$eval(".beyond-calibration", (ds) => ds.map((d) => d.textContent));
  assert.deepEqual(notes, ["beyond the speeds of SIMP's real-road calibration: 0 % of it applied"]);
  assert.deepEqual(problems, []);
  await page.close();
});

test("the options go into the request: samples, horizon, seed, samples drawn", async () => {
  const { page } = await open();
  await page.fill("#samples", "16");
  await page.fill("#horizon", "2.5");
  await page.fill("#seed", "5");
  await page.fill("#drawn", "3");
  const { status, body, sent } = await predict(page);
  assert.equal(status, 200);
  assert.deepEqual([sent.samples, sent.horizon, sent.seed, sent.output.samples_per_area], [16, 2.5, 5, 3]);
  assert.deepEqual([body.samples, body.horizon, body.seed], [16, 2.5, 5]);
  const points = await page.$$eval("#road polyline.sample.pred", (ps) =>
    ps.map((p) => p.getAttribute("points").split(" ").length));
  assert.ok(points.length > 0);
  for (const n of points) assert.equal(n, 25);
  await page.close();
});

test("the 16-target example draws every target", async () => {
  const { page, problems } = await open();
  await page.selectOption("#example", "request16.json (16 targets)");
  const { status, body } = await predict(page);
  assert.equal(status, 200);
  assert.equal(body.predictions.length, 16);
  assert.equal(await page.$$eval(".target-card", (ts) => ts.length), 16);
  assert.equal(await page.$$eval("#road rect.vehicle.target", (rs) => rs.length), 16);
  assert.deepEqual(problems, []);
  await page.close();
});

test("an invalid scene shows the server's 422 message, and the drawing is left alone", async () => {
  const { page } = await open();
  await predict(page);
  const drawn = await page.$$eval("#road polyline", (ps) => ps.length);
  const body = JSON.parse(await page.inputValue("#body"));
  body.scene.vehicles[0].x = -50;
  await page.fill("#body", JSON.stringify(body));
  const { status, body: answer } = await predict(page);
  assert.equal(status, 422);
  assert.equal(await page.getAttribute("body", "data-state"), "error");
  assert.equal(await page.getAttribute("#status", "class"), "error");
  const text = await page.textContent("#status");
  assert.ok(text.startsWith("422 "), text);
  assert.ok(text.includes(answer.error.message), `${text} lacks ${answer.error.message}`);
  assert.ok(text.includes("scene.vehicles[0].x"), text);
  assert.equal(await page.$$eval("#road polyline", (ps) => ps.length), drawn);

  // Text that is not JSON goes to the server as it is, and its 400 is shown.
  await page.fill("#body", "{ not json");
  const bad = await predict(page);
  assert.equal(bad.status, 400);
  assert.ok((await page.textContent("#status")).includes(bad.body.error.message));
  await page.close();
});
