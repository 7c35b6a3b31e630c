// The car studio's page: a pixel canvas that is the map file itself (50 px a metre, as
// SonarCar-v0 reads a PNG), the live view, and the requests to the local server.
"use strict";

const SCALE = 1.5; // screen pixels per map pixel
const COLOURS = { wall: [0, 0, 0], sand: [230, 200, 60], erase: [255, 255, 255], start: [0, 255, 0], target: [255, 0, 0] };
const map = document.getElementById("map");
const marks = document.getElementById("marks");
const context = map.getContext("2d", { willReadFrequently: true });
const message = document.getElementById("message");
const point = { start: null, target: null }; // map pixels of the two marks
let tool = "wall";
let last = null; // the previous pixel of the stroke being drawn
let noticeSeen = 0;
let liveSet = false;
// The run's secret, from the address the command printed; every request to the studio carries it.
const TOKEN = new URLSearchParams(location.search).get("token") || "";
const HEADERS = { "X-Studio-Token": TOKEN };

function show(text, kind) {
  message.textContent = text;
  message.className = kind;
}

async function request(path, body, type = "application/json") {
  try {
    const response = await fetch(path, { method: "POST", body, headers: { ...HEADERS, "Content-Type": type } });
    const answer = await response.json();
    show(answer.message, answer.ok ? "ok" : "error");
    return answer.ok;
  } catch (error) {
    show(`the studio does not answer: ${error}`, "error");
    return false;
  }
}

function rgb(colour) {
  return `rgb(${colour[0]}, ${colour[1]}, ${colour[2]})`;
}

// A disc of whole pixels: no anti-aliased edge, whose blended colours would be neither wall nor sand.
function dab(x, y) {
  const radius = Number(document.getElementById("brush").value);
  context.fillStyle = rgb(COLOURS[tool]);
  for (let dy = -radius; dy <= radius; dy++) {
    const half = Math.floor(Math.sqrt(radius * radius - dy * dy));
    context.fillRect(x - half, y + dy, 2 * half + 1, 1);
  }
}

function stroke(from, to) {
  const n = Math.max(Math.abs(to[0] - from[0]), Math.abs(to[1] - from[1]), 1);
  for (let i = 0; i <= n; i++) {
    dab(Math.round(from[0] + ((to[0] - from[0]) * i) / n), Math.round(from[1] + ((to[1] - from[1]) * i) / n));
  }
}

// Each mark is one pixel of its exact colour; a brush passing over it does not remove it.
function stamp() {
  for (const name of ["start", "target"]) {
    if (point[name] !== null) {
      context.fillStyle = rgb(COLOURS[name]);
      context.fillRect(point[name][0], point[name][1], 1, 1);
    }
  }
  drawMarks();
}

function drawMarks() {
  const ink = marks.getContext("2d");
  ink.clearRect(0, 0, marks.width, marks.height);
  for (const name of ["start", "target"]) {
    if (point[name] === null) continue;
    ink.strokeStyle = rgb(COLOURS[name]);
    ink.fillStyle = rgb(COLOURS[name]);
    ink.lineWidth = 3;
    const [x, y] = point[name].map((v) => (v + 0.5) * SCALE);
    ink.beginPath();
    ink.arc(x, y, 9, 0, 2 * Math.PI);
    ink.stroke();
    ink.fillText(name, x + 12, y + 4);
  }
}

// The marks of a picture just drawn into the canvas: the mean of the pixels near each colour
// (as the server reads them), then one pixel there and the others painted white.
function findMarks() {
  const image = context.getImageData(0, 0, map.width, map.height);
  for (const name of ["start", "target"]) {
    const [r, g, b] = COLOURS[name];
    let sx = 0, sy = 0, n = 0;
    for (let i = 0; i < image.data.length; i += 4) {
      const d = image.data;
      if (Math.abs(d[i] - r) <= 30 && Math.abs(d[i + 1] - g) <= 30 && Math.abs(d[i + 2] - b) <= 30) {
        const pixel = i / 4;
        sx += pixel % map.width;
        sy += Math.floor(pixel / map.width);
        n++;
        d.set([255, 255, 255], i);
      }
    }
    point[name] = n ? [Math.floor(sx / n), Math.floor(sy / n)] : null;
  }
  context.putImageData(image, 0, 0);
  stamp();
}

function fitCanvases(width, height) {
  map.width = width;
  map.height = height;
  map.style.width = `${width * SCALE}px`;
  map.style.height = `${height * SCALE}px`;
  marks.width = width * SCALE;
  marks.height = height * SCALE;
}

function drawPicture(source) {
  return new Promise((resolve, reject) => {
    const picture = new Image();
    picture.onload = () => {
      fitCanvases(picture.width, picture.height);
      context.drawImage(picture, 0, 0);
      findMarks();
      updateDownload();
      resolve();
    };
    picture.onerror = () => reject(new Error("not a picture"));
    picture.src = source;
  });
}

function updateDownload() {
  document.getElementById("download").href = map.toDataURL("image/png");
}

function submit() {
  updateDownload();
  map.toBlob((blob) => request("/api/map", blob, "image/png"), "image/png");
}

function pixelOf(event) {
  const box = map.getBoundingClientRect();
  const x = Math.floor(((event.clientX - box.left) * map.width) / box.width);
  const y = Math.floor(((event.clientY - box.top) * map.height) / box.height);
  return [Math.min(Math.max(x, 0), map.width - 1), Math.min(Math.max(y, 0), map.height - 1)];
}

map.addEventListener("pointerdown", (event) => {
  const here = pixelOf(event);
  if (tool === "start" || tool === "target") {
    context.fillStyle = rgb(COLOURS.erase);
    if (point[tool] !== null) context.fillRect(point[tool][0], point[tool][1], 1, 1);
    point[tool] = here;
    stamp();
    submit();
    return;
  }
  map.setPointerCapture(event.pointerId);
  last = here;
  stroke(here, here);
});

map.addEventListener("pointermove", (event) => {
  if (last === null) return;
  const here = pixelOf(event);
  stroke(last, here);
  last = here;
});

for (const name of ["pointerup", "pointercancel"]) {
  map.addEventListener(name, () => {
    if (last === null) return;
    last = null;
    stamp();
    submit();
  });
}

for (const button of document.querySelectorAll("[data-tool]")) {
  button.addEventListener("click", () => {
    tool = button.dataset.tool;
    for (const other of document.querySelectorAll("[data-tool]")) other.classList.toggle("selected", other === button);
  });
}

document.getElementById("clear").addEventListener("click", () => {
  context.fillStyle = rgb(COLOURS.erase);
  context.fillRect(0, 0, map.width, map.height);
  stamp();
  submit();
});

document.getElementById("save").addEventListener("click", async () => {
  if (await request("/api/save", JSON.stringify({ name: document.getElementById("save-name").value }))) {
    const text = message.textContent;
    await listFiles();
    show(text, "ok");
  }
});

document.getElementById("load").addEventListener("click", async () => {
  if (await request("/api/load", JSON.stringify({ name: document.getElementById("load-name").value }))) {
    const text = message.textContent;
    await drawServersMap();
    show(text, "ok");
  }
});

document.getElementById("load-file").addEventListener("change", (event) => {
  const file = event.target.files[0];
  if (!file) return;
  const reader = new FileReader();
  reader.onload = () =>
    drawPicture(reader.result).then(submit, () => show(`${file.name}: not a picture the page can read`, "error"));
  reader.readAsDataURL(file);
});

document.getElementById("load-model").addEventListener("click", () =>
  request(
    "/api/model",
    JSON.stringify({ name: document.getElementById("model-name-choice").value, algo: document.getElementById("model-algo").value }),
  ),
);

document.getElementById("train").addEventListener("click", () =>
  request("/api/train", JSON.stringify({ steps: document.getElementById("train-steps").value })),
);

function metres(value) {
  return value === null || value === undefined ? "–" : `${value.toFixed(2)} m`;
}

// The current map, fetched with the token and shown through a local object address.
async function drawServersMap() {
  const response = await fetch("/api/map.png", { headers: HEADERS, cache: "no-store" });
  if (!response.ok) throw new Error((await response.json()).message);
  const address = URL.createObjectURL(await response.blob());
  try {
    await drawPicture(address);
  } finally {
    URL.revokeObjectURL(address);
  }
}

function fill(select, names) {
  const chosen = select.value;
  select.replaceChildren(...names.map((name) => new Option(name, name)));
  if (names.includes(chosen)) select.value = chosen;
}

// What the page may choose from: the maps folder's files (and the built-in maps), the offered models.
async function listFiles() {
  const files = await (await fetch("/api/files", { headers: HEADERS })).json();
  fill(document.getElementById("load-name"), files.maps);
  fill(document.getElementById("model-name-choice"), files.models);
  document.getElementById("load-model").disabled = files.models.length === 0;
  const saveName = document.getElementById("save-name");
  if (!saveName.value) saveName.value = files.save_name;
}

async function poll() {
  try {
    const response = await fetch("/api/state", { headers: HEADERS });
    const state = await response.json();
    if (!response.ok) {
      show(state.message, "error");
      return;
    }
    if (!liveSet) {
      const live = `${location.protocol}//${location.hostname}:${state.camera_port}/stream.mjpg`;
      document.getElementById("live").src = `${live}?token=${encodeURIComponent(TOKEN)}`;
      liveSet = true;
    }
    const model = state.model;
    document.getElementById("model-name").textContent = model ? `${model.algo} (${model.env_id}) ${model.name}` : "none";
    const lastEpisode = state.last_episode
      ? `; last ${state.last_episode.success ? "reached the target" : "timed out"} in ${state.last_episode.steps} steps`
      : "";
    document.getElementById("episode").textContent = model
      ? `${state.episode}, step ${state.step}; ${state.successes} reached${lastEpisode}`
      : "no model driving";
    document.getElementById("sonars").textContent = state.sonars
      ? state.sonars.map((distance, i) => `${state.sonar_angles[i]}°: ${metres(distance)}`).join(", ")
      : "–";
    document.getElementById("distance").textContent = metres(state.distance);
    const training = state.training;
    const progress = document.getElementById("progress");
    progress.max = training ? training.total : 1;
    progress.value = training ? training.done : 0;
    document.getElementById("progress-text").textContent = training
      ? `${training.done} / ${training.total}${training.finished ? " done" : ""}`
      : "";
    if (state.notice_id !== noticeSeen) {
      noticeSeen = state.notice_id;
      if (state.notice) show(state.notice, state.notice_kind);
    }
  } catch (error) {
    show(`the studio does not answer: ${error}`, "error");
  }
}

if (!TOKEN) {
  show("This address has no token: open the address the car-studio command printed.", "error");
} else {
  Promise.all([drawServersMap(), listFiles()]).then(
    () => {
      if (message.className === "info") show("Draw on the map; each stroke is checked and the car restarts on it.", "info");
    },
    (error) => show(`the studio refused: ${error.message}`, "error"),
  );
  poll();
  setInterval(poll, 500);
}
