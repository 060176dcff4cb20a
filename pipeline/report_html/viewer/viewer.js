/* p3d report viewer: a small WebGL viewer for the scan, no library.
 *
 * Reads the scene from <script type="application/json" id="p3d-scene"> (see scene.py):
 * layers of quantised uint16 positions (x = origin + code * step, mm, object frame, z up),
 * optional uint8 grey, uint8 sRGB colour, int8 signed error, uint32 faces. Draws points (round
 * splats sized by the point spacing), a lit surface, or a hidden-line wireframe; colours points
 * by grey, by view, by pass (a merge's), by the measured colour (colour sessions) or by the error against the truth. Turntable camera: drag to orbit about the
 * vertical axis, shift-drag / right-drag to pan, wheel or pinch to zoom, "Reset view".
 * State for tests and people: window.p3dViewer.state().
 */
(function () {
  'use strict';

  var PALETTE = [[0.12, 0.47, 0.71], [1.0, 0.50, 0.05], [0.17, 0.63, 0.17], [0.84, 0.15, 0.16],
                 [0.58, 0.40, 0.74], [0.55, 0.34, 0.29], [0.89, 0.47, 0.76], [0.50, 0.50, 0.50],
                 [0.74, 0.74, 0.13], [0.09, 0.75, 0.81], [0.00, 0.20, 0.60], [0.60, 0.80, 0.20]];
  var BACKGROUND = [0.965, 0.969, 0.976];
  var CLAY = [0.78, 0.74, 0.68];

  // ---- small matrix helpers (column-major, as WebGL wants) ----
  function perspective(fovy, aspect, near, far) {
    var f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
  }
  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function norm(a) { var l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function lookAt(eye, target, up) {
    var z = norm(sub(eye, target)), x = norm(cross(up, z)), y = cross(z, x);
    return [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
            -dot(x, eye), -dot(y, eye), -dot(z, eye), 1];
  }
  function mul(a, b) {
    var o = new Array(16);
    for (var c = 0; c < 4; c++) for (var r = 0; r < 4; r++) {
      var s = 0;
      for (var k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      o[c * 4 + r] = s;
    }
    return o;
  }

  function decode(b64, Type) {
    var bin = atob(b64), n = bin.length, bytes = new Uint8Array(n);
    for (var i = 0; i < n; i++) bytes[i] = bin.charCodeAt(i);
    return new Type(bytes.buffer);
  }

  // ---- shaders ----
  var RAMP = [
    'vec3 ramp(float e) {',
    '  vec3 mid = vec3(0.86, 0.86, 0.84);',
    '  return e < 0.0 ? mix(mid, vec3(0.19, 0.33, 0.80), -e) : mix(mid, vec3(0.78, 0.10, 0.12), e);',
    '}'].join('\n');
  var POINT_VS = [
    'attribute vec3 aPos; attribute float aGrey; attribute float aErr; attribute vec3 aRgb;',
    'uniform mat4 uMVP; uniform vec3 uOrigin; uniform vec3 uStep;',
    'uniform float uSize; uniform float uPx; uniform int uColourMode; uniform vec3 uColour;',
    'varying vec3 vCol;', RAMP,
    'void main() {',
    '  vec4 c = uMVP * vec4(uOrigin + aPos * uStep, 1.0);',
    '  gl_Position = c;',
    '  gl_PointSize = clamp(uSize * uPx / c.w, 1.5, 14.0);',
    '  if (uColourMode == 0) vCol = vec3(aGrey);',
    '  else if (uColourMode == 1) vCol = uColour * (0.35 + 0.65 * aGrey);',
    '  else if (uColourMode == 3) vCol = aRgb;',
    '  else vCol = ramp(aErr);',
    '}'].join('\n');
  var POINT_FS = [
    'precision mediump float; varying vec3 vCol;',
    'void main() {',
    '  vec2 d = gl_PointCoord - vec2(0.5); float r2 = dot(d, d);',
    '  if (r2 > 0.25) discard;',
    '  gl_FragColor = vec4(vCol * (1.0 - 0.9 * r2), 1.0);',
    '}'].join('\n');
  var MESH_VS = [
    'attribute vec3 aPos; attribute vec3 aNormal; attribute float aErr; attribute vec3 aRgb;',
    'uniform mat4 uMVP; uniform mat3 uNormalMat; uniform vec3 uOrigin; uniform vec3 uStep;',
    'varying vec3 vN; varying float vErr; varying vec3 vRgb;',
    'void main() {',
    '  gl_Position = uMVP * vec4(uOrigin + aPos * uStep, 1.0);',
    '  vN = uNormalMat * aNormal; vErr = aErr; vRgb = aRgb;',
    '}'].join('\n');
  var MESH_FS = [
    'precision mediump float; varying vec3 vN; varying float vErr; varying vec3 vRgb;',
    'uniform vec3 uColour; uniform int uColourMode; uniform float uLit;', RAMP,
    'void main() {',
    '  vec3 n = normalize(vN); if (n.z < 0.0) n = -n;',
    '  vec3 key = normalize(vec3(0.35, 0.55, 0.75));',
    '  float diff = 0.55 * max(dot(n, key), 0.0) + 0.35 * n.z;',
    '  float spec = pow(max(dot(n, normalize(key + vec3(0.0, 0.0, 1.0))), 0.0), 40.0);',
    '  vec3 base = uColourMode == 2 ? ramp(vErr) : (uColourMode == 3 ? vRgb : uColour);',
    '  vec3 lit = base * (0.22 + diff) + vec3(0.18 * spec);',
    '  gl_FragColor = vec4(mix(base, lit, uLit), 1.0);',
    '}'].join('\n');
  var LINE_FS = 'precision mediump float; uniform vec3 uColour; void main() { gl_FragColor = vec4(uColour, 1.0); }';

  function compile(gl, vs, fs) {
    function shader(type, src) {
      var s = gl.createShader(type);
      gl.shaderSource(s, src); gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error('shader: ' + gl.getShaderInfoLog(s));
      return s;
    }
    var p = gl.createProgram();
    gl.attachShader(p, shader(gl.VERTEX_SHADER, vs));
    gl.attachShader(p, shader(gl.FRAGMENT_SHADER, fs));
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error('program: ' + gl.getProgramInfoLog(p));
    var info = {program: p, attr: {}, uni: {}};
    var na = gl.getProgramParameter(p, gl.ACTIVE_ATTRIBUTES), nu = gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS), i;
    for (i = 0; i < na; i++) { var a = gl.getActiveAttrib(p, i).name; info.attr[a] = gl.getAttribLocation(p, a); }
    for (i = 0; i < nu; i++) { var u = gl.getActiveUniform(p, i).name; info.uni[u] = gl.getUniformLocation(p, u); }
    return info;
  }

  function buffer(gl, target, data) {
    var b = gl.createBuffer();
    gl.bindBuffer(target, b);
    gl.bufferData(target, data, gl.STATIC_DRAW);
    return b;
  }

  function vertexNormals(pos, step, faces) {
    var n = new Float32Array(pos.length), m = faces.length / 3;
    for (var f = 0; f < m; f++) {
      var a = faces[3 * f] * 3, b = faces[3 * f + 1] * 3, c = faces[3 * f + 2] * 3;
      var ux = (pos[b] - pos[a]) * step[0], uy = (pos[b + 1] - pos[a + 1]) * step[1], uz = (pos[b + 2] - pos[a + 2]) * step[2];
      var vx = (pos[c] - pos[a]) * step[0], vy = (pos[c + 1] - pos[a + 1]) * step[1], vz = (pos[c + 2] - pos[a + 2]) * step[2];
      var nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      n[a] += nx; n[a + 1] += ny; n[a + 2] += nz; n[b] += nx; n[b + 1] += ny; n[b + 2] += nz;
      n[c] += nx; n[c + 1] += ny; n[c + 2] += nz;
    }
    return n;
  }

  function edges(faces) {
    var m = faces.length / 3, e = new Uint32Array(6 * m);
    for (var f = 0; f < m; f++) {
      var a = faces[3 * f], b = faces[3 * f + 1], c = faces[3 * f + 2], o = 6 * f;
      e[o] = a; e[o + 1] = b; e[o + 2] = b; e[o + 3] = c; e[o + 4] = c; e[o + 5] = a;
    }
    return e;
  }

  function Viewer(root, scene) {
    this.root = root;
    this.scene = scene;
    this.frames = 0;
    this.drawn = {points: 0, triangles: 0, lines: 0};
    this.layers = {};
    this.webgl = false;
    this.mode = null; this.pointLayer = null; this.colour = 'grey';
    this.canvas = root.querySelector('canvas');
    this.note = root.querySelector('.viewer-note');
    this.legend = root.querySelector('.viewer-legend');
    var self = this;
    scene.layers.forEach(function (l) { self.layers[l.name] = l; });
    this.pointLayers = scene.layers.filter(function (l) { return l.kind === 'points'; });
    this.mesh = scene.layers.filter(function (l) { return l.kind === 'mesh'; })[0] || null;
    this.buildToolbar();
    var opts = {antialias: true, preserveDrawingBuffer: true};
    var gl = this.canvas.getContext('webgl2', opts);
    if (!gl) {
      gl = this.canvas.getContext('webgl', opts);
      if (gl && !gl.getExtension('OES_element_index_uint')) gl = null;
    }
    if (!gl) {
      this.message('This browser cannot draw WebGL, so the 3-D view is off; every figure and table below still holds.');
      this.update();
      return;
    }
    this.gl = gl;
    this.webgl = true;
    this.programs = {
      points: compile(gl, POINT_VS, POINT_FS),
      mesh: compile(gl, MESH_VS, MESH_FS),
      lines: compile(gl, MESH_VS, LINE_FS)
    };
    this.upload();
    this.reset();
    this.bindInput();
    var first = this.mesh ? 'surface' : 'points';
    if (!this.setMode(first)) this.update();
    if (window.ResizeObserver) new ResizeObserver(function () { self.redraw(); }).observe(this.canvas);
    window.addEventListener('resize', function () { self.redraw(); });
  }

  Viewer.prototype.message = function (text) { if (this.note) this.note.textContent = text; };

  Viewer.prototype.buildToolbar = function () {
    var self = this, bar = this.root.querySelector('.viewer-toolbar');
    function group(label, items) {
      var g = document.createElement('div');
      g.className = 'viewer-group'; g.setAttribute('role', 'group'); g.setAttribute('aria-label', label);
      var t = document.createElement('span'); t.className = 'viewer-group-label'; t.textContent = label;
      g.appendChild(t);
      items.forEach(function (it) {
        var b = document.createElement('button');
        b.type = 'button'; b.textContent = it.text; b.title = it.title || '';
        b.dataset[it.kind] = it.value;
        b.addEventListener('click', function () { it.action(); });
        g.appendChild(b);
      });
      bar.appendChild(g);
    }
    group('Show', [
      {kind: 'mode', value: 'points', text: 'Point cloud', title: 'Every measured point as a dot', action: function () { self.setMode('points'); }},
      {kind: 'mode', value: 'wireframe', text: 'Wireframe', title: 'The mesh triangles as lines', action: function () { self.setMode('wireframe'); }},
      {kind: 'mode', value: 'surface', text: 'Surface', title: 'The mesh as a lit surface', action: function () { self.setMode('surface'); }}
    ]);
    group('Cloud', this.pointLayers.map(function (l) {
      return {kind: 'layer', value: l.name, text: l.label, action: function () { self.setLayer(l.name); }};
    }));
    group('Colour', [
      {kind: 'colour', value: 'grey', text: 'Natural', title: 'Points: brightness in the white image; surface: plain shading', action: function () { self.setColour('grey'); }},
      {kind: 'colour', value: 'rgb', text: 'Colour', title: 'The object\'s own colour as measured (albedo, the light taken out)', action: function () { self.setColour('rgb'); }},
      {kind: 'colour', value: 'view', text: 'Per view', title: 'One colour per turntable view', action: function () { self.setColour('view'); }},
      {kind: 'colour', value: 'pass', text: 'Per pass', title: 'One colour per pass of a merge (the object turned over between them)', action: function () { self.setColour('pass'); }},
      {kind: 'colour', value: 'error', text: 'Error vs truth', title: 'Signed distance to the true surface', action: function () { self.setColour('error'); }}
    ]);
    var r = document.createElement('button');
    r.type = 'button'; r.textContent = 'Reset view'; r.dataset.action = 'reset';
    r.addEventListener('click', function () { self.reset(); self.redraw(); });
    bar.appendChild(r);
  };

  Viewer.prototype.upload = function () {
    var gl = this.gl, self = this;
    this.scene.layers.forEach(function (l) {
      var pos = decode(l.positions, Uint16Array);
      l.gpu = {pos: buffer(gl, gl.ARRAY_BUFFER, pos)};
      if (l.grey) l.gpu.grey = buffer(gl, gl.ARRAY_BUFFER, decode(l.grey, Uint8Array));
      if (l.error) l.gpu.error = buffer(gl, gl.ARRAY_BUFFER, decode(l.error, Int8Array));
      if (l.rgb) l.gpu.rgb = buffer(gl, gl.ARRAY_BUFFER, decode(l.rgb, Uint8Array));
      if (l.faces) {
        var faces = decode(l.faces, Uint32Array);
        l.gpu.normal = buffer(gl, gl.ARRAY_BUFFER, vertexNormals(pos, l.step, faces));
        l.gpu.faces = buffer(gl, gl.ELEMENT_ARRAY_BUFFER, faces);
        l.gpu.edges = buffer(gl, gl.ELEMENT_ARRAY_BUFFER, edges(faces));
      }
    });
    this.pointLayer = (this.layers.views || this.pointLayers[0] || {}).name || null;
    if (this.pointLayer === 'views' && this.layers.views.ranges && this.layers.views.ranges.length > 1) this.colour = 'view';
    if (this.pointLayer === 'passes' && this.layers.passes.passes) this.colour = 'pass';
    void self;
  };

  Viewer.prototype.reset = function () {
    var s = this.scene;
    this.target = s.centre.slice();
    this.distance = s.radius * 2.9;
    this.yaw = 0.0;  // looking from +x: where view 000's camera stood
    this.pitch = 0.22;
  };

  Viewer.prototype.available = function () {
    var l = this.layers[this.pointLayer];
    return {
      points: this.pointLayers.length > 0,
      wireframe: !!this.mesh,
      surface: !!this.mesh,
      view: this.mode === 'points' && !!(l && l.ranges && l.ranges.length),
      pass: this.mode === 'points' && !!(l && l.ranges && l.passes && l.passes.length),
      grey: this.mode === 'points' ? !!(l && l.grey) : !!this.mesh,
      rgb: this.mode === 'points' ? !!(l && l.rgb) : !!(this.mesh && this.mesh.rgb),
      error: this.mode === 'points' ? !!(l && l.error) : !!(this.mesh && this.mesh.error)
    };
  };

  Viewer.prototype.setMode = function (mode) {
    if (!this.available()[mode]) return false;
    this.mode = mode;
    var av = this.available();
    if (mode !== 'points' && (this.colour === 'view' || this.colour === 'pass')) this.colour = 'grey';
    if (!av[this.colour]) this.colour = ['pass', 'view', 'grey', 'error'].filter(function (c) { return av[c]; })[0] || 'grey';
    this.update(); this.redraw();
    return true;
  };
  Viewer.prototype.setLayer = function (name) {
    if (!this.layers[name]) return false;
    this.pointLayer = name;
    if (this.mode !== 'points') this.mode = 'points';
    var av = this.available();
    if (!av[this.colour]) this.colour = av.pass ? 'pass' : (av.grey ? 'grey' : (av.view ? 'view' : 'plain'));
    this.update(); this.redraw();
    return true;
  };
  Viewer.prototype.setColour = function (colour) {
    if (!this.available()[colour]) return false;
    this.colour = colour;
    this.update(); this.redraw();
    return true;
  };

  Viewer.prototype.update = function () {
    var self = this, av = this.available();
    this.root.querySelectorAll('button[data-mode]').forEach(function (b) {
      b.disabled = !self.webgl || !av[b.dataset.mode];
      b.setAttribute('aria-pressed', String(b.dataset.mode === self.mode));
      if (!self.mesh && b.dataset.mode !== 'points') b.title = 'No mesh in this session yet (run p3d mesh)';
    });
    this.root.querySelectorAll('button[data-layer]').forEach(function (b) {
      b.disabled = !self.webgl;
      b.setAttribute('aria-pressed', String(self.mode === 'points' && b.dataset.layer === self.pointLayer));
    });
    this.root.querySelectorAll('button[data-colour]').forEach(function (b) {
      b.disabled = !self.webgl || !av[b.dataset.colour];
      b.setAttribute('aria-pressed', String(b.dataset.colour === self.colour));
    });
    this.root.dataset.mode = this.mode || '';
    this.root.dataset.colour = this.colour;
    this.root.dataset.layer = this.pointLayer || '';
    this.drawLegend();
    if (!this.webgl) return;
    var l = this.mode === 'points' ? this.layers[this.pointLayer] : this.mesh;
    if (!l) {
      this.message('Nothing to show in 3-D yet: the views are placed together by p3d register.');
      return;
    }
    var what = l.kind === 'mesh' ? 'triangles' : 'points';
    var text = 'Showing ' + l.shown.toLocaleString('en') + ' of ' + l.total.toLocaleString('en') + ' ' + what +
      ' (' + l.label + ')' + (l.shown < l.total ? ', thinned for display.' : '.');
    this.message(text + '  Drag: turn · Shift-drag or right-drag: move · Wheel: zoom');
  };

  Viewer.prototype.drawLegend = function () {
    if (!this.legend) return;
    var l = this.layers[this.pointLayer], html = '';
    function swatch(c) { return 'rgb(' + c.map(function (v) { return Math.round(v * 255); }).join(',') + ')'; }
    if (this.mode === 'points' && this.colour === 'view' && l && l.ranges) {
      html = l.ranges.map(function (r) {
        var c = PALETTE[r.view % PALETTE.length];
        var angle = r.angle === null || r.angle === undefined ? '' : ' · ' + r.angle.toFixed(1) + '°';
        return '<span class="swatch" style="background:' + swatch(c) + '"></span>view ' +
          String(r.view).padStart(3, '0') + angle;
      }).join(' ');
    } else if (this.mode === 'points' && this.colour === 'pass' && l && l.passes) {
      html = l.passes.map(function (name, k) {
        return '<span class="swatch" style="background:' + swatch(PALETTE[k % PALETTE.length]) + '"></span>pass ' +
          (k + 1) + ': ' + name.replace(/[&<>"]/g, function (ch) { return '&#' + ch.charCodeAt(0) + ';'; });
      }).join(' ');
    } else if (this.colour === 'error') {
      var src = this.mode === 'points' ? l : this.mesh, lim = src && src.errorLimitUm;
      html = '<span class="ramp"></span> inside −' + Math.round(lim) + ' µm … 0 … +' + Math.round(lim) +
        ' µm outside the true surface';
    }
    this.legend.innerHTML = html;
  };

  Viewer.prototype.bindInput = function () {
    var self = this, c = this.canvas, pointers = {}, last = null;
    c.addEventListener('contextmenu', function (e) { e.preventDefault(); });
    var idle = null;
    function busy(ms) {  // draw a quarter of the points while the view moves; all once it rests
      self.interacting = true;
      clearTimeout(idle);
      idle = setTimeout(function () { self.interacting = false; self.redraw(); }, ms);
    }
    this.busy = busy;
    c.addEventListener('pointerdown', function (e) {
      c.setPointerCapture(e.pointerId);
      pointers[e.pointerId] = {x: e.clientX, y: e.clientY};
      last = null;
    });
    function release(e) { delete pointers[e.pointerId]; last = null; }
    c.addEventListener('pointerup', release);
    c.addEventListener('pointercancel', release);
    c.addEventListener('pointermove', function (e) {
      var p = pointers[e.pointerId];
      if (!p) return;
      var ids = Object.keys(pointers);
      var dx = e.clientX - p.x, dy = e.clientY - p.y;
      p.x = e.clientX; p.y = e.clientY;
      busy(200);
      if (ids.length === 2) {
        var a = pointers[ids[0]], b = pointers[ids[1]], d = Math.hypot(a.x - b.x, a.y - b.y);
        if (last) self.distance *= last / Math.max(d, 1);
        last = d;
        self.pan(dx / 2, dy / 2);
      } else if (e.shiftKey || e.buttons === 2 || e.buttons === 4) {
        self.pan(dx, dy);
      } else {
        self.yaw -= dx * 0.008;
        self.pitch = Math.max(-1.5, Math.min(1.5, self.pitch + dy * 0.008));
      }
      self.redraw();
    });
    c.addEventListener('wheel', function (e) {
      e.preventDefault();
      busy(200);
      self.distance *= Math.exp(e.deltaY * 0.0012);
      self.distance = Math.max(self.scene.radius * 0.05, Math.min(self.scene.radius * 40, self.distance));
      self.redraw();
    }, {passive: false});
    c.addEventListener('dblclick', function () { self.reset(); self.redraw(); });
  };

  Viewer.prototype.basis = function () {
    var cp = Math.cos(this.pitch), dir = [cp * Math.cos(this.yaw), cp * Math.sin(this.yaw), Math.sin(this.pitch)];
    var right = norm(cross([0, 0, 1], dir)), up = cross(dir, right);
    return {dir: dir, right: right, up: up};
  };

  Viewer.prototype.pan = function (dx, dy) {
    var b = this.basis(), h = this.canvas.clientHeight || 1;
    var perPixel = 2 * this.distance * Math.tan(this.fov / 2) / h;
    for (var i = 0; i < 3; i++) this.target[i] += (-dx * b.right[i] + dy * b.up[i]) * perPixel;
  };

  Viewer.prototype.fov = 0.6;

  Viewer.prototype.redraw = function () {
    if (!this.webgl || this.pending) return;
    var self = this;
    this.pending = true;
    requestAnimationFrame(function () { self.pending = false; self.draw(); });
  };

  Viewer.prototype.draw = function () {
    var gl = this.gl, c = this.canvas, dpr = window.devicePixelRatio || 1;
    var w = Math.max(1, Math.round(c.clientWidth * dpr)), h = Math.max(1, Math.round(c.clientHeight * dpr));
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    gl.viewport(0, 0, w, h);
    gl.clearColor(BACKGROUND[0], BACKGROUND[1], BACKGROUND[2], 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    var b = this.basis(), r = this.scene.radius;
    var eye = [0, 1, 2].map(function (i) { return this.target[i] + b.dir[i] * this.distance; }, this);
    var near = Math.max(this.distance - 3 * r, this.distance * 0.02), far = this.distance + 3 * r;
    var view = lookAt(eye, this.target, [0, 0, 1]);
    var mvp = mul(perspective(this.fov, w / h, near, far), view);
    var normalMat = [view[0], view[1], view[2], view[4], view[5], view[6], view[8], view[9], view[10]];
    var px = h / (2 * Math.tan(this.fov / 2));
    this.drawn = {points: 0, triangles: 0, lines: 0};
    if (this.mode === 'points') this.drawPoints(this.layers[this.pointLayer], mvp, px);
    else if (this.mesh) this.drawMesh(this.mesh, mvp, normalMat, this.mode === 'wireframe');
    this.frames += 1;
    if (this.frames === 1) {
      // Times since navigation start: the first frame issued, then on screen (the next frame
      // begins only once the compositor has taken this one).
      var self = this;
      this.firstFrameMs = performance.now();
      requestAnimationFrame(function () { self.presentedMs = performance.now(); });
    }
  };

  function attrib(gl, loc, buf, size, type, normalized) {
    if (loc === undefined || loc < 0) return;
    if (buf) {
      gl.bindBuffer(gl.ARRAY_BUFFER, buf);
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, size, type, normalized, 0, 0);
    } else {
      gl.disableVertexAttribArray(loc);
      if (size === 1) gl.vertexAttrib1f(loc, 0.8); else gl.vertexAttrib3f(loc, 0, 0, 1);
    }
  }

  Viewer.prototype.drawPoints = function (l, mvp, px) {
    if (!l) return;
    var gl = this.gl, p = this.programs.points, u = p.uni;
    gl.useProgram(p.program);
    attrib(gl, p.attr.aPos, l.gpu.pos, 3, gl.UNSIGNED_SHORT, false);
    attrib(gl, p.attr.aGrey, l.gpu.grey, 1, gl.UNSIGNED_BYTE, true);
    attrib(gl, p.attr.aErr, l.gpu.error, 1, gl.BYTE, true);
    attrib(gl, p.attr.aRgb, l.gpu.rgb, 3, gl.UNSIGNED_BYTE, true);
    gl.uniformMatrix4fv(u.uMVP, false, mvp);
    gl.uniform3fv(u.uOrigin, l.origin);
    gl.uniform3fv(u.uStep, l.step);
    gl.uniform1f(u.uSize, l.spacing * 1.6);  // spacing of the points shown (scene.py)
    gl.uniform1f(u.uPx, px);
    var mode = {grey: 0, view: 1, pass: 1, error: 2, rgb: 3}[this.colour];
    // Any prefix of a range is a uniform sample (scene.py shuffles the points).
    var share = this.interacting && l.count > 150000 ? 0.25 : 1.0, drawn = 0;
    gl.uniform1i(u.uColourMode, mode === undefined ? 0 : mode);
    if ((this.colour === 'view' || this.colour === 'pass') && l.ranges) {
      var byPass = this.colour === 'pass';
      for (var i = 0; i < l.ranges.length; i++) {
        var rg = l.ranges[i];
        var n = Math.ceil(rg.count * share);
        gl.uniform3fv(u.uColour, PALETTE[(byPass ? rg.pass : rg.view) % PALETTE.length]);
        gl.drawArrays(gl.POINTS, rg.first, n);
        drawn += n;
      }
    } else {
      gl.uniform3fv(u.uColour, [0.6, 0.6, 0.6]);
      drawn = Math.ceil(l.count * share);
      gl.drawArrays(gl.POINTS, 0, drawn);
    }
    this.drawn.points = drawn;
  };

  Viewer.prototype.drawMesh = function (l, mvp, normalMat, wire) {
    var gl = this.gl, p = this.programs.mesh;
    gl.useProgram(p.program);
    attrib(gl, p.attr.aPos, l.gpu.pos, 3, gl.UNSIGNED_SHORT, false);
    attrib(gl, p.attr.aNormal, l.gpu.normal, 3, gl.FLOAT, false);
    attrib(gl, p.attr.aErr, l.gpu.error, 1, gl.BYTE, true);
    attrib(gl, p.attr.aRgb, wire ? null : l.gpu.rgb, 3, gl.UNSIGNED_BYTE, true);
    gl.uniformMatrix4fv(p.uni.uMVP, false, mvp);
    gl.uniformMatrix3fv(p.uni.uNormalMat, false, normalMat);
    gl.uniform3fv(p.uni.uOrigin, l.origin);
    gl.uniform3fv(p.uni.uStep, l.step);
    gl.uniform1i(p.uni.uColourMode, this.colour === 'error' ? 2 : (this.colour === 'rgb' && !wire ? 3 : 0));
    gl.uniform3fv(p.uni.uColour, wire ? [0.99, 0.99, 0.99] : CLAY);
    gl.uniform1f(p.uni.uLit, wire ? 0.25 : 1.0);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, l.gpu.faces);
    if (wire) { gl.enable(gl.POLYGON_OFFSET_FILL); gl.polygonOffset(1.0, 1.0); }
    gl.drawElements(gl.TRIANGLES, l.faceCount * 3, gl.UNSIGNED_INT, 0);
    gl.disable(gl.POLYGON_OFFSET_FILL);
    this.drawn.triangles = l.faceCount;
    if (!wire) return;
    var q = this.programs.lines;
    gl.useProgram(q.program);
    attrib(gl, q.attr.aPos, l.gpu.pos, 3, gl.UNSIGNED_SHORT, false);
    attrib(gl, q.attr.aNormal, null, 3);
    attrib(gl, q.attr.aErr, null, 1);
    attrib(gl, q.attr.aRgb, null, 3);
    gl.uniformMatrix4fv(q.uni.uMVP, false, mvp);
    gl.uniformMatrix3fv(q.uni.uNormalMat, false, normalMat);
    gl.uniform3fv(q.uni.uOrigin, l.origin);
    gl.uniform3fv(q.uni.uStep, l.step);
    gl.uniform3fv(q.uni.uColour, [0.16, 0.22, 0.33]);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, l.gpu.edges);
    gl.drawElements(gl.LINES, l.faceCount * 6, gl.UNSIGNED_INT, 0);
    this.drawn.lines = l.faceCount * 3;
  };

  Viewer.prototype.state = function () {
    return {webgl: this.webgl, mode: this.mode, layer: this.pointLayer, colour: this.colour, frames: this.frames,
            drawn: this.drawn, pending: !!this.pending, interacting: !!this.interacting, available: this.available(),
            setupMs: this.setupMs, firstFrameMs: this.firstFrameMs, presentedMs: this.presentedMs,
            camera: {yaw: this.yaw, pitch: this.pitch, distance: this.distance, target: this.target}};
  };

  function start() {
    var root = document.getElementById('p3d-viewer'), data = document.getElementById('p3d-scene');
    if (!root || !data) return;
    var t0 = performance.now();
    try {
      var viewer = new Viewer(root, JSON.parse(data.textContent));
      viewer.setupMs = performance.now() - t0;
      window.p3dViewer = viewer;
    } catch (err) {
      var note = root.querySelector('.viewer-note');
      if (note) note.textContent = 'The 3-D view failed to start (' + err.message + '); the rest of the report holds.';
      console.error(err);
    }
  }
  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', start);
  else start();
})();
