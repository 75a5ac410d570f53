// agrivln run viewer: sortable/filterable episode list, and the step cursor of episode pages.
// Plain JavaScript, no library, no network. Model text is only ever set with textContent.
(function () {
  "use strict";

  function all(sel, root) {
    return Array.prototype.slice.call((root || document).querySelectorAll(sel));
  }

  // ---------------------------------------------------------------- run page: episode list
  function initEpisodeTable(table) {
    var tbody = table.tBodies[0];
    var rows = all("tr", tbody);
    var text = document.getElementById("filter-text");
    var scene = document.getElementById("filter-scene");
    var outcome = document.getElementById("filter-outcome");
    var count = document.getElementById("filter-count");
    var sortKey = null;
    var ascending = true;

    function value(row, key) {
      var raw = row.getAttribute("data-" + key);
      if (raw === null || raw === "") return null;
      var num = Number(raw);
      return isNaN(num) ? raw.toLowerCase() : num;
    }

    function sortBy(key, th) {
      ascending = sortKey === key ? !ascending : true;
      sortKey = key;
      all("th", table).forEach(function (h) { h.classList.remove("sorted-asc", "sorted-desc"); });
      th.classList.add(ascending ? "sorted-asc" : "sorted-desc");
      rows.sort(function (a, b) {
        var va = value(a, key), vb = value(b, key);
        if (va === vb) return 0;
        if (va === null) return 1;   // empty cells last, whatever the direction
        if (vb === null) return -1;
        var cmp = va < vb ? -1 : 1;
        return ascending ? cmp : -cmp;
      });
      rows.forEach(function (r) { tbody.appendChild(r); });
    }

    function applyFilter() {
      var needle = text ? text.value.trim().toLowerCase() : "";
      var sc = scene ? scene.value : "";
      var oc = outcome ? outcome.value : "";
      var shown = 0;
      rows.forEach(function (r) {
        var ok = (!needle || r.getAttribute("data-search").indexOf(needle) >= 0) &&
                 (!sc || r.getAttribute("data-scene") === sc) &&
                 (!oc || r.getAttribute("data-outcome") === oc);
        r.hidden = !ok;
        if (ok) shown += 1;
      });
      if (count) count.textContent = shown + " of " + rows.length + " episodes";
    }

    all("th[data-key]", table).forEach(function (th) {
      th.addEventListener("click", function () { sortBy(th.getAttribute("data-key"), th); });
    });
    [text, scene, outcome].forEach(function (el) {
      if (el) el.addEventListener("input", applyFilter);
    });
    applyFilter();
  }

  // ---------------------------------------------------------------- episode and compare pages
  function setText(root, name, value) {
    all('[data-field="' + name + '"]', root).forEach(function (el) {
      if (value === null || value === undefined) el.textContent = "–";
      else if (value === "") el.textContent = "(empty)";
      else el.textContent = String(value);
    });
  }

  function Panel(el) {
    this.el = el;
    this.data = JSON.parse(el.querySelector("script.viewer-data").textContent);
    this.cursor = el.querySelector("svg.timeline .cursor");
    this.cards = all(".card", el);
    this.pose = el.querySelector("svg.trajectory .pose");
    var self = this;
    this.cards.forEach(function (card) {
      card.addEventListener("click", function () { viewer.go(Number(card.getAttribute("data-step"))); });
    });
    all("svg.timeline .col", el).forEach(function (col) {
      col.addEventListener("click", function () { viewer.go(Number(col.getAttribute("data-step"))); });
    });
    this.stepCount = this.data.steps.length;
    this.axisCount = this.data.axis_steps || this.stepCount;
    void self;
  }

  Panel.prototype.show = function (i) {
    var d = this.data;
    var step = d.steps[i];
    if (this.cursor) {
      this.cursor.setAttribute("x", String(d.x0 + i * d.cw));
    }
    this.cards.forEach(function (card) {
      var on = Number(card.getAttribute("data-step")) === i;
      card.classList.toggle("current", on);
      if (on) {
        // Centre the card in its strip without scrolling the page itself.
        var strip = card.parentNode;
        strip.scrollLeft = card.offsetLeft - strip.clientWidth / 2 + card.offsetWidth / 2;
      }
    });
    var detail = this.el.querySelector(".detail");
    if (!detail) return;
    var img = detail.querySelector(".big img");
    var missing = detail.querySelector(".big .missing");
    if (!step) {
      setText(detail, "time", (i * 0.2).toFixed(1) + " s");
      setText(detail, "step", i + " (not asked: the episode was over)");
      ["expert", "action", "judgement", "thought", "raw", "prompt_hash", "usage", "notes"].forEach(
        function (f) { setText(detail, f, ""); });
      if (img) img.hidden = true;
      if (missing) { missing.hidden = false; missing.textContent = "no step"; }
      this.fillStates(detail, null);
      return;
    }
    setText(detail, "time", step.time_s.toFixed(1) + " s");
    setText(detail, "step", step.step);
    setText(detail, "expert", step.expert_action);
    setText(detail, "action", step.action === null ? "(no readable action)" : step.action);
    var judge = detail.querySelector('[data-field="judgement"]');
    if (judge) {
      judge.textContent = step.correct ? "right" : "wrong";
      judge.className = step.correct ? "ok" : "bad";
    }
    setText(detail, "thought", step.thought);
    setText(detail, "raw", step.raw_reply);
    setText(detail, "prompt_hash", step.prompt_hash);
    setText(detail, "usage", step.usage);
    setText(detail, "notes", step.notes);
    var alarm = detail.querySelector(".alarm-map");
    if (alarm) {
      alarm.hidden = !step.alarm_map;
      if (step.alarm_map) alarm.querySelector("img").src = step.alarm_map;
    }
    if (img && step.frame_url) {
      img.src = step.frame_url; img.hidden = false;
      if (missing) missing.hidden = true;
    } else {
      if (img) img.hidden = true;
      if (missing) { missing.hidden = false; missing.textContent = "frame missing: " + (step.frame || "?"); }
    }
    this.fillStates(detail, step.subtask_states);
    if (this.pose && d.poses && d.poses.length) {
      var p = d.poses[Math.min(i, d.poses.length - 1)];
      this.pose.setAttribute("transform", "translate(" + p[0] + "," + p[1] + ") rotate(" + p[2] + ")");
    }
  };

  Panel.prototype.fillStates = function (detail, states) {
    var list = detail.querySelector("ul.states");
    if (!list) return;
    while (list.firstChild) list.removeChild(list.firstChild);
    var names = this.data.subtasks;
    for (var k = 0; k < names.length; k++) {
      var li = document.createElement("li");
      var dot = document.createElement("span");
      var state = states && states[k] ? states[k] : "pending";
      dot.className = "dot " + state;
      li.appendChild(dot);
      li.appendChild(document.createTextNode(" " + (states ? state : "–") + ": " + names[k]));
      list.appendChild(li);
    }
  };

  var viewer = {
    panels: [],
    step: 0,
    count: 0,
    go: function (i) {
      if (!this.count) return;
      i = Math.max(0, Math.min(this.count - 1, i));
      this.step = i;
      this.panels.forEach(function (p) { p.show(i); });
      document.body.setAttribute("data-step", String(i));
      if (window.history && window.history.replaceState) {
        window.history.replaceState(null, "", "#step-" + i);
      }
    },
  };
  window.agrivlnViewer = viewer;

  function initViewer() {
    viewer.panels = all(".viewer").map(function (el) { return new Panel(el); });
    viewer.count = viewer.panels.reduce(function (m, p) { return Math.max(m, p.axisCount); }, 0);
    if (!viewer.count) return;
    var start = 0;
    var match = /^#step-(\d+)$/.exec(window.location.hash);
    if (match) start = Number(match[1]);
    viewer.go(start);
  }

  function onKey(ev) {
    var tag = ev.target && ev.target.tagName;
    if (tag === "INPUT" || tag === "SELECT" || tag === "TEXTAREA") return;
    if (ev.altKey || ev.ctrlKey || ev.metaKey) return;
    var body = document.body;
    if (viewer.count) {
      if (ev.key === "ArrowRight") { viewer.go(viewer.step + 1); ev.preventDefault(); return; }
      if (ev.key === "ArrowLeft") { viewer.go(viewer.step - 1); ev.preventDefault(); return; }
      if (ev.key === "Home") { viewer.go(0); ev.preventDefault(); return; }
      if (ev.key === "End") { viewer.go(viewer.count - 1); ev.preventDefault(); return; }
    }
    var target = null;
    if (ev.key === "]" || ev.key === "n") target = body.getAttribute("data-next");
    if (ev.key === "[" || ev.key === "p") target = body.getAttribute("data-prev");
    if (ev.key === "u" || ev.key === "Escape") target = body.getAttribute("data-up");
    if (target) { window.location.href = target; ev.preventDefault(); }
  }

  document.addEventListener("keydown", onKey);
  document.addEventListener("DOMContentLoaded", function () {
    var table = document.getElementById("episodes");
    if (table) initEpisodeTable(table);
    initViewer();
  });
})();
