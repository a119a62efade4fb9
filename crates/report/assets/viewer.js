// Parallax report viewer: a small self-contained WebGL 1 point and frustum viewer.
// Drag: orbit; shift-drag or right-drag: pan; wheel: zoom; click a camera: details.
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("parallax-data").textContent);
  var canvas = document.getElementById("viewer");
  var info = document.getElementById("camera-info");
  var state = { drawn: false, selected: -1 };
  window.parallaxViewer = state;

  function b64(s) {
    var bin = atob(s), out = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  }
  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function add(a, b) { return [a[0] + b[0], a[1] + b[1], a[2] + b[2]]; }
  function scale(a, s) { return [a[0] * s, a[1] * s, a[2] * s]; }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function norm(a) { var n = Math.sqrt(dot(a, a)) || 1; return scale(a, 1 / n); }
  // Column-major 4x4 matrices, as WebGL expects.
  function mul(a, b) {
    var o = new Float32Array(16);
    for (var c = 0; c < 4; c++) for (var r = 0; r < 4; r++) {
      var s = 0;
      for (var k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      o[c * 4 + r] = s;
    }
    return o;
  }
  function perspective(fovy, aspect, near, far) {
    var f = 1 / Math.tan(fovy / 2), o = new Float32Array(16);
    o[0] = f / aspect; o[5] = f; o[10] = (far + near) / (near - far); o[11] = -1;
    o[14] = 2 * far * near / (near - far);
    return o;
  }
  function lookAt(eye, target, up) {
    var z = norm(sub(eye, target)), x = norm(cross(up, z)), y = cross(z, x), o = new Float32Array(16);
    o[0] = x[0]; o[4] = x[1]; o[8] = x[2]; o[12] = -dot(x, eye);
    o[1] = y[0]; o[5] = y[1]; o[9] = y[2]; o[13] = -dot(y, eye);
    o[2] = z[0]; o[6] = z[1]; o[10] = z[2]; o[14] = -dot(z, eye);
    o[15] = 1;
    return o;
  }

  var gl = canvas.getContext("webgl", { preserveDrawingBuffer: true, antialias: true });
  if (!gl) {
    canvas.insertAdjacentHTML("afterend", "<p class=\"note\">WebGL is not available in this browser; the tables and plots below still show the model.</p>");
    return;
  }
  var VS = "attribute vec3 p; attribute vec3 c; uniform mat4 m; uniform float s; varying vec3 v;" +
    "void main(){ gl_Position = m * vec4(p, 1.0); gl_PointSize = s; v = c; }";
  var FS = "precision mediump float; varying vec3 v; void main(){ gl_FragColor = vec4(v, 1.0); }";
  function shader(type, src) {
    var sh = gl.createShader(type);
    gl.shaderSource(sh, src); gl.compileShader(sh);
    if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(sh));
    return sh;
  }
  var prog = gl.createProgram();
  gl.attachShader(prog, shader(gl.VERTEX_SHADER, VS));
  gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, FS));
  gl.linkProgram(prog);
  var locP = gl.getAttribLocation(prog, "p"), locC = gl.getAttribLocation(prog, "c");
  var locM = gl.getUniformLocation(prog, "m"), locS = gl.getUniformLocation(prog, "s");

  function buffer(arr) {
    var b = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, b);
    gl.bufferData(gl.ARRAY_BUFFER, arr, gl.STATIC_DRAW);
    return b;
  }
  var pos = new Float32Array(b64(data.points).buffer);
  var col8 = b64(data.colors), npts = col8.length / 3;
  var col = new Float32Array(col8.length);
  for (var i = 0; i < col8.length; i++) col[i] = col8[i] / 255;
  var ptsPos = buffer(pos), ptsCol = buffer(col);

  var centre = data.centre;
  // Frusta as line segments, relative to the centre (as the points are).
  var cams = data.cameras;
  function frustumLines(selected) {
    var p = [], c = [];
    cams.forEach(function (cam, k) {
      var f = cam.frustum.map(function (q) { return sub(q, centre); });
      var colour = k === selected ? [0.9, 0.1, 0.1] : [1.0, 0.55, 0.0];
      var segs = [[0, 1], [0, 2], [0, 3], [0, 4], [1, 2], [2, 3], [3, 4], [4, 1], [1, 5], [2, 5]];
      segs.forEach(function (s) {
        p.push.apply(p, f[s[0]]); p.push.apply(p, f[s[1]]);
        c.push.apply(c, colour); c.push.apply(c, colour);
      });
    });
    return { p: new Float32Array(p), c: new Float32Array(c) };
  }
  var fl = frustumLines(-1);
  var camPos = buffer(fl.p), camCol = buffer(fl.c), nLines = fl.p.length / 3;

  var up = norm(data.up);
  var side = norm(Math.abs(up[0]) < 0.9 ? cross(up, [1, 0, 0]) : cross(up, [0, 1, 0]));
  var front = cross(side, up);
  var view = { yaw: 0.6, pitch: 0.35, dist: 2.6 * data.radius, target: [0, 0, 0] };
  // Start looking from the side where the cameras are.
  if (cams.length) {
    var mc = [0, 0, 0];
    cams.forEach(function (cam) { mc = add(mc, sub(cam.centre, centre)); });
    mc = scale(mc, 1 / cams.length);
    var yaw = Math.atan2(dot(mc, side), dot(mc, front));
    if (isFinite(yaw)) view.yaw = yaw;
  }
  var bg = [0.08, 0.09, 0.11];

  function eye() {
    var d = add(scale(front, Math.cos(view.yaw) * Math.cos(view.pitch)),
      add(scale(side, Math.sin(view.yaw) * Math.cos(view.pitch)), scale(up, Math.sin(view.pitch))));
    return add(view.target, scale(d, view.dist));
  }
  function mvp() {
    var w = canvas.width, h = canvas.height;
    var near = Math.max(view.dist * 0.002, 1e-6), far = view.dist + 50 * data.radius;
    return mul(perspective(50 * Math.PI / 180, w / Math.max(h, 1), near, far), lookAt(eye(), view.target, up));
  }
  function draw() {
    var dpr = window.devicePixelRatio || 1;
    var w = Math.round(canvas.clientWidth * dpr), h = Math.round(canvas.clientHeight * dpr);
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(bg[0], bg[1], bg[2], 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    gl.useProgram(prog);
    gl.uniformMatrix4fv(locM, false, mvp());
    function bind(p, c) {
      gl.bindBuffer(gl.ARRAY_BUFFER, p); gl.enableVertexAttribArray(locP);
      gl.vertexAttribPointer(locP, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, c); gl.enableVertexAttribArray(locC);
      gl.vertexAttribPointer(locC, 3, gl.FLOAT, false, 0, 0);
    }
    gl.uniform1f(locS, Math.max(1.5, 2 * dpr));
    if (npts) { bind(ptsPos, ptsCol); gl.drawArrays(gl.POINTS, 0, npts); }
    if (nLines) { bind(camPos, camCol); gl.drawArrays(gl.LINES, 0, nLines); }
    state.drawn = true;
  }
  var pending = false;
  function redraw() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(function () { pending = false; draw(); });
  }

  // Pixels that differ from the background (for tests and for the status line).
  state.drawnPixels = function () {
    draw();
    var w = canvas.width, h = canvas.height, px = new Uint8Array(w * h * 4), n = 0;
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
    var b = bg.map(function (v) { return Math.round(v * 255); });
    for (var i = 0; i < px.length; i += 4) {
      if (Math.abs(px[i] - b[0]) + Math.abs(px[i + 1] - b[1]) + Math.abs(px[i + 2] - b[2]) > 24) n++;
    }
    return n;
  };

  function select(k) {
    state.selected = k;
    var f = frustumLines(k);
    gl.bindBuffer(gl.ARRAY_BUFFER, camCol);
    gl.bufferData(gl.ARRAY_BUFFER, f.c, gl.STATIC_DRAW);
    redraw();
    if (k < 0) { info.innerHTML = "<p class=\"note\">Click a camera (orange frustum) or a row of the image table.</p>"; return; }
    var cam = cams[k];
    var row = document.getElementById("img-" + cam.row);
    var thumb = row ? row.querySelector("img") : null;
    var fmt = function (v) { return v.map(function (x) { return x.toFixed(4); }).join(", "); };
    info.innerHTML = (thumb ? "<img alt=\"thumbnail\" src=\"" + thumb.src + "\">" : "") +
      "<h3></h3><table class=\"kv\">" +
      "<tr><th>centre</th><td>" + fmt(cam.centre) + "</td></tr>" +
      "<tr><th>cam_from_world q (w, x, y, z)</th><td>" + fmt(cam.q) + "</td></tr>" +
      "<tr><th>cam_from_world t</th><td>" + fmt(cam.t) + "</td></tr>" +
      "<tr><th>camera</th><td></td></tr>" +
      "<tr><th>observations</th><td>" + cam.observations + "</td></tr>" +
      "<tr><th>mean reprojection error</th><td>" + cam.error.toFixed(3) + " px</td></tr></table>";
    info.querySelector("h3").textContent = cam.name;
    info.querySelectorAll("td")[3].textContent = cam.camera;
    document.querySelectorAll("tr.sel").forEach(function (r) { r.classList.remove("sel"); });
    if (row) row.classList.add("sel");
  }
  state.select = select;
  state.cameraName = function (k) { return cams[k].name; };

  // Mouse: orbit, pan, zoom, pick.
  var drag = null;
  canvas.addEventListener("contextmenu", function (e) { e.preventDefault(); });
  canvas.addEventListener("mousedown", function (e) {
    drag = { x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button === 2, moved: false };
  });
  window.addEventListener("mouseup", function (e) {
    if (drag && !drag.moved) pick(e);
    drag = null;
  });
  window.addEventListener("mousemove", function (e) {
    if (!drag) return;
    var dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) > 2) drag.moved = true;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.pan) {
      var e0 = eye(), z = norm(sub(e0, view.target)), x = norm(cross(up, z)), y = cross(z, x);
      var s = view.dist / canvas.clientHeight;
      view.target = add(view.target, add(scale(x, -dx * s), scale(y, dy * s)));
    } else {
      view.yaw -= dx * 0.008;
      view.pitch = Math.max(-1.55, Math.min(1.55, view.pitch + dy * 0.008));
    }
    redraw();
  });
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault();
    view.dist *= Math.exp(e.deltaY * 0.001);
    redraw();
  }, { passive: false });
  // A camera centre in client (CSS pixel) coordinates, or null behind the eye.
  function screenOf(k) {
    var r = canvas.getBoundingClientRect(), m = mvp(), p = sub(cams[k].centre, centre);
    var x = m[0] * p[0] + m[4] * p[1] + m[8] * p[2] + m[12];
    var y = m[1] * p[0] + m[5] * p[1] + m[9] * p[2] + m[13];
    var w = m[3] * p[0] + m[7] * p[1] + m[11] * p[2] + m[15];
    if (w <= 0) return null;
    return { x: r.left + (x / w * 0.5 + 0.5) * r.width, y: r.top + (0.5 - y / w * 0.5) * r.height };
  }
  state.cameraScreenPosition = screenOf;
  function pick(e) {
    var best = -1, bestD = 14 * 14;
    cams.forEach(function (cam, k) {
      var s = screenOf(k);
      if (!s) return;
      var d = (s.x - e.clientX) * (s.x - e.clientX) + (s.y - e.clientY) * (s.y - e.clientY);
      if (d < bestD) { bestD = d; best = k; }
    });
    if (best >= 0 || e.target === canvas) select(best);
  }
  document.querySelectorAll("tr[data-camera]").forEach(function (row) {
    row.addEventListener("click", function () { select(parseInt(row.getAttribute("data-camera"), 10)); });
  });
  window.addEventListener("resize", redraw);
  select(-1);
  draw();
})();
