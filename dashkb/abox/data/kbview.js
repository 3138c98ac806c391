// dashkb knowledge-base page: draws the layers held in <script id="kb-data"> on a canvas.
// Shipped with the package (dashkb/abox/data/kbview.js) and written into each page; it uses
// no network and no library.
(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("kb-data").textContent);
  var canvas = document.getElementById("map");
  var ctx = canvas.getContext("2d");
  var panel = document.getElementById("panel");
  var byId = {};
  D.nodes.forEach(function (n) { byId[n.id] = n; });
  var roomOf = {};
  D.rooms.forEach(function (r) { r.places.forEach(function (p) { roomOf[p] = r; }); });
  var lastStep = D.steps.length ? D.steps[D.steps.length - 1] : 0;
  var view = { scale: 40, tx: 0, ty: 0, step: lastStep, selected: null };
  var img = null;
  var FREE = 0, OCCUPIED = 1;

  function colourOf(cat) { return D.colours[cat] || "#222222"; }
  function sx(x) { return x * view.scale + view.tx; }
  function sy(y) { return -y * view.scale + view.ty; }

  // what a node is at the slider's step: null (not made yet), "placeholder" or "place"
  function kindAt(n, step) {
    if (n.created > step) { return null; }
    if (n.kind === "place" && n.visited !== null && n.visited > step) { return "placeholder"; }
    return n.kind;
  }

  function resize() {
    var r = canvas.getBoundingClientRect();
    var dpr = window.devicePixelRatio || 1;
    canvas.width = Math.max(1, Math.round(r.width * dpr));
    canvas.height = Math.max(1, Math.round(r.height * dpr));
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  }

  function fit() {
    var r = canvas.getBoundingClientRect();
    var xs = [], ys = [];
    D.nodes.forEach(function (n) { xs.push(n.x); ys.push(n.y); });
    if (!xs.length && D.map) {
      xs = [D.map.origin[0], D.map.origin[0] + D.map.width * D.map.resolution];
      ys = [D.map.origin[1], D.map.origin[1] + D.map.height * D.map.resolution];
    }
    if (!xs.length) { xs = [-5, 5]; ys = [-5, 5]; }
    var x0 = Math.min.apply(null, xs) - 2, x1 = Math.max.apply(null, xs) + 2;
    var y0 = Math.min.apply(null, ys) - 2, y1 = Math.max.apply(null, ys) + 2;
    view.scale = Math.min(r.width / (x1 - x0), r.height / (y1 - y0));
    view.tx = r.width / 2 - view.scale * (x0 + x1) / 2;
    view.ty = r.height / 2 + view.scale * (y0 + y1) / 2;
  }

  function draw() {
    var r = canvas.getBoundingClientRect();
    ctx.fillStyle = "#d9d9d9";
    ctx.fillRect(0, 0, r.width, r.height);
    if (img && img.complete && D.map) {
      ctx.imageSmoothingEnabled = false;
      var m = D.map, w = m.width * m.resolution, h = m.height * m.resolution;
      ctx.drawImage(img, sx(m.origin[0]), sy(m.origin[1] + h), w * view.scale, h * view.scale);
    }
    var step = view.step, kinds = {};
    D.nodes.forEach(function (n) { kinds[n.id] = kindAt(n, step); });
    // rooms: their places as tiles of the room's category colour
    var s = D.lattice_spacing * view.scale;
    ctx.globalAlpha = 0.28;
    D.rooms.forEach(function (room) {
      ctx.fillStyle = room.novel ? "#ffffff" : colourOf(room.category);
      room.places.forEach(function (p) {
        var n = byId[p];
        if (n && kinds[p] === "place") { ctx.fillRect(sx(n.x) - s / 2, sy(n.y) - s / 2, s, s); }
      });
    });
    // paths: opacity = navigability probability; travelled ones dark
    D.paths.forEach(function (e) {
      if (!kinds[e.a] || !kinds[e.b]) { return; }
      var a = byId[e.a], b = byId[e.b];
      ctx.globalAlpha = 0.25 + 0.75 * e.probability;
      ctx.strokeStyle = e.travelled ? "#262626" : "#2ca02c";
      ctx.lineWidth = e.travelled ? 2.2 : 1.4;
      ctx.beginPath(); ctx.moveTo(sx(a.x), sy(a.y)); ctx.lineTo(sx(b.x), sy(b.y)); ctx.stroke();
    });
    ctx.globalAlpha = 1;
    var rad = Math.max(4, 0.17 * view.scale);
    D.nodes.forEach(function (n) {
      var k = kinds[n.id];
      if (k === null) { return; }
      ctx.beginPath();
      if (k === "placeholder") {
        ctx.arc(sx(n.x), sy(n.y), rad * 0.6, 0, 2 * Math.PI);
        ctx.fillStyle = "#9a9a9a"; ctx.fill();
        ctx.lineWidth = 1; ctx.strokeStyle = "#555555"; ctx.stroke();
        return;
      }
      ctx.arc(sx(n.x), sy(n.y), rad, 0, 2 * Math.PI);
      var sem = n.semantics;
      ctx.fillStyle = !sem ? "#1a1a1a" : (sem.novel ? "#ffffff" : colourOf(sem.top));
      ctx.fill();
      ctx.lineWidth = sem && sem.novel ? 2.5 : 1;
      ctx.strokeStyle = "#000000";
      ctx.stroke();
      if (view.selected === n.id) {
        ctx.beginPath(); ctx.arc(sx(n.x), sy(n.y), rad + 4, 0, 2 * Math.PI);
        ctx.lineWidth = 3; ctx.strokeStyle = "#e41a1c"; ctx.stroke();
      }
    });
    if (D.pose && step === lastStep) {
      var x = sx(D.pose[0]), y = sy(D.pose[1]), t = D.pose[2], L = Math.max(10, 0.45 * view.scale);
      ctx.beginPath();
      ctx.moveTo(x + L * Math.cos(t), y - L * Math.sin(t));
      ctx.lineTo(x + 0.5 * L * Math.cos(t + 2.4), y - 0.5 * L * Math.sin(t + 2.4));
      ctx.lineTo(x + 0.5 * L * Math.cos(t - 2.4), y - 0.5 * L * Math.sin(t - 2.4));
      ctx.closePath(); ctx.fillStyle = "#e41a1c"; ctx.fill();
    }
    var np = 0, nh = 0, ne = 0;
    D.nodes.forEach(function (n) { if (kinds[n.id] === "place") { np++; } else if (kinds[n.id]) { nh++; } });
    D.paths.forEach(function (e) { if (kinds[e.a] && kinds[e.b]) { ne++; } });
    document.getElementById("counts").textContent = np + " places, " + nh + " placeholders, " + ne + " paths, " +
      D.rooms.length + " rooms";
  }

  function el(tag, attrs, text) {
    var e = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (k) { e.setAttribute(k, attrs[k]); });
    if (text !== undefined) { e.textContent = text; }
    return e;
  }

  function decodeGrid(b64) {
    var s = atob(b64), out = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) { out[i] = s.charCodeAt(i); }
    return out;
  }

  // the peripersonal polar grid: 56 angles x 21 rings, column j centred at heading + j * 360/56
  // degrees (heading 0 = the map's x axis), rings drawn to scale; free white, occupied black,
  // unknown grey
  function drawPolar(c, n) {
    var g = c.getContext("2d"), W = c.width, R = W / 2 - 4, cells = decodeGrid(n.grid);
    var rings = D.polar.rings, A = D.polar.angles, nr = rings.length - 1, k = R / rings[nr];
    g.fillStyle = "#ffffff"; g.fillRect(0, 0, W, W);
    for (var j = 0; j < A; j++) {
      var a = n.heading + 2 * Math.PI * j / A, da = Math.PI / A;
      for (var r = 0; r < nr; r++) {
        var v = cells[j * nr + r];
        g.fillStyle = v === FREE ? "#ffffff" : (v === OCCUPIED ? "#000000" : "#a0a0a0");
        g.beginPath();
        g.arc(W / 2, W / 2, rings[r + 1] * k, -(a + da), -(a - da), false);
        g.arc(W / 2, W / 2, rings[r] * k, -(a - da), -(a + da), true);
        g.closePath(); g.fill();
      }
    }
    g.beginPath(); g.arc(W / 2, W / 2, rings[0] * k, 0, 2 * Math.PI); g.fillStyle = "#e41a1c"; g.fill();
  }

  function showPanel(id) {
    var n = byId[id];
    view.selected = id;
    panel.innerHTML = "";
    panel.appendChild(el("h2", {id: "place-title"}, "place n" + n.id));
    panel.appendChild(el("div", {}, "at (" + n.x.toFixed(2) + ", " + n.y.toFixed(2) + ") m, made at step " +
      n.created + (n.visited !== null ? ", reached at step " + n.visited : "")));
    var sem = n.semantics;
    panel.appendChild(el("h3", {}, "category distribution"));
    if (sem) {
      var t = el("table", {id: "categories"});
      D.classes.map(function (c, i) { return [c, sem.probabilities[i]]; })
        .sort(function (a, b) { return b[1] - a[1]; })
        .forEach(function (cp) {
          var tr = el("tr", {"data-class": cp[0]});
          tr.appendChild(el("td", {}, cp[0].replace(/_/g, " ")));
          var bg = el("td", {}), bb = el("div", {"class": "barbg"}), b = el("div", {"class": "bar"});
          b.style.width = (100 * cp[1]).toFixed(1) + "%"; b.style.background = colourOf(cp[0]);
          bb.appendChild(b); bg.appendChild(bb); tr.appendChild(bg);
          tr.appendChild(el("td", {"class": "num", "data-value": String(cp[1])}, cp[1].toFixed(3)));
          t.appendChild(tr);
        });
      panel.appendChild(t);
      panel.appendChild(el("h3", {}, "novelty"));
      var nv = el("table", {id: "novelty"});
      [["log-likelihood", sem.log_likelihood, "log_likelihood"], ["threshold", D.novelty_threshold, "threshold"]]
        .forEach(function (row) {
          var tr = el("tr", {"data-key": row[2]});
          tr.appendChild(el("td", {}, row[0]));
          tr.appendChild(el("td", {"class": "num", "data-value": row[1] === null ? "" : String(row[1])},
            row[1] === null ? "none" : row[1].toFixed(2)));
          nv.appendChild(tr);
        });
      panel.appendChild(nv);
      panel.appendChild(el("div", {id: "novel", "data-novel": String(sem.novel), "class": sem.novel ? "novel" : ""},
        sem.novel ? "novel: below the threshold" : "known category"));
      var room = roomOf[n.id];
      if (room) {
        panel.appendChild(el("div", {id: "room"}, "room " + room.id + ": " + room.category.replace(/_/g, " ") +
          (room.novel ? " (novel)" : "") + ", " + room.places.length + " places"));
      }
    } else {
      panel.appendChild(el("div", {"class": "hint"}, "no semantics yet"));
    }
    panel.appendChild(el("h3", {}, "views"));
    var vt = el("table", {id: "views"});
    (n.views || []).forEach(function (v) {
      var tr = el("tr", {"data-view": String(v.view), "data-path": String(v.path)});
      tr.appendChild(el("td", {}, "view " + v.view + " (" + (45 * v.view) + "\u00b0)"));
      tr.appendChild(el("td", {}, v.node === null ? "no node" : "n" + v.node));
      tr.appendChild(el("td", {}, v.path ? "path" : "-"));
      vt.appendChild(tr);
    });
    panel.appendChild(vt);
    if (n.grid) {
      panel.appendChild(el("h3", {}, "peripersonal polar grid"));
      var c = el("canvas", {id: "polar", width: "280", height: "280"});
      panel.appendChild(c);
      drawPolar(c, n);
    }
    draw();
  }

  function nodeAt(px, py) {
    var best = null, bd = 14;
    D.nodes.forEach(function (n) {
      if (kindAt(n, view.step) !== "place") { return; }
      var d = Math.hypot(sx(n.x) - px, sy(n.y) - py);
      if (d < bd) { bd = d; best = n.id; }
    });
    return best;
  }

  var drag = null;
  canvas.addEventListener("mousedown", function (e) {
    drag = {x: e.clientX, y: e.clientY, tx: view.tx, ty: view.ty, moved: false};
    canvas.classList.add("dragging");
  });
  window.addEventListener("mousemove", function (e) {
    if (!drag) { return; }
    var dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) > 3) { drag.moved = true; }
    view.tx = drag.tx + dx; view.ty = drag.ty + dy;
    draw();
  });
  window.addEventListener("mouseup", function (e) {
    if (!drag) { return; }
    var moved = drag.moved;
    drag = null;
    canvas.classList.remove("dragging");
    if (!moved) {
      var r = canvas.getBoundingClientRect(), id = nodeAt(e.clientX - r.left, e.clientY - r.top);
      if (id !== null) { showPanel(id); }
    }
  });
  function zoom(f, px, py) {
    view.tx = px - (px - view.tx) * f;
    view.ty = py - (py - view.ty) * f;
    view.scale *= f;
    draw();
  }
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault();
    var r = canvas.getBoundingClientRect();
    zoom(e.deltaY < 0 ? 1.2 : 1 / 1.2, e.clientX - r.left, e.clientY - r.top);
  }, {passive: false});
  function centre() { var r = canvas.getBoundingClientRect(); return [r.width / 2, r.height / 2]; }
  document.getElementById("zoom-in").onclick = function () { var c = centre(); zoom(1.25, c[0], c[1]); };
  document.getElementById("zoom-out").onclick = function () { var c = centre(); zoom(0.8, c[0], c[1]); };
  document.getElementById("fit").onclick = function () { fit(); draw(); };

  if (D.history) {
    var slider = document.getElementById("slider");
    document.getElementById("time").hidden = false;
    slider.min = String(D.steps[0]); slider.max = String(lastStep); slider.value = String(lastStep);
    document.getElementById("step").textContent = lastStep;
    slider.addEventListener("input", function () {
      view.step = Number(slider.value);
      document.getElementById("step").textContent = view.step;
      draw();
    });
  }

  var legend = document.getElementById("legend");
  D.classes.forEach(function (c) {
    var s = el("span", {}), sw = el("span", {"class": "sw"});
    sw.style.background = colourOf(c); s.appendChild(sw); s.appendChild(document.createTextNode(c.replace(/_/g, " ")));
    legend.appendChild(s);
  });
  [["novel", "#ffffff"], ["placeholder", "#9a9a9a"]].forEach(function (p) {
    var s = el("span", {}), sw = el("span", {"class": "sw"});
    sw.style.background = p[1]; s.appendChild(sw); s.appendChild(document.createTextNode(p[0]));
    legend.appendChild(s);
  });

  window.addEventListener("resize", function () { resize(); draw(); });
  // what a test or a user's script may read: the data, a place's position on the canvas
  // (CSS pixels from its top-left corner), and the step shown
  window.kbView = {
    data: D,
    ready: false,
    screenOf: function (id) { var n = byId[id]; return {x: sx(n.x), y: sy(n.y)}; },
    step: function () { return view.step; },
    select: showPanel
  };
  function start() { resize(); fit(); draw(); window.kbView.ready = true; }
  if (D.map) {
    img = new Image();
    img.onload = start;
    img.onerror = start;
    img.src = D.map.png;
  } else {
    start();
  }
})();
